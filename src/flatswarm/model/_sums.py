"""The sums of a coupling: Δ(X) and its rows, dense or pairwise, over all pairs, neighbour
lists or blocks of rows, and the per-pair tests (edges, order, domain) evaluated the same way.

Pure, jittable and jet-compatible functions of a :class:`Coupling` value. Pairwise sums run over
padded candidates (``Neighbours``): all others, a cell list's, or one agent's own.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .._types import Array, JointState
from ..neighbours._cells import Neighbours, all_others
from ._signature import params_or_empty, slice_params
from ._zeros import maybe_nonzero

if TYPE_CHECKING:
    from ._coupling import Coupling


def pair_value(cpl: Coupling, xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
    assert cpl.pair is not None
    return cpl.pair(xj, xi, params_or_empty(pj), params_or_empty(pi))


def pair_test(
    cpl: Coupling, fn: Callable[..., Array] | None, xj: Array, xi: Array, pj: Any, pi: Any
) -> Array:
    if fn is None:
        return jnp.any(pair_value(cpl, xj, xi, pj, pi) != 0)
    return fn(xj, xi, params_or_empty(pj), params_or_empty(pi))


def gather_others(cpl: Coupling, X: JointState, idx: Array) -> Array:
    """X[idx] with the orders no Δ reads of others left zero: gathers are what neighbour
    sums cost at scale (an (N, K, r, m) gather of all orders is 7x one of positions)."""
    r = X.shape[1]
    keep = cpl.read_orders(r)
    if len(keep) == r:
        return X[idx]
    got = X[:, list(keep)][idx]  # (..., len(keep), m)
    zero = jnp.zeros((*got.shape[:-2], X.shape[2]), X.dtype)
    parts = [got[..., keep.index(s), :] if s in keep else zero for s in range(r)]
    return jnp.stack(parts, axis=-2)


def structure_of(cpl: Coupling, X: JointState, nb: Neighbours | None = None) -> Neighbours:
    """The padded candidates that sums over j run on: ``nb``, a fresh list, the declared
    graph's constant lists, or all pairs."""
    if nb is not None:
        return nb
    if cpl.edges is not None:
        return cpl.static_lists(X.shape[0])  # type: ignore[return-value]
    if cpl.neighbours is not None:
        return cpl.neighbours(jax.lax.stop_gradient(X[:, 0]))
    return all_others(X.shape[0])


def over(
    cpl: Coupling, fn: Callable[..., Array], X: JointState, nb: Neighbours, P: Any = None
) -> Array:
    """``fn(x_j, x_i, p_j, p_i)`` on every padded candidate: (N, K, ...), by gathers."""
    Pn = params_or_empty(P)
    Xj = X[nb.idx]
    Pj = slice_params(Pn, nb.idx)
    inner = jax.vmap(fn, in_axes=(0, None, 0, None))
    return jax.vmap(inner)(Xj, X, Pj, Pn)


def neighbour_sum(cpl: Coupling, X: JointState, nb: Neighbours, P: Any = None) -> Array:
    """Σ over each row's padded candidates of ``pair`` (the orders others read only)."""
    return rows_sum(cpl, X, None, nb.idx, nb.mask, P)


def rows_sum(
    cpl: Coupling, X: JointState, rows: Array | None, idx: Array, mask: Array, P: Any = None
) -> Array:
    """Δ of the given rows (B,) (None: all) from their padded candidates idx, mask (B, K)."""
    Pn = params_or_empty(P)
    Xj = gather_others(cpl, X, idx)
    Pj = slice_params(Pn, idx)
    Xi = X if rows is None else X[rows]
    Pi = Pn if rows is None else slice_params(Pn, rows)
    inner = jax.vmap(partial(pair_value, cpl), in_axes=(0, None, 0, None))
    terms = jax.vmap(inner)(Xj, Xi, Pj, Pi)
    B, K, r, m = terms.shape
    support = pair_support(cpl, X, Pn)
    if len(support) == r * m:
        return jnp.sum(jnp.where(mask[..., None, None], terms, 0.0), axis=1)
    # Only the entries that can be nonzero are summed, each by a static slice: XLA then fuses
    # one value per pair (downwash: F_D), not r·m of them (1.3x faster at 10^5, measured).
    flat = terms.reshape(B, K, r * m)
    sums = [jnp.sum(jnp.where(mask, flat[..., c], 0.0), axis=1) for c in support]
    return from_support(sums, support, (B, r, m))


