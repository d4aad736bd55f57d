"""Coupling terms Δ(X) on the joint state (paper Def. 1 and Def. 2), their graph and their checks.

Indices: subsystems are 0-based; orders are 1-based as in the paper. ``delta(X)[i, k-1]`` is Δ^i_k.

A coupling is given either densely, ``delta(X) -> (N, r, m)``, or in pairwise form,
``pair(x_j, x_i) -> (r, m)``, the effect of subsystem j on subsystem i, summed over j ≠ i. The
pairwise form is what a single vehicle can evaluate on its own neighbours (the per-agent step of
Algorithm 1), so the library's couplings use it; the dense form is for everything else.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import NonFiniteError, ShapeError, StructureError
from ._neighbours import CellList, Neighbours, all_others
from ._types import Adjacency, Array, JointState

Structure = Literal["lower", "strong"]
STRUCTURES: tuple[str, ...] = ("lower", "strong")

#: Relative size of the perturbations at which the Jacobian pattern is also read.
PROBE_EPS = 1e-3


def _take(P: Any, i: Array) -> Any:
    """Subsystem i's slice of a parameter pytree with a leading N axis (None stays None)."""
    return None if P is None else jax.tree_util.tree_map(lambda a: a[i], P)


@dataclass(frozen=True)
class Coupling:
    """A coupling Δ(X) whose structure is declared (or inferred) and checked.

    Args:
        delta: ``delta(X) -> (N, r, m)`` with X of shape (N, r, m). Row i, order k is Δ^i_k.
            Give either ``delta`` or ``pair``.
        structure: ``"lower"`` (Def. 1: Δ^i_k may use x_{≤k} of anyone and x^j_{k+1} for j < i) or
            ``"strong"`` (Def. 2: Δ^i_k uses x_{≤k} only). The index order is the acyclic order.
        graph: optional ``graph(X)`` giving G(X) cheaply, either as a boolean (N, N) adjacency with
            ``A[j, i]`` True iff Δ^i depends on x^j, or as an integer (E, 2) array of edges (j, i).
            Self-loops are ignored. Without it the graph is read off the Jacobian of Δ.
        row: optional ``row(X, i) -> (r, m)`` equal to ``delta(X)[i]`` but cheaper; it is what one
            vehicle evaluates, and what the top-down pass of a lower-triangular map calls.
        acts_on: the 1-based orders k at which Δ_k can be nonzero. None: inferred by the
            :class:`Network` from the Jacobian pattern at its probe states, then checked.
        reads: optional ``{k: (s, ...)}``: the substate orders s of *other* subsystems that Δ^i_k
            reads. It tightens the information sets, e.g. downwash on v̇ reads positions (s = 1)
            and thrusts (s = 3) only. None: inferred like ``acts_on``. Declared values are checked.
        domain: optional ``domain(X) -> (N,) bool``, False where subsystem i is outside the region
            where Δ is valid (a singularity, or a broken acyclic order). Checked maps raise there.
        domain_help: what ``domain`` requires, for the error message.
        sampler: optional ``sampler(key, n) -> (n, r, m)`` giving states inside the coupling's
            domain, used to probe the structure. Default: standard normal.
        name: label for messages.
        pair: pairwise form ``pair(x_j, x_i) -> (r, m)``, x of shape (r, m): the effect of j on i.
            Δ^i = Σ_{j ≠ i} pair(x^j, x^i); ``delta``, ``row`` and ``graph`` are derived from it.
            ``pair`` must return exact zeros where j does not act on i (use ``jnp.where``).
        uses_params: call ``delta(X, params=P)``, ``row(X, i, params=P)``, ``graph``, ``domain``
            and ``pair(x_j, x_i, p_j, p_i)`` with the network's per-subsystem parameters (a pytree
            with a leading N axis; p_j, p_i are the slices of j and i).
        neighbours: optional :class:`CellList` (pairwise form only): ``pair`` vanishes unless
            y^j − y^i lies in its box, so Δ sums over at most K candidates per subsystem, found
            in O(N log N) from the flat outputs y = x_1. Without it, sums run over all pairs.
        pair_edge: optional ``pair_edge(x_j, x_i[, p_j, p_i]) -> bool``, the edge (j, i) of G(X)
            pair by pair (default: ``pair`` is not all zero). Communication sets use it.
        pair_order: optional ``pair_order(x_j, x_i[, p_j, p_i]) -> bool``: True where j's effect
            on i is large enough that j must come before i in the index order (the acyclic order of
            a lower-triangular coupling). Default: ``pair_edge``. Checked only for "lower".
        pair_domain: optional ``pair_domain(x_j, x_i[, p_j, p_i]) -> bool``, False where the pair
            is singular (e.g. two vehicles at one altitude under downwash); ``in_domain`` is then
            False for i. Evaluated over the same neighbours as ``pair``.
        order: optional ``order(y_i) -> scalar``, a sort key on one subsystem's flat output y^i:
            the acyclic order is then the ascending order of the keys at the current state
            (:meth:`permutation`), not the index order (downwash: minus the altitude, so the
            vehicle on top comes first). A key rather than a whole permutation so that one agent
            sorts its own members exactly as the network does. It is read on primal values
            (never differentiated), from y, which both Λ (X) and Φ (Z) know; ties keep the index
            order.
    """

    delta: Callable[..., Array] | None = None
    structure: Structure = "lower"
    graph: Callable[..., Adjacency] | None = None
    row: Callable[..., Array] | None = None
    acts_on: tuple[int, ...] | None = None
    reads: Mapping[int, tuple[int, ...]] | None = None
    domain: Callable[..., Array] | None = None
    domain_help: str = ""
    sampler: Callable[[Array, int], JointState] | None = None
    name: str = "coupling"
    pair: Callable[..., Array] | None = None
    uses_params: bool = False
    neighbours: CellList | None = None
    pair_edge: Callable[..., Array] | None = None
    pair_order: Callable[..., Array] | None = None
    pair_domain: Callable[..., Array] | None = None
    order: Callable[[Array], Array] | None = None
    _jit: dict[str, Callable[..., Any]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise StructureError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if (self.delta is None) == (self.pair is None):
            raise ShapeError(
                "give exactly one of delta(X) -> (N, r, m) or pair(x_j, x_i) -> (r, m)"
            )
        fn = self.delta if self.delta is not None else self.pair
        if self.pair is None and any(
            getattr(self, k) is not None
            for k in ("neighbours", "pair_edge", "pair_order", "pair_domain")
        ):
            raise ShapeError(
                "neighbours, pair_edge, pair_order and pair_domain need the pairwise form pair=..."
            )
        if self.neighbours is not None and not isinstance(self.neighbours, CellList):
            raise ShapeError(f"neighbours must be a CellList, got {type(self.neighbours).__name__}")
        if not callable(fn):
            raise ShapeError("delta must be a callable delta(X) -> (N, r, m)")
        if self.acts_on is not None:
            orders = tuple(sorted({int(k) for k in self.acts_on}))
            if any(k < 1 for k in orders):
                raise ShapeError(f"acts_on holds 1-based orders >= 1, got {self.acts_on}")
            object.__setattr__(self, "acts_on", orders)
        if self.reads is not None:
            reads = {int(k): tuple(sorted({int(s) for s in v})) for k, v in self.reads.items()}
            for k, ss in reads.items():
                limit = k + 1 if self.structure == "lower" else k
                if k < 1 or any(s < 1 or s > limit for s in ss):
                    raise StructureError(
                        f"{self.name}: reads[{k}] = {ss} is not allowed by '{self.structure}' "
                        f"structure (orders 1..{limit})"
                    )
            object.__setattr__(self, "reads", reads)

    def permutation(self, Y: Array) -> Array:
        """(N,) int: the subsystems in the acyclic order at flat outputs Y (N, m), first the
        one acted on by nobody before it; ``arange(N)`` without an ``order``."""
        N = Y.shape[0]
        if self.order is None:
            return jnp.arange(N)
        keys = jax.vmap(self.order)(jax.lax.stop_gradient(Y))
        return jnp.argsort(keys, stable=True)

    def ranks(self, Y: Array) -> Array:
        """(N,) int: each subsystem's place in :meth:`permutation`."""
        N = Y.shape[0]
        if self.order is None:
            return jnp.arange(N)
        return jnp.zeros(N, jnp.int32).at[self.permutation(Y)].set(jnp.arange(N, dtype=jnp.int32))

    @property
    def is_pairwise(self) -> bool:
        """True for a coupling given as ``pair(x_j, x_i)``: evaluable on any set of neighbours."""
        return self.pair is not None

    @property
    def declared(self) -> bool:
        """True when both ``acts_on`` and ``reads`` are given (nothing left to infer)."""
        return self.acts_on is not None and self.reads is not None

    # -- evaluation (pure, jittable, jet-compatible) --------------------------------------
    def _pair(self, xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        assert self.pair is not None
        return self.pair(xj, xi, pj, pi) if self.uses_params else self.pair(xj, xi)

    def _pairs(
        self, fn: Callable[..., Array] | None, xj: Array, xi: Array, pj: Any, pi: Any
    ) -> Array:
        if fn is None:
            return jnp.any(self._pair(xj, xi, pj, pi) != 0)
        return fn(xj, xi, pj, pi) if self.uses_params else fn(xj, xi)

    def read_orders(self, r: int) -> tuple[int, ...]:
        """0-based substate orders of *other* subsystems that any Δ_k reads (declared/inferred)."""
        out: set[int] = set()
        for k in self.orders(r):
            out.update(s - 1 for s in self.reads_of(k) if s <= r)
        return tuple(sorted(out))

    def gather_others(self, X: JointState, idx: Array) -> Array:
        """X[idx] with the orders no Δ reads of others left zero: gathers are what neighbour
        sums cost at scale (an (N, K, r, m) gather of all orders is 7x one of positions)."""
        r = X.shape[1]
        keep = self.read_orders(r)
        if len(keep) == r:
            return X[idx]
        got = X[:, list(keep)][idx]  # (..., len(keep), m)
        zero = jnp.zeros((*got.shape[:-2], X.shape[2]), X.dtype)
        parts = [got[..., keep.index(s), :] if s in keep else zero for s in range(r)]
        return jnp.stack(parts, axis=-2)

    def neighbour_lists(self, Y: Array) -> Neighbours | None:
        """Candidates from the flat outputs Y (N, m); None without a :class:`CellList`."""
        return None if self.neighbours is None else self.neighbours(Y)

    def structure_of(self, X: JointState, nb: Neighbours | None = None) -> Neighbours:
        """The padded candidates that sums over j run on: ``nb``, a fresh list, or all pairs."""
        if nb is not None:
            return nb
        if self.neighbours is not None:
            return self.neighbours(jax.lax.stop_gradient(X[:, 0]))
        return all_others(X.shape[0])

    def over(self, fn: Callable[..., Array], X: JointState, nb: Neighbours, P: Any = None) -> Array:
        """``fn(x_j, x_i, p_j, p_i)`` on every padded candidate: (N, K, ...), by gathers."""
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)
        Xj = X[nb.idx]
        Pj = jax.tree_util.tree_map(lambda a: a[nb.idx], Pn)
        inner = jax.vmap(fn, in_axes=(0, None, 0, None))
        return jax.vmap(inner)(Xj, X, Pj, Pn)

    def neighbour_sum(self, X: JointState, nb: Neighbours, P: Any = None) -> Array:
        """Σ over each row's padded candidates of ``pair`` (the orders others read only)."""
        return self.rows_sum(X, None, nb.idx, nb.mask, P)

    def rows_sum(
        self, X: JointState, rows: Array | None, idx: Array, mask: Array, P: Any = None
    ) -> Array:
        """Δ of the given rows (B,) (None: all) from their padded candidates idx, mask (B, K)."""
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)
        Xj = self.gather_others(X, idx)
        Pj = jax.tree_util.tree_map(lambda a: a[idx], Pn)
        Xi = X if rows is None else X[rows]
        Pi = Pn if rows is None else jax.tree_util.tree_map(lambda a: a[rows], Pn)
        inner = jax.vmap(self._pair, in_axes=(0, None, 0, None))
        terms = jax.vmap(inner)(Xj, Xi, Pj, Pi)
        return jnp.sum(jnp.where(mask[..., None, None], terms, 0.0), axis=1)

    def blocked_delta(
        self, X: JointState, nb: Neighbours, P: Any = None, block: int = 1024
    ) -> Array:
        """:meth:`neighbour_sum` in blocks of rows scanned one after another, so that each
        block's intermediates stay in cache: twice as fast at 10^5 subsystems on a CPU
        (measured). Not differentiable by jet (a scan); the plant's integrator uses it."""
        N = X.shape[0]
        if N <= block:
            return self.neighbour_sum(X, nb, P)
        nblk = -(-N // block)
        pad = nblk * block - N
        idx = jnp.pad(nb.idx, ((0, pad), (0, 0))).reshape(nblk, block, -1)
        mask = jnp.pad(nb.mask, ((0, pad), (0, 0))).reshape(nblk, block, -1)
        rows = jnp.minimum(jnp.arange(nblk * block), N - 1).reshape(nblk, block)

        def one(args: tuple[Array, Array, Array]) -> Array:
            i, mk, rw = args
            return self.rows_sum(X, rw, i, mk, P)

        out = jax.lax.map(one, (idx, mask, rows))
        return out.reshape(nblk * block, *X.shape[1:])[:N]

    def neighbour_delta(self, X: JointState, nb: Neighbours, P: Any = None) -> Array:
        """Δ(X) summed over the candidates ``nb``: O(E) over its edge list (segment_sum), else
        O(N·K) over the padded rows. -> (N, r, m)."""
        if nb.src is None or nb.dst is None or nb.live is None:
            return self.neighbour_sum(X, nb, P)
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)
        Ps = jax.tree_util.tree_map(lambda a: a[nb.src], Pn)
        Pd = jax.tree_util.tree_map(lambda a: a[nb.dst], Pn)
        terms = jax.vmap(self._pair)(self.gather_others(X, nb.src), X[nb.dst], Ps, Pd)
        # Only the acting orders are summed: a quarter of the scatter for downwash (r = 4).
        rows = list(self.orders(X.shape[1]))
        terms = jnp.where(nb.live[:, None, None], terms[:, [k - 1 for k in rows]], 0.0)
        sums = jax.ops.segment_sum(terms, nb.dst, num_segments=N, indices_are_sorted=True)
        zero = jnp.zeros((N, X.shape[2]), sums.dtype)
        parts = [sums[:, rows.index(k)] if k in rows else zero for k in range(1, X.shape[1] + 1)]
        return jnp.stack(parts, axis=1)  # not a scatter: jet has no rule for one

    def edges(self, X: JointState, nb: Neighbours | None = None, P: Any = None) -> Array:
        """(N, K) bool: candidate slot (i, s) of ``structure_of(X, nb)`` is an edge of G(X)."""
        nb = self.structure_of(X, nb)
        on = self.over(lambda a, b, c, d: self._pairs(self.pair_edge, a, b, c, d), X, nb, P)
        return on & nb.mask

    def order_ok(self, X: JointState, nb: Neighbours | None = None, P: Any = None) -> Array:
        """(N,) bool: no j after i in the acyclic order acts on i (lower-triangular couplings).

        The order is the index order, or the state's with an ``order`` key. Only pairs that
        ``pair_order`` marks count, so vehicles far apart may fly in any order. A strongly
        lower-triangular coupling needs no order: all True.
        """
        N = X.shape[0]
        if self.structure == "strong" or self.pair is None:
            return jnp.ones(N, bool)
        nb = self.structure_of(X, nb)
        fn = self.pair_order if self.pair_order is not None else self.pair_edge
        on = self.over(lambda a, b, c, d: self._pairs(fn, a, b, c, d), X, nb, P)
        rank = self.ranks(X[:, 0])
        late = nb.mask & on & (rank[nb.idx] > rank[:, None])
        return ~jnp.any(late, axis=1)

    def first_order_break(self, X: JointState, P: Any = None) -> tuple[int, int] | None:
        """(j, i) of the first pair that breaks the index order, or None (host-side)."""
        Xa = jnp.asarray(X)
        ok = np.asarray(self.order_ok(Xa, None, P))
        if ok.all():
            return None
        i = int(np.flatnonzero(~ok)[0])
        nb = self.structure_of(Xa)
        fn = self.pair_order if self.pair_order is not None else self.pair_edge
        on = np.asarray(self.over(lambda a, b, c, d: self._pairs(fn, a, b, c, d), Xa, nb, P))
        idx, mask = np.asarray(nb.idx), np.asarray(nb.mask)
        rank = np.asarray(self.ranks(Xa[:, 0]))
        js = [int(j) for j, o, mk in zip(idx[i], on[i], mask[i], strict=True)
              if mk and o and rank[j] > rank[i]]  # fmt: skip
        return (min(js), i)

    def masked_delta(self, X: JointState, mask: Array, P: Any = None) -> Array:
        """Δ of the sub-network of the subsystems with ``mask`` True (pairwise form only).

        Rows of masked-out subsystems are still computed (from the members' data) but never feed
        a member, so padded slots cannot change what a member gets. -> (N, r, m).
        """
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)

        def on_i(xi: Array, pi: Any, i: Array) -> Array:
            terms = jax.vmap(lambda xj, pj: self._pair(xj, xi, pj, pi))(X, Pn)
            use = mask & (jnp.arange(N) != i)
            return jnp.sum(jnp.where(use[:, None, None], terms, 0.0), axis=0)

        return jax.vmap(on_i)(X, Pn, jnp.arange(N))

    def eval(self, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
        """Δ(X), shape (N, r, m); over the candidates ``nb`` (or a fresh list) with a CellList.

        Inside jet, pass ``nb`` built from the primal flat outputs: the search itself is not
        differentiated.
        """
        if self.pair is not None:
            if self.neighbours is not None or nb is not None:
                return self.neighbour_delta(X, self.structure_of(X, nb), P)
            return self.masked_delta(X, jnp.ones(X.shape[0], bool), P)
        assert self.delta is not None
        return self.delta(X, params=P) if self.uses_params else self.delta(X)

    def masked_row(self, X: JointState, i: Array, mask: Array, P: Any = None) -> Array:
        """Δ^i of the sub-network with ``mask`` True (pairwise form only), shape (r, m)."""
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)
        xi, pi = X[i], _take(Pn, i)
        terms = jax.vmap(lambda xj, pj: self._pair(xj, xi, pj, pi))(X, Pn)
        use = mask & (jnp.arange(N) != i)
        return jnp.sum(jnp.where(use[:, None, None], terms, 0.0), axis=0)

    def eval_row(
        self, X: JointState, i: Array, P: Any = None, nb: Neighbours | None = None
    ) -> Array:
        """Δ^i(X), shape (r, m): ``row`` if given, a sum over j for a pairwise coupling."""
        if self.row is not None:
            return self.row(X, i, params=P) if self.uses_params else self.row(X, i)
        if self.pair is not None and (self.neighbours is not None or nb is not None):
            nb = self.structure_of(X, nb)
            return self.neighbour_row(X, i, nb.idx[i], nb.mask[i], P)
        if self.pair is not None:
            return self.masked_row(X, i, jnp.ones(X.shape[0], bool), P)
        return self.eval(X, P)[i]

    def neighbour_row(
        self, X: JointState, i: Array, idx: Array, mask: Array, P: Any = None
    ) -> Array:
        """Δ^i from i's padded candidates ``idx`` (K,) and ``mask`` (K,) alone: O(K)."""
        N = X.shape[0]
        Pn = P if P is not None else jnp.zeros(N)
        xi, pi = X[i], _take(Pn, i)
        Pj = jax.tree_util.tree_map(lambda a: a[idx], Pn)
        terms = jax.vmap(lambda xj, pj: self._pair(xj, xi, pj, pi))(self.gather_others(X, idx), Pj)
        return jnp.sum(jnp.where(mask[:, None, None], terms, 0.0), axis=0)

    @property
    def has_row(self) -> bool:
        """True if one row can be evaluated without the others (``row`` or pairwise)."""
        return self.row is not None or self.pair is not None

    def adjacency_pure(self, X: JointState, P: Any = None) -> Array:
        """G(X) as a boolean (N, N) jax array, ``A[j, i]`` = edge (j, i); jittable."""
        N = X.shape[0]
        if self.graph is not None:
            G = jnp.asarray(self.graph(X, params=P) if self.uses_params else self.graph(X))
            if G.dtype != jnp.bool_:
                G = jnp.zeros((N, N), bool).at[G[:, 0], G[:, 1]].set(True)
        elif self.pair is not None:
            Pn = P if P is not None else jnp.zeros(N)

            def edge(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
                val = self._pair(xj, xi, pj, pi)
                jac = jax.jacfwd(lambda x: self._pair(x, xi, pj, pi))(xj)
                return jnp.any(val != 0) | jnp.any(jac != 0)

            G = jax.vmap(jax.vmap(edge, in_axes=(None, 0, None, 0)), in_axes=(0, None, 0, None))(
                X, X, Pn, Pn
            )
        else:
            jac = jax.jacfwd(lambda Y: self.eval(Y, P))(X)
            G = jnp.any(jac != 0, axis=(1, 2, 4, 5)).T  # [j, i]
        return G & ~jnp.eye(N, dtype=bool)

    @property
    def has_domain(self) -> bool:
        """True if a domain is declared (``domain`` or ``pair_domain``)."""
        return self.domain is not None or self.pair_domain is not None

    def in_domain(self, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
        """(N,) bool: ``domain(X)`` and ``pair_domain`` over the candidates; jittable."""
        ok = jnp.ones(X.shape[0], bool)
        if self.domain is not None:
            ok = ok & jnp.asarray(self.domain(X, params=P) if self.uses_params else self.domain(X))
        if self.pair_domain is not None:
            nb = self.structure_of(X, nb)
            good = self.over(lambda a, b, c, d: self._pairs(self.pair_domain, a, b, c, d), X, nb, P)
            ok = ok & ~jnp.any(nb.mask & ~good, axis=1)
        return ok

    # -- declared structure ---------------------------------------------------------------
    def orders(self, r: int) -> tuple[int, ...]:
        """1-based orders at which Δ acts, clipped to 1..r."""
        if self.acts_on is None:
            return tuple(range(1, r + 1))
        return tuple(k for k in self.acts_on if k <= r)

    def reads_of(self, k: int) -> tuple[int, ...]:
        """Substate orders of other subsystems that Δ_k may read (declared, or all allowed)."""
        if self.reads is not None and k in self.reads:
            return self.reads[k]
        return tuple(range(1, k + 2 if self.structure == "lower" else k + 1))

    def read_map(self, r: int) -> dict[int, tuple[int, ...]]:
        """``{k: reads_of(k)}`` for the acting orders k ≤ r, with order r+1 (u) dropped."""
        return {k: tuple(s for s in self.reads_of(k) if s <= r) for k in self.orders(r)}

    def adjacency(self, X: JointState, P: Any = None) -> np.ndarray:
        """The coupling graph G(X) as a boolean numpy (N, N) matrix, ``A[j, i]`` = edge (j, i)."""
        if self.graph is not None:
            G = self.graph(jnp.asarray(X), params=P) if self.uses_params else self.graph(X)
            A = _as_adjacency(G, X.shape[0], self.name)
        elif self.pair is not None:
            A = np.array(self._jitted("adjacency", self.adjacency_pure)(jnp.asarray(X), P))
        else:
            A = np.array(self.pattern(jnp.asarray(X)[None], P).any(axis=(0, 2, 4)).T)
        np.fill_diagonal(A, False)
        return A

    # -- Jacobian pattern, inference and checks -------------------------------------------
    def _jitted(self, key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        # Kept on the instance (not a module-level cache): jit caches per shape itself.
        if key not in self._jit:
            self._jit[key] = jax.jit(fn)
        return self._jit[key]

    def pattern(
        self, Xs: Array, P: Any = None, *, probes: int = 2, rows: Array | None = None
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
        return np.asarray(self.pattern_points(Xs, P, probes=probes, rows=rows).any(axis=1))

    def pattern_points(
        self, Xs: Array, P: Any = None, *, probes: int = 2, rows: Array | None = None
    ) -> np.ndarray:
        """Like :meth:`pattern`, unreduced: ``dep[b, p, ...]``, p = 0 the state itself."""
        rows_key = None if rows is None else tuple(int(i) for i in np.asarray(rows))
        fn = self._jitted(f"pattern:{rows_key}:{probes}", self.pattern_fn(rows, probes))
        return np.asarray(fn(jnp.asarray(Xs, dtype=jnp.float64), P))

    def pattern_fn(
        self, rows: np.ndarray | Array | None = None, probes: int = 2
    ) -> Callable[[Array, Any], Array]:
        """The pure function behind :meth:`pattern_points`: (Xs (B, N, r, m), P) -> dep."""
        rows_key = None if rows is None else tuple(int(i) for i in np.asarray(rows))

        def pairwise(X: Array, P: Any) -> Array:
            # Pair by pair, forward mode: O(rows · N), and a singular self-term (x_j = x_i) that
            # the sum masks out never reaches the pattern as a NaN.
            N = X.shape[0]
            Pn = P if P is not None else jnp.zeros(N)
            idx = jnp.arange(N) if rows_key is None else jnp.asarray(rows_key)

            def row(i: Array) -> Array:
                xi, pi = X[i], _take(Pn, i)
                Jj, Ji = jax.vmap(
                    lambda xj, pj: jax.jacfwd(lambda a, b: self._pair(a, b, pj, pi), (0, 1))(xj, xi)
                )(X, Pn)  # (N, r, m, r, m) each
                other = jnp.arange(N) != i
                dj = jnp.where(other[:, None, None], jnp.any(Jj != 0, axis=(2, 4)), False)
                di = jnp.any(jnp.where(other[:, None, None, None, None], Ji != 0, False), axis=0)
                di = jnp.any(di, axis=(1, 3))  # (r, r): Δ^i_k on x^i_s
                dep = jnp.transpose(dj, (1, 0, 2))  # (r, N, r)
                return dep | (jnp.arange(N) == i)[None, :, None] & di[:, None, :]

            return jax.vmap(row)(idx)

        def one(X: Array, P: Any) -> Array:
            if self.pair is not None:
                return pairwise(X, P)
            if rows_key is None:
                jac = jax.jacfwd(lambda Y: self.eval(Y, P))(X)  # (N, r, m, N, r, m)
            else:
                idx = jnp.asarray(rows_key)
                fn = lambda Y: jax.vmap(lambda i: self.eval_row(Y, i, P))(idx)  # noqa: E731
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

    def infer(self, dep: np.ndarray, values: np.ndarray, r: int) -> Coupling:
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
        acts = self.acts_on
        if acts is None:
            acts = tuple(k + 1 for k in range(r) if d[:, k].any() or values[k] != 0)
        reads = self.reads
        if reads is None:
            reads = {
                k: tuple(s + 1 for s in range(r) if others[:, k - 1, :, s].any()) for k in acts
            }
        return replace(self, acts_on=acts, reads=reads)

    def check_pattern(self, dep: np.ndarray, r: int, rows: np.ndarray | None = None) -> None:
        """Raise :class:`StructureError` on the first dependency the declaration forbids."""
        d = np.asarray(dep.any(axis=0))  # (I, r, N, r)
        row_ids = np.arange(d.shape[0]) if rows is None else np.asarray(rows)
        acting = set(self.orders(r))
        for ii, k, j, s in np.argwhere(d):
            i = int(row_ids[ii])
            bad_order = (k + 1) not in acting
            if self.structure == "strong":
                allowed = s <= k
            else:
                allowed = s <= k or (s == k + 1 and j < i)
            if bad_order:
                whose = "its own" if j == i else f"subsystem j={j}'s"
                raise StructureError(
                    f"{self.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) depends on "
                    f"{whose} substate order {s + 1}, but acts_on={self.acts_on} excludes order "
                    f"{k + 1}"
                )
            if not allowed:
                rule = (
                    "strong lower-triangular coupling allows only substate orders <= k"
                    if self.structure == "strong"
                    else "lower-triangular coupling allows orders <= k of any subsystem, and "
                    "order k+1 only of subsystems j < i"
                )
                raise StructureError(
                    f"{self.name}: declared '{self.structure}', but Δ^{i}_{k + 1} (subsystem "
                    f"i={i}, order k={k + 1}) depends on subsystem j={j}, substate order {s + 1}"
                    f" (x^{j}_{s + 1}); {rule}"
                )
            if j != i and (s + 1) not in self.reads_of(k + 1):
                raise StructureError(
                    f"{self.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) depends on "
                    f"subsystem j={j}, substate order {s + 1}, which reads[{k + 1}] = "
                    f"{self.reads_of(k + 1)} excludes"
                )

    def check_delta_values(self, out: np.ndarray, rows: np.ndarray | None) -> None:
        """Raise if Δ (N, r, m) is non-finite, or if ``row`` disagrees with it."""
        if not np.all(np.isfinite(out)):
            i, k = np.argwhere(~np.isfinite(out))[0][:2]
            where = (
                "; the probes are standard-normal states: give the Coupling a sampler= that "
                "draws states from its domain"
                if self.sampler is None
                else " at a state drawn by its sampler"
            )
            raise NonFiniteError(
                f"{self.name}: delta(X) is non-finite at subsystem i={i}, order k={k + 1}{where}"
            )
        if rows is None:
            return
        err = float(np.max(np.abs(rows - out))) if rows.shape == out.shape else np.inf
        if not err <= 1e-9 * max(1.0, float(np.max(np.abs(out)))):
            bad = np.abs(rows - out).max(axis=(1, 2)) if rows.shape == out.shape else np.zeros(1)
            i = int(np.argmax(bad))
            raise StructureError(
                f"{self.name}: row(X, i) differs from delta(X)[i] at subsystem i={i} "
                f"(max error {err:.3g})"
            )

    def check_graph(self, X: JointState, dep_at_X: np.ndarray, P: Any = None) -> None:
        """Raise if a supplied ``graph(X)`` lacks an edge that the Jacobian at X shows."""
        if self.graph is None:
            return
        N = X.shape[0]
        A = self.adjacency(X, P)
        needed = np.array(dep_at_X.any(axis=(1, 3))).T
        np.fill_diagonal(needed, False)
        missing = np.argwhere(needed & ~A)
        if len(missing):
            j, i = missing[0]
            raise StructureError(
                f"{self.name}: graph(X) lacks edge (j={j}, i={i}), but Δ^{i} depends on x^{j}"
            )
        assert A.shape == (N, N)


def _as_adjacency(G: object, n: int, name: str) -> np.ndarray:
    """Boolean (N, N) adjacency from either an adjacency or an integer (E, 2) edge list."""
    arr = np.asarray(G)
    if arr.dtype == bool:
        if arr.shape != (n, n):
            raise ShapeError(f"{name}: graph(X) adjacency must have shape (N, N), got {arr.shape}")
        A = arr.copy()
    elif np.issubdtype(arr.dtype, np.integer) and arr.ndim == 2 and arr.shape[1] == 2:
        if arr.size and (arr.min() < 0 or arr.max() >= n):
            raise ShapeError(f"{name}: graph(X) edge (j, i) out of range 0..{n - 1}")
        A = np.zeros((n, n), dtype=bool)
        A[arr[:, 0], arr[:, 1]] = True
    else:
        raise ShapeError(
            f"{name}: graph(X) must be a boolean (N, N) adjacency or integer (E, 2) edges (j, i), "
            f"got dtype {arr.dtype} and shape {arr.shape}"
        )
    np.fill_diagonal(A, False)
    return A
