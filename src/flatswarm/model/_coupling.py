"""Coupling terms Δ(X) on the joint state (paper Def. 1 and Def. 2): the value a user writes.

Indices: subsystems are 0-based; orders are 1-based as in the paper. ``delta(X, P)[i, k-1]``
is Δ^i_k.

A coupling is given either densely, ``delta(X, P) -> (N, r, m)``, or in pairwise form,
``pair(x_j, x_i, p_j, p_i) -> (r, m)``, the effect of subsystem j on subsystem i, summed over
j ≠ i. Every map takes the parameters last (P with a leading N axis, p_j and p_i the slices of j
and i; ``{}`` when the network has none), as the subsystem's maps do. The
pairwise form is what a single vehicle can evaluate on its own neighbours (the per-agent step of
Algorithm 1), so the library's couplings use it; the dense form is for everything else.

This module holds the value (its maps and declared structure). Its sums are in ``_sums``, the
inference and checks of its structure in ``_structure``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ShapeError, StructureError
from .._types import Adjacency, Array, JointState
from ..neighbours._cells import CellList, Neighbours
from . import _edges, _structure, _sums
from ._signature import check_signature, params_or_empty

Structure = Literal["lower", "strong"]
STRUCTURES: tuple[str, ...] = ("lower", "strong")

#: (field, positional arguments, the call) of every user map a Coupling holds.
_MAPS: tuple[tuple[str, int, str], ...] = (
    ("delta", 2, "delta(X, P)"),
    ("row", 3, "row(X, i, P)"),
    ("graph", 2, "graph(X, P)"),
    ("domain", 2, "domain(X, P)"),
    ("sampler", 3, "sampler(key, n, P)"),
    ("pair", 4, "pair(x_j, x_i, p_j, p_i)"),
    ("pair_edge", 4, "pair_edge(x_j, x_i, p_j, p_i)"),
    ("pair_order", 4, "pair_order(x_j, x_i, p_j, p_i)"),
    ("pair_domain", 4, "pair_domain(x_j, x_i, p_j, p_i)"),
    ("order", 2, "order(y_i, p_i)"),
)


@dataclass(frozen=True)
class Coupling:
    """A coupling Δ(X) whose structure is declared (or inferred) and checked.

    Args:
        delta: ``delta(X, P) -> (N, r, m)`` with X of shape (N, r, m). Row i, order k is Δ^i_k.
            Give either ``delta`` or ``pair``.
        structure: ``"lower"`` (Def. 1: Δ^i_k may use x_{≤k} of anyone and x^j_{k+1} for j < i) or
            ``"strong"`` (Def. 2: Δ^i_k uses x_{≤k} only). The index order is the acyclic order.
        graph: optional ``graph(X, P)`` giving G(X) cheaply, as a boolean (N, N) adjacency with
            ``A[j, i]`` True iff Δ^i depends on x^j, or as an integer (E, 2) array of edges (j, i).
            Self-loops are ignored. Without it the graph is read off the Jacobian of Δ.
        row: optional ``row(X, i, P) -> (r, m)``, ``delta(X, P)[i]`` but cheaper; it is what one
            vehicle evaluates, and what the top-down pass of a lower-triangular map calls.
        acts_on: the 1-based orders k at which Δ_k can be nonzero. None: inferred by the
            :class:`Network` from the Jacobian pattern at its probe states, then checked.
        reads: optional ``{k: (s, ...)}``: the substate orders s of *other* subsystems that Δ^i_k
            reads. It tightens the information sets, e.g. downwash on v̇ reads positions (s = 1)
            and thrusts (s = 3) only. None: inferred like ``acts_on``. Declared values are checked.
        domain: optional ``domain(X, P) -> (N,) bool``, False where subsystem i is outside the set
            where Δ is valid (a singularity, or a broken acyclic order). Checked maps raise there.
        domain_help: what ``domain`` requires, for the error message.
        sampler: optional ``sampler(key, n, P) -> (n, r, m)`` giving states inside the coupling's
            domain, used to probe the structure. Default: standard normal.
        name: label for messages.
        pair: pairwise form ``pair(x_j, x_i, p_j, p_i) -> (r, m)``, x of shape (r, m): the effect
            of j on i. Δ^i = Σ_{j ≠ i} pair(x^j, x^i, p_j, p_i); ``delta``, ``row`` and ``graph``
            are derived from it. ``pair`` must return exact zeros where j does not act on i (use
            ``jnp.where``).
        neighbours: optional :class:`CellList` (pairwise form only): ``pair`` vanishes unless
            y^j − y^i lies in its box, so Δ sums over at most K candidates per subsystem, found
            in O(N log N) from the flat outputs y = x_1. Without it, sums run over all pairs.
        pair_edge: optional ``pair_edge(x_j, x_i, p_j, p_i) -> bool``, the edge (j, i) of G(X)
            pair by pair (default: ``pair`` is not all zero). Communication sets use it.
        pair_order: optional ``pair_order(x_j, x_i, p_j, p_i) -> bool``: True where j's effect
            on i is large enough that j must come before i in the index order (the acyclic order of
            a lower-triangular coupling). Default: ``pair_edge``. Checked only for "lower".
        pair_domain: optional ``pair_domain(x_j, x_i, p_j, p_i) -> bool``, False where the pair
            is singular (e.g. two vehicles at one altitude under downwash); ``in_domain`` is then
            False for i. Evaluated over the same neighbours as ``pair``.
        order: optional ``order(y_i, p_i) -> scalar``, a sort key on one subsystem's flat output:
            the acyclic order is then the ascending order of the keys at the current state
            (:meth:`permutation`), not the index order (downwash: minus the altitude, so the
            vehicle on top comes first). A key rather than a whole permutation so that one agent
            sorts its own members exactly as the network does. It is read on primal values
            (never differentiated), from y, which both Λ (X) and Φ (Z) know; ties keep the index
            order.
        edges: optional declared static graph (pairwise form only): an integer (E, 2) array of
            edges (j, i), or ``edges(n) -> (E, 2)`` so that one coupling serves any N (e.g.
            :func:`chain_edges`). Δ^i then sums ``pair`` over the in-edges of i alone,
            Δ^i = Σ_{(j, i) ∈ E} pair(x^j, x^i, p_j, p_i), and G(X) is E: a chain's information
            sets are tight. No self-loop or repeated edge; under "lower" without an ``order``
            key, j < i on every edge. Excludes ``neighbours`` and ``graph``.
    """

    delta: Callable[..., Array] | None = None
    structure: Structure = "lower"
    graph: Callable[..., Adjacency] | None = None
    row: Callable[..., Array] | None = None
    acts_on: tuple[int, ...] | None = None
    reads: Mapping[int, tuple[int, ...]] | None = None
    domain: Callable[..., Array] | None = None
    domain_help: str = ""
    sampler: Callable[[Array, int, Any], JointState] | None = None
    name: str = "coupling"
    pair: Callable[..., Array] | None = None
    neighbours: CellList | None = None
    pair_edge: Callable[..., Array] | None = None
    pair_order: Callable[..., Array] | None = None
    pair_domain: Callable[..., Array] | None = None
    order: Callable[[Array, Any], Array] | None = None
    edges: _edges.Edges | None = None

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise StructureError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if (self.delta is None) == (self.pair is None):
            raise ShapeError(
                "give exactly one of delta(X, P) -> (N, r, m) or pair(x_j, x_i, p_j, p_i) -> (r, m)"
            )
        if self.pair is None and any(
            getattr(self, k) is not None
            for k in ("neighbours", "pair_edge", "pair_order", "pair_domain", "edges")
        ):
            raise ShapeError(
                "neighbours, edges, pair_edge, pair_order and pair_domain need the pairwise form "
                "pair=..."
            )
        if self.edges is not None:
            self._check_edges()
        if self.neighbours is not None and not isinstance(self.neighbours, CellList):
            raise ShapeError(f"neighbours must be a CellList, got {type(self.neighbours).__name__}")
        for name, n_args, form in _MAPS:
            got = getattr(self, name)
            if got is None:
                continue
            if not callable(got):
                raise ShapeError(f"{self.name}: {name} must be a callable {form}")
            check_signature(got, n_args, f"{self.name}: {name}", form)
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

    def _check_edges(self) -> None:
        for other in ("neighbours", "graph"):
            if getattr(self, other) is not None:
                raise ShapeError(
                    f"{self.name}: give edges= or {other}=, not both (the edges are the graph)"
                )
        if callable(self.edges):
            check_signature(self.edges, 1, f"{self.name}: edges", "edges(n) -> (E, 2)")
            return
        arr = _edges.as_edges(self.edges, self.name)
        if self.ordered_edges:
            _edges.check_order(arr, self.name)
        # A tuple, so that the coupling stays a hashable value.
        object.__setattr__(self, "edges", tuple((int(j), int(i)) for j, i in arr))

    @property
    def ordered_edges(self) -> bool:
        """True if the declared edges must run j < i (a "lower" coupling in the index order)."""
        return self.structure == "lower" and self.order is None

    def static_lists(self, n: int) -> Neighbours | None:
        """The declared graph's constant in-neighbour lists for N = n (None without ``edges``)."""
        if self.edges is None:
            return None
        return _edges.static_neighbours(self.edges, n, self.name, self.ordered_edges)

    def permutation(self, Y: Array, P: Any = None) -> Array:
        """(N,) int: the subsystems in the acyclic order at flat outputs Y (N, m), first the
        one acted on by nobody before it; ``arange(N)`` without an ``order``."""
        N = Y.shape[0]
        if self.order is None:
            return jnp.arange(N)
        keys = jax.vmap(self.order)(jax.lax.stop_gradient(Y), params_or_empty(P))
        return jnp.argsort(keys, stable=True)

    def ranks(self, Y: Array, P: Any = None) -> Array:
        """(N,) int: each subsystem's place in :meth:`permutation`."""
        N = Y.shape[0]
        if self.order is None:
            return jnp.arange(N)
        perm = self.permutation(Y, P)
        return jnp.zeros(N, jnp.int32).at[perm].set(jnp.arange(N, dtype=jnp.int32))

    @property
    def is_pairwise(self) -> bool:
        """True for a coupling given as ``pair(...)``: evaluable on any set of neighbours."""
        return self.pair is not None

    @property
    def declared(self) -> bool:
        """True when both ``acts_on`` and ``reads`` are given (nothing left to infer)."""
        return self.acts_on is not None and self.reads is not None

    def read_orders(self, r: int) -> tuple[int, ...]:
        """0-based substate orders of *other* subsystems that any Δ_k reads (declared/inferred)."""
        out: set[int] = set()
        for k in self.orders(r):
            out.update(s - 1 for s in self.reads_of(k) if s <= r)
        return tuple(sorted(out))

    @property
    def has_row(self) -> bool:
        """True if one row can be evaluated without the others (``row`` or pairwise)."""
        return self.row is not None or self.pair is not None

    @property
    def has_domain(self) -> bool:
        """True if a domain is declared (``domain`` or ``pair_domain``)."""
        return self.domain is not None or self.pair_domain is not None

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

    # -- the user-facing evaluations (the sums live in _sums, the checks in _structure) ---
    def eval(self, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
        """Δ(X, P), shape (N, r, m); see :func:`flatswarm.model._sums.evaluate`."""
        return _sums.evaluate(self, X, P, nb)

    def eval_row(
        self, X: JointState, i: Array, P: Any = None, nb: Neighbours | None = None
    ) -> Array:
        """Δ^i(X, P), shape (r, m); see :func:`flatswarm.model._sums.evaluate_row`."""
        return _sums.evaluate_row(self, X, i, P, nb)

    def in_domain(self, X: JointState, P: Any = None, nb: Neighbours | None = None) -> Array:
        """(N,) bool: ``domain`` and ``pair_domain`` hold (``_sums.in_domain``)."""
        return _sums.in_domain(self, X, P, nb)

    def adjacency(self, X: JointState, P: Any = None) -> np.ndarray:
        """The coupling graph G(X) as a boolean numpy (N, N) matrix, ``A[j, i]`` = edge (j, i)."""
        return _structure.adjacency(self, X, P)