def from_support(cols: list[Array], support: tuple[int, ...], shape: tuple[int, ...]) -> Array:
    """(..., r, m) of ``shape`` from the columns at the flat entries ``support`` (one (...,) array
    each), zeros elsewhere: a stack, not a scatter (jet has no rule for one)."""
    zero = jnp.zeros(shape[:-2], jnp.result_type(*cols) if cols else jnp.float64)
    at = dict(zip(support, cols, strict=True))
    return jnp.stack([at.get(c, zero) for c in range(shape[-2] * shape[-1])], -1).reshape(shape)


def pair_support(cpl: Coupling, X: JointState, Pn: Any) -> tuple[int, ...]:
    """The flat entries k·m + c of ``pair``'s (r, m) output that can be nonzero (structurally,
    from its jaxpr: :func:`_zeros.maybe_nonzero`), for states like X (N, r, m) and parameters
    like Pn (leading axis N)."""
    x = jax.ShapeDtypeStruct(X.shape[1:], X.dtype)
    one = jax.tree.map(lambda v: jax.ShapeDtypeStruct(jnp.shape(v)[1:], jnp.result_type(v)), Pn)
    mask = maybe_nonzero(partial(pair_value, cpl), x, x, one, one).reshape(-1)
    return tuple(int(c) for c in np.flatnonzero(mask))


