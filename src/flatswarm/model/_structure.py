"""A coupling's structure read off its Jacobian pattern: inference of ``acts_on``/``reads`` and
the checks of what was declared (Def. 1/2, ``graph``, ``row``, finiteness), host-side.

The compiled probes are kept in a module-level table keyed by the coupling's identity and
dropped with it, so that the coupling itself stays an immutable value.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import NonFiniteError, ShapeError, StructureError
from .._types import Array, JointState
from . import _edges, _sums
from ._signature import params_or_empty, slice_params

if TYPE_CHECKING:
    from ._coupling import Coupling

#: Relative size of the perturbations at which the Jacobian pattern is also read.
PROBE_EPS = 1e-3

_COMPILED: dict[tuple[int, str], Callable[..., Any]] = {}


def compiled(cpl: Coupling, key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """``jax.jit(fn)``, built once per coupling and key (jit itself caches per shape)."""
    slot = (id(cpl), key)
    if slot not in _COMPILED:
        if not any(k[0] == id(cpl) for k in _COMPILED):
            weakref.finalize(cpl, _forget, id(cpl))
        _COMPILED[slot] = jax.jit(fn)
    return _COMPILED[slot]


def _forget(ident: int) -> None:
    for k in [k for k in _COMPILED if k[0] == ident]:
        del _COMPILED[k]


def adjacency(cpl: Coupling, X: JointState, P: Any = None) -> np.ndarray:
    """The coupling graph G(X) as a boolean numpy (N, N) matrix, ``A[j, i]`` = edge (j, i)."""
    if cpl.graph is not None:
        G = cpl.graph(jnp.asarray(X), params_or_empty(P))
        A = _as_adjacency(G, X.shape[0], cpl.name)
    elif cpl.edges is not None:
        A = _edges.adjacency(cpl.edges, X.shape[0], cpl.name, cpl.ordered_edges)
    elif cpl.pair is not None:
        A = np.array(
            compiled(cpl, "adjacency", partial(_sums.adjacency_pure, cpl))(jnp.asarray(X), P)
        )
    else:
        A = np.array(pattern(cpl, jnp.asarray(X)[None], P).any(axis=(0, 2, 4)).T)
    np.fill_diagonal(A, False)
    return A


def pattern(
    cpl: Coupling, Xs: Array, P: Any = None, *, probes: int = 2, rows: Array | None = None
) -> np.ndarray:
    """Dependency pattern at a batch of states, in one compiled call.

    Args:
        Xs: states (B, N, r, m).
        P: parameters (leading N axis) or None.
        probes: small seeded perturbations of each state also read, so that an edge whose
            first derivative vanishes at the state itself (Δ = (x^j)² at x^j = 0) is seen.
        rows: optional subsystem indices (R,): only these rows of Δ are differentiated, by
            reverse mode, so the cost does not grow with N·r·m squared.

    Returns:
        ``dep[b, i, k, j, s]`` (0-based k, s): Δ^i_{k+1} depends on x^j_{s+1} near Xs[b]; with
        ``rows`` the i axis runs over those rows.
    """
    return np.asarray(pattern_points(cpl, Xs, P, probes=probes, rows=rows).any(axis=1))


def pattern_points(
    cpl: Coupling, Xs: Array, P: Any = None, *, probes: int = 2, rows: Array | None = None
) -> np.ndarray:
    """Like :meth:`pattern`, unreduced: ``dep[b, p, ...]``, p = 0 the state itcpl."""
    rows_key = None if rows is None else tuple(int(i) for i in np.asarray(rows))
    fn = compiled(cpl, f"pattern:{rows_key}:{probes}", pattern_fn(cpl, rows, probes))
    return np.asarray(fn(jnp.asarray(Xs, dtype=jnp.float64), P))


def pattern_fn(
    cpl: Coupling, rows: np.ndarray | Array | None = None, probes: int = 2
) -> Callable[[Array, Any], Array]:
    """The pure function behind :meth:`pattern_points`: (Xs (B, N, r, m), P) -> dep."""
    rows_key = None if rows is None else tuple(int(i) for i in np.asarray(rows))

    def pairwise(X: Array, P: Any) -> Array:
        # Pair by pair, forward mode: O(rows · N), and a singular self-term (x_j = x_i) that
        # the sum masks out never reaches the pattern as a NaN.
        N = X.shape[0]
        Pn = params_or_empty(P)
        idx = jnp.arange(N) if rows_key is None else jnp.asarray(rows_key)

        lists = cpl.static_lists(N)

        def row(i: Array) -> Array:
            xi, pi = X[i], slice_params(Pn, i)
            Jj, Ji = jax.vmap(
                lambda xj, pj: jax.jacfwd(lambda a, b: _sums.pair_value(cpl, a, b, pj, pi), (0, 1))(
                    xj, xi
                )
            )(X, Pn)  # (N, r, m, r, m) each
            if lists is None:
                other = jnp.arange(N) != i
            else:  # a declared graph: the in-edges of i alone
                other = jnp.zeros(N, bool).at[lists.idx[i]].max(lists.mask[i])
            dj = jnp.where(other[:, None, None], jnp.any(Jj != 0, axis=(2, 4)), False)
            di = jnp.any(jnp.where(other[:, None, None, None, None], Ji != 0, False), axis=0)
            di = jnp.any(di, axis=(1, 3))  # (r, r): Δ^i_k on x^i_s
            dep = jnp.transpose(dj, (1, 0, 2))  # (r, N, r)
            return dep | (jnp.arange(N) == i)[None, :, None] & di[:, None, :]

        return jax.vmap(row)(idx)

    def one(X: Array, P: Any) -> Array:
        if cpl.pair is not None:
            return pairwise(X, P)
        if rows_key is None:
            jac = jax.jacfwd(lambda Y: _sums.evaluate(cpl, Y, P))(X)  # (N, r, m, N, r, m)
        else:
            idx = jnp.asarray(rows_key)
            fn = lambda Y: jax.vmap(lambda i: _sums.evaluate_row(cpl, Y, i, P))(idx)  # noqa: E731
            jac = jax.jacrev(fn)(X)  # (R, r, m, N, r, m)
        return jnp.any(jac != 0, axis=(2, 5))

    def run(Xs: Array, P: Any) -> Array:
        noise = jax.random.normal(jax.random.PRNGKey(0), (probes, *Xs.shape[1:]), Xs.dtype)
        scale = PROBE_EPS * (1.0 + jnp.abs(Xs))
        pts = jnp.concatenate(
            [Xs[:, None], Xs[:, None] + scale[:, None] * noise[None]], axis=1
        )  # (B, 1 + probes, N, r, m)
        return jax.vmap(jax.vmap(lambda X: one(X, P)))(pts)

    return run


def infer(cpl: Coupling, dep: np.ndarray, values: np.ndarray, r: int) -> Coupling:
    """A copy with ``acts_on`` and ``reads`` filled in from a dependency pattern.

    Args:
        dep: ``dep[b, i, k, j, s]`` from :meth:`pattern`.
        values: |Δ| maxima per order k, shape (r,), at the same states (an order whose Δ is a
            nonzero constant acts without reading anything).
        r: relative degree.

    Declared fields are kept (and checked separately); only the missing ones are inferred.
    """
    from dataclasses import replace

    d = np.asarray(dep.any(axis=0))  # (I, r, N, r)
    I, _, N, _ = d.shape
    others = d.copy()
    if I == N:
        for i in range(N):
            others[i, :, i, :] = False
    acts = cpl.acts_on
    if acts is None:
        acts = tuple(k + 1 for k in range(r) if d[:, k].any() or values[k] != 0)
    reads = cpl.reads
    if reads is None:
        reads = {k: tuple(s + 1 for s in range(r) if others[:, k - 1, :, s].any()) for k in acts}
    return replace(cpl, acts_on=acts, reads=reads)


def check_pattern(cpl: Coupling, dep: np.ndarray, r: int, rows: np.ndarray | None = None) -> None:
    """Raise :class:`StructureError` on the first dependency the declaration forbids."""
    d = np.asarray(dep.any(axis=0))  # (I, r, N, r)
    row_ids = np.arange(d.shape[0]) if rows is None else np.asarray(rows)
    acting = set(cpl.orders(r))
    for ii, k, j, s in np.argwhere(d):
        i = int(row_ids[ii])
        bad_order = (k + 1) not in acting
        if cpl.structure == "strong":
            allowed = s <= k
        else:
            allowed = s <= k or (s == k + 1 and j < i)
        if bad_order:
            whose = "its own" if j == i else f"subsystem j={j}'s"
            raise StructureError(
                f"{cpl.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) depends on "
                f"{whose} substate order {s + 1}, but acts_on={cpl.acts_on} excludes order "
                f"{k + 1}"
            )
        if not allowed:
            rule = (
                "strong lower-triangular coupling allows only substate orders <= k"
                if cpl.structure == "strong"
                else "lower-triangular coupling allows orders <= k of any subsystem, and "
                "order k+1 only of subsystems j < i"
            )
            raise StructureError(
                f"{cpl.name}: declared '{cpl.structure}', but Δ^{i}_{k + 1} (subsystem "
                f"i={i}, order k={k + 1}) depends on subsystem j={j}, substate order {s + 1}"
                f" (x^{j}_{s + 1}); {rule}"
            )
        if j != i and (s + 1) not in cpl.reads_of(k + 1):
            raise StructureError(
                f"{cpl.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) depends on "
                f"subsystem j={j}, substate order {s + 1}, which reads[{k + 1}] = "
                f"{cpl.reads_of(k + 1)} excludes"
            )


def check_delta_values(cpl: Coupling, out: np.ndarray, rows: np.ndarray | None) -> None:
    """Raise if Δ (N, r, m) is non-finite, or if ``row`` disagrees with it."""
    if not np.all(np.isfinite(out)):
        i, k = np.argwhere(~np.isfinite(out))[0][:2]
        where = (
            "; the probes are standard-normal states: give the Coupling a sampler= that "
            "draws states from its domain"
            if cpl.sampler is None
            else " at a state drawn by its sampler"
        )
        raise NonFiniteError(
            f"{cpl.name}: delta(X, P) is non-finite at subsystem i={i}, order k={k + 1}{where}"
        )
    if rows is None:
        return
    err = float(np.max(np.abs(rows - out))) if rows.shape == out.shape else np.inf
    if not err <= 1e-9 * max(1.0, float(np.max(np.abs(out)))):
        bad = np.abs(rows - out).max(axis=(1, 2)) if rows.shape == out.shape else np.zeros(1)
        i = int(np.argmax(bad))
        raise StructureError(
            f"{cpl.name}: row(X, i, P) differs from delta(X, P)[i] at subsystem i={i} "
            f"(max error {err:.3g})"
        )


def check_graph(cpl: Coupling, X: JointState, dep_at_X: np.ndarray, P: Any = None) -> None:
    """Raise if a supplied ``graph(X, P)`` lacks an edge that the Jacobian at X shows."""
    if cpl.graph is None:
        return
    N = X.shape[0]
    A = adjacency(cpl, X, P)
    needed = np.array(dep_at_X.any(axis=(1, 3))).T
    np.fill_diagonal(needed, False)
    missing = np.argwhere(needed & ~A)
    if len(missing):
        j, i = missing[0]
        raise StructureError(
            f"{cpl.name}: graph(X, P) lacks edge (j={j}, i={i}), but Δ^{i} depends on x^{j}"
        )
    assert A.shape == (N, N)


def first_order_break(cpl: Coupling, X: JointState, P: Any = None) -> tuple[int, int] | None:
    """(j, i) of the first pair that breaks the index order, or None (host-side)."""
    Xa = jnp.asarray(X)
    ok = np.asarray(_sums.order_ok(cpl, Xa, None, P))
    if ok.all():
        return None
    i = int(np.flatnonzero(~ok)[0])
    nb = _sums.structure_of(cpl, Xa)
    fn = cpl.pair_order if cpl.pair_order is not None else cpl.pair_edge
    on = np.asarray(
        _sums.over(cpl, lambda a, b, c, d: _sums.pair_test(cpl, fn, a, b, c, d), Xa, nb, P)
    )
    idx, mask = np.asarray(nb.idx), np.asarray(nb.mask)
    rank = np.asarray(cpl.ranks(Xa[:, 0], P))
    js = [int(j) for j, o, mk in zip(idx[i], on[i], mask[i], strict=True)
          if mk and o and rank[j] > rank[i]]  # fmt: skip
    return (min(js), i)


def _as_adjacency(G: object, n: int, name: str) -> np.ndarray:
    """Boolean (N, N) adjacency from either an adjacency or an integer (E, 2) edge list."""
    arr = np.asarray(G)
    if arr.dtype == bool:
        if arr.shape != (n, n):
            raise ShapeError(
                f"{name}: graph(X, P) adjacency must have shape (N, N), got {arr.shape}"
            )
        A = arr.copy()
    elif np.issubdtype(arr.dtype, np.integer) and arr.ndim == 2 and arr.shape[1] == 2:
        if arr.size and (arr.min() < 0 or arr.max() >= n):
            raise ShapeError(f"{name}: graph(X, P) edge (j, i) out of range 0..{n - 1}")
        A = np.zeros((n, n), dtype=bool)
        A[arr[:, 0], arr[:, 1]] = True
    else:
        raise ShapeError(
            f"{name}: graph(X, P) must be a boolean (N, N) adjacency or integer (E, 2) edges "
            f"(j, i), got dtype {arr.dtype} and shape {arr.shape}"
        )
    np.fill_diagonal(A, False)
    return A