def blocked_delta(
    cpl: Coupling, X: JointState, nb: Neighbours, P: Any = None, block: int = 1024
) -> Array:
    """:meth:`neighbour_sum` in blocks of rows scanned one after another, so that each
    block's intermediates stay in cache: twice as fast at 10^5 subsystems on a CPU
    (measured). Not differentiable by jet (a scan); the plant's integrator uses it."""
    N = X.shape[0]
    if N <= block:
        return neighbour_sum(cpl, X, nb, P)
    nblk = -(-N // block)
    pad = nblk * block - N
    idx = jnp.pad(nb.idx, ((0, pad), (0, 0))).reshape(nblk, block, -1)
    mask = jnp.pad(nb.mask, ((0, pad), (0, 0))).reshape(nblk, block, -1)
    rows = jnp.minimum(jnp.arange(nblk * block), N - 1).reshape(nblk, block)

    def one(args: tuple[Array, Array, Array]) -> Array:
        i, mk, rw = args
        return rows_sum(cpl, X, rw, i, mk, P)

    out = jax.lax.map(one, (idx, mask, rows))
    return out.reshape(nblk * block, *X.shape[1:])[:N]


def neighbour_delta(cpl: Coupling, X: JointState, nb: Neighbours, P: Any = None) -> Array:
    """Δ(X) summed over the candidates ``nb``: O(E) over its edge list (segment_sum), else
    O(N·K) over the padded rows. -> (N, r, m)."""
    if nb.src is None or nb.dst is None or nb.live is None:
        return neighbour_sum(cpl, X, nb, P)
    N = X.shape[0]
    Pn = params_or_empty(P)
    Ps = slice_params(Pn, nb.src)
    Pd = slice_params(Pn, nb.dst)
    terms = jax.vmap(partial(pair_value, cpl))(gather_others(cpl, X, nb.src), X[nb.dst], Ps, Pd)
    E, r, m = terms.shape
    # Only the entries that can be nonzero are scattered, each by a static slice: one of eight
    # for downwash (r = 4, m = 2).
    support = pair_support(cpl, X, Pn)
    if not support:
        return jnp.zeros_like(X)
    flat = terms.reshape(E, r * m)
    picked = jnp.where(nb.live[:, None], jnp.stack([flat[:, c] for c in support], axis=1), 0.0)
    sums = jax.ops.segment_sum(picked, nb.dst, num_segments=N, indices_are_sorted=True)
    return from_support([sums[:, j] for j in range(len(support))], support, (N, r, m))


def edges(cpl: Coupling, X: JointState, nb: Neighbours | None = None, P: Any = None) -> Array:
    """(N, K) bool: candidate slot (i, s) of ``structure_of(X, nb)`` is an edge of G(X)."""
    nb = structure_of(cpl, X, nb)
    on = over(cpl, lambda a, b, c, d: pair_test(cpl, cpl.pair_edge, a, b, c, d), X, nb, P)
    return on & nb.mask


def order_ok(cpl: Coupling, X: JointState, nb: Neighbours | None = None, P: Any = None) -> Array:
    """(N,) bool: no j after i in the acyclic order acts on i (lower-triangular couplings).

    The order is the index order, or the state's with an ``order`` key. Only pairs that
    ``pair_order`` marks count, so vehicles far apart may fly in any order. A strongly
    lower-triangular coupling needs no order: all True.
    """
    N = X.shape[0]
    if cpl.structure == "strong" or cpl.pair is None:
        return jnp.ones(N, bool)
    nb = structure_of(cpl, X, nb)
    fn = cpl.pair_order if cpl.pair_order is not None else cpl.pair_edge
    on = over(cpl, lambda a, b, c, d: pair_test(cpl, fn, a, b, c, d), X, nb, P)
    rank = cpl.ranks(X[:, 0], P)
    late = nb.mask & on & (rank[nb.idx] > rank[:, None])
    return ~jnp.any(late, axis=1)


def listed(cpl: Coupling) -> bool:
    """True if the coupling's sums run on neighbour lists (a cell list's or a declared graph's)."""
    return cpl.neighbours is not None or cpl.edges is not None


def masked_delta(
    cpl: Coupling, X: JointState, mask: Array, P: Any = None, nb: Neighbours | None = None
) -> Array:
    """Δ of the sub-network of the subsystems with ``mask`` True (pairwise form only).

    Rows of masked-out subsystems are still computed (from the members' data) but never feed
    a member, so padded slots cannot change what a member gets. With lists ``nb`` (in X's own
    slots), or a declared graph, the sum runs on them. -> (N, r, m).
    """
    if nb is not None or cpl.edges is not None:
        nb = structure_of(cpl, X, nb)
        return rows_sum(cpl, X, None, nb.idx, nb.mask & mask[nb.idx], P)
    N = X.shape[0]
    Pn = params_or_empty(P)

    def on_i(xi: Array, pi: Any, i: Array) -> Array:
        terms = jax.vmap(lambda xj, pj: pair_value(cpl, xj, xi, pj, pi))(X, Pn)
        use = mask & (jnp.arange(N) != i)
        return jnp.sum(jnp.where(use[:, None, None], terms, 0.0), axis=0)

    return jax.vmap(on_i)(X, Pn, jnp.arange(N))


def evaluate(cpl: Coupling, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
    """Δ(X), shape (N, r, m); over the candidates ``nb`` (or a fresh list) with a CellList.

    Inside jet, pass ``nb`` built from the primal flat outputs: the search itself is not
    differentiated.
    """
    if cpl.pair is not None:
        if listed(cpl) or nb is not None:
            return neighbour_delta(cpl, X, structure_of(cpl, X, nb), P)
        return masked_delta(cpl, X, jnp.ones(X.shape[0], bool), P)
    assert cpl.delta is not None
    return cpl.delta(X, params_or_empty(P))


def masked_row(
    cpl: Coupling, X: JointState, i: Array, mask: Array, P: Any = None, nb: Neighbours | None = None
) -> Array:
    """Δ^i of the sub-network with ``mask`` True (pairwise form only), shape (r, m); on the
    lists ``nb`` or the declared graph as :func:`masked_delta`."""
    if nb is not None or cpl.edges is not None:
        nb = structure_of(cpl, X, nb)
        return neighbour_row(cpl, X, i, nb.idx[i], nb.mask[i] & mask[nb.idx[i]], P)
    N = X.shape[0]
    Pn = params_or_empty(P)
    xi, pi = X[i], slice_params(Pn, i)
    terms = jax.vmap(lambda xj, pj: pair_value(cpl, xj, xi, pj, pi))(X, Pn)
    use = mask & (jnp.arange(N) != i)
    return jnp.sum(jnp.where(use[:, None, None], terms, 0.0), axis=0)


def evaluate_row(
    cpl: Coupling, X: JointState, i: Array, P: Any = None, nb: Neighbours | None = None
) -> Array:
    """Δ^i(X), shape (r, m): ``row`` if given, a sum over j for a pairwise coupling."""
    if cpl.row is not None:
        return cpl.row(X, i, params_or_empty(P))
    if cpl.pair is not None and (listed(cpl) or nb is not None):
        nb = structure_of(cpl, X, nb)
        return neighbour_row(cpl, X, i, nb.idx[i], nb.mask[i], P)
    if cpl.pair is not None:
        return masked_row(cpl, X, i, jnp.ones(X.shape[0], bool), P)
    return evaluate(cpl, X, P)[i]


def neighbour_row(
    cpl: Coupling, X: JointState, i: Array, idx: Array, mask: Array, P: Any = None
) -> Array:
    """Δ^i from i's padded candidates ``idx`` (K,) and ``mask`` (K,) alone: O(K)."""
    Pn = params_or_empty(P)
    xi, pi = X[i], slice_params(Pn, i)
    Pj = slice_params(Pn, idx)
    terms = jax.vmap(lambda xj, pj: pair_value(cpl, xj, xi, pj, pi))(gather_others(cpl, X, idx), Pj)
    return jnp.sum(jnp.where(mask[:, None, None], terms, 0.0), axis=0)


def adjacency_pure(cpl: Coupling, X: JointState, P: Any = None) -> Array:
    """G(X) as a boolean (N, N) jax array, ``A[j, i]`` = edge (j, i); jittable."""
    N = X.shape[0]
    if cpl.graph is not None:
        G = jnp.asarray(cpl.graph(X, params_or_empty(P)))
        if G.dtype != jnp.bool_:
            G = jnp.zeros((N, N), bool).at[G[:, 0], G[:, 1]].set(True)
    elif cpl.edges is not None:
        nb = structure_of(cpl, X)
        G = jnp.zeros((N, N), bool).at[nb.idx, jnp.arange(N)[:, None]].max(nb.mask)
    elif cpl.pair is not None:
        Pn = params_or_empty(P)

        def edge(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
            val = pair_value(cpl, xj, xi, pj, pi)
            jac = jax.jacfwd(lambda x: pair_value(cpl, x, xi, pj, pi))(xj)
            return jnp.any(val != 0) | jnp.any(jac != 0)

        G = jax.vmap(jax.vmap(edge, in_axes=(None, 0, None, 0)), in_axes=(0, None, 0, None))(
            X, X, Pn, Pn
        )
    else:
        jac = jax.jacfwd(lambda Y: evaluate(cpl, Y, P))(X)
        G = jnp.any(jac != 0, axis=(1, 2, 4, 5)).T  # [j, i]
    return G & ~jnp.eye(N, dtype=bool)


def in_domain(cpl: Coupling, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
    """(N,) bool: ``domain(X, P)`` and ``pair_domain`` over the candidates; jittable."""
    ok = jnp.ones(X.shape[0], bool)
    if cpl.domain is not None:
        ok = ok & jnp.asarray(cpl.domain(X, params_or_empty(P)))
    if cpl.pair_domain is not None:
        nb = structure_of(cpl, X, nb)
        good = over(cpl, lambda a, b, c, d: pair_test(cpl, cpl.pair_domain, a, b, c, d), X, nb, P)
        ok = ok & ~jnp.any(nb.mask & ~good, axis=1)
    return ok
