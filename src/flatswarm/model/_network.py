"""A network of N pure-feedback subsystems joined by a coupling: the user-facing shell.

The maps are pure functions composed and jitted once at construction; the methods here only check
input, call them, and turn a non-finite, singular or inconsistent result into an error naming
where it occurred.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import NonFiniteError, ShapeError
from .._types import Array, FlatState, JointInput, JointState, VirtualInput
from . import _graph, _guards, _sums, _validation
from ._coupling import Coupling
from ._flatmap import build_flat_to_state, build_state_to_flat, build_vector_field, stage_kinds
from ._subsystem import SINGULAR_RCOND, PureFeedbackSystem


def _as_float(name: str, a: object, shape: tuple[int, ...]) -> Array:
    try:
        arr = jnp.asarray(a, dtype=jnp.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a float array of shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {tuple(arr.shape)}")
    bad = ~np.isfinite(np.asarray(arr))
    if bad.any():
        idx = tuple(int(v) for v in np.argwhere(bad)[0])
        raise NonFiniteError(f"{name} has a non-finite value at index {idx}")
    return arr


def _leaf_name(path: tuple[Any, ...]) -> str:
    return "params" + "".join(str(p) for p in path)


def broadcast_params(sub: PureFeedbackSystem, n: int, params: Any) -> Any:
    """Per-subsystem parameters with a leading N axis, checked; None if nobody takes any."""
    if params is None:
        if sub.params is None:
            return None
        return jax.tree_util.tree_map(
            lambda a: jnp.broadcast_to(jnp.asarray(a, dtype=jnp.float64), (n, *jnp.shape(a))),
            sub.params,
        )
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    if not leaves:
        raise ShapeError("params must be a pytree of arrays with a leading N axis, got no leaves")
    out = []
    for path, leaf in leaves:
        name = _leaf_name(path)
        try:
            arr = jnp.asarray(leaf, dtype=jnp.float64)
        except (TypeError, ValueError):
            raise ShapeError(f"{name} must be numeric, got {type(leaf).__name__}") from None
        if arr.ndim == 0 or arr.shape[0] != n:
            raise ShapeError(
                f"{name} must have a leading axis of length N = {n} (one value per subsystem), "
                f"got shape {tuple(arr.shape)}"
            )
        if not isinstance(arr, jax.core.Tracer):  # a traced sweep parameter is checked by its run
            bad = ~np.isfinite(np.asarray(arr))
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise NonFiniteError(f"{name} is non-finite at subsystem i={i}")
        out.append(arr)
    return jax.tree_util.tree_unflatten(treedef, out)


@dataclass(frozen=True)
class Network:
    """N pure-feedback subsystems coupled by Δ (Theorems 1–2).

    Args:
        subsystem: the :class:`PureFeedbackSystem` every node runs.
        n: number of subsystems N ≥ 1. Index order is the acyclic order of the coupling.
        coupling: a :class:`Coupling`, or None for the uncoupled network.
        params: per-subsystem parameters, a pytree whose leaves have a leading N axis (e.g.
            ``{"mass": (N,), "inertia": (N,)}``). Subsystem i's slice is passed to its f̄_k and h_k
            and the coupling's maps, as their last argument. Default: the subsystem's own
            ``params``, repeated N times, or ``{}``.
        validate: probe at construction, at a few sampled states: the maps' shapes, Assumption 2
            (h_k inverts f̄_k), the coupling's structure (its Jacobian pattern: the whole of it when
            N·r·m ≤ 1024, else a sample of rows), and that jet can trace the maps. ``acts_on`` and
            ``reads`` that the coupling leaves out are inferred from that pattern. Default True;
            False skips all of it (undeclared structure then defaults to everything Def. 1/2
            allows, which is correct but slower).
        guard: the checked maps also verify their own result by the round trip (Φ∘Λ = id, or
            Λ∘(Φ, Ψ) = id) and raise, naming subsystem and order, where it fails: an inverse that
            is right only on part of the state space, or a structure the probes missed.
        seed: seed of the probe states.

    Attributes:
        coupling: the coupling with its structure resolved (declared fields kept, missing ones
            inferred); ``inferred`` lists which fields were inferred.
    """

    subsystem: PureFeedbackSystem
    n: int
    coupling: Coupling | None = None
    params: Any = None
    validate: bool = True
    guard: bool = True
    seed: int = 0
    inferred: tuple[str, ...] = field(init=False, default=())
    _maps: dict[str, Callable[..., Any]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        sub, cpl = self.subsystem, self.coupling
        _validation.check_parts(sub, self.n, cpl)
        P = broadcast_params(sub, int(self.n), self.params)
        object.__setattr__(self, "params", P)
        if self.validate:
            cpl, inferred = _validation.validate(self, P)
            object.__setattr__(self, "inferred", inferred)
            object.__setattr__(self, "coupling", cpl)
        self._build(P)

    # -- construction ---------------------------------------------------------------------
    def _build(self, P: Any) -> None:
        sub, cpl = self.subsystem, self.coupling
        f2s = build_flat_to_state(sub, cpl)
        s2f = build_state_to_flat(sub, cpl)
        field_ = build_vector_field(sub, cpl)
        reg = jax.vmap(sub.regularity, in_axes=(0, 0, None if P is None else 0))

        maps: dict[str, Callable[..., Any]] = {
            "flat_to_state": jax.jit(lambda Z, V: f2s(Z, V, P, None)),
            "state_to_flat": jax.jit(lambda X, U: s2f(X, U, P, None)),
            "vector_field": jax.jit(lambda X, U: field_(X, U, P, None)),
            "regularity": jax.jit(lambda X, U: reg(X, U, P)),
            "domain": jax.jit(lambda X: _sums.in_domain(cpl, X, P)) if cpl else (lambda X: None),
            "order": jax.jit(lambda X: _sums.order_ok(cpl, X, None, P))
            if cpl
            else (lambda X: None),
        }
        object.__setattr__(self, "_maps", maps)

    # -- shapes ---------------------------------------------------------------------------
    @property
    def r(self) -> int:
        """Relative degree."""
        return self.subsystem.relative_degree

    @property
    def m(self) -> int:
        """Block size."""
        return self.subsystem.block_dim

    @property
    def state_shape(self) -> tuple[int, int, int]:
        """(N, r, m)."""
        return (self.n, self.r, self.m)

    @property
    def stages(self) -> tuple[str, ...]:
        """How orders k = 2..r+1 of Theorem 2 are evaluated: uncoupled, parallel or top-down."""
        return stage_kinds(self.subsystem, self.coupling)

    def with_params(self, params: Any) -> Network:
        """The same network with other per-subsystem parameters (validated again)."""
        return Network(
            self.subsystem, self.n, self.coupling, params=params, validate=self.validate,
            guard=self.guard, seed=self.seed,
        )  # fmt: skip

    # -- pure maps (jitted, no checks): for use inside user jit/scan ----------------------
    @property
    def pure_flat_to_state(
        self,
    ) -> Callable[[FlatState, VirtualInput], tuple[JointState, JointInput]]:
        """Jitted (Z, V) -> (X, U) without input checks; safe to call inside jit."""
        return self._maps["flat_to_state"]

    @property
    def pure_state_to_flat(
        self,
    ) -> Callable[[JointState, JointInput | None], tuple[FlatState, VirtualInput | None]]:
        """Jitted (X, U | None) -> (Z, V | None) without input checks."""
        return self._maps["state_to_flat"]

    @property
    def pure_vector_field(self) -> Callable[[JointState, JointInput], JointState]:
        """Jitted joint dynamics f(X, U) = f̄(X, U) + Δ(X)."""
        return self._maps["vector_field"]

    def maps(self) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
        """The unjitted pure builders ``(flat_to_state, state_to_flat, vector_field)``.

        Each takes ``(…, P, mask=None, nb=None)`` (see ``_flatmap``): a mask selects a
        sub-network, ``nb`` gives neighbour lists built elsewhere (else they are built from the
        flat outputs). Controllers compose them into their own compiled loops.
        """
        sub, cpl = self.subsystem, self.coupling
        return (
            build_flat_to_state(sub, cpl),
            build_state_to_flat(sub, cpl),
            build_vector_field(sub, cpl),
        )

    # -- checked maps ---------------------------------------------------------------------
    def vector_field(self, X: JointState, U: JointInput) -> JointState:
        """Joint dynamics f(X, U), shape (N, r, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        _guards.check_domain(self, X, order=False)  # the dynamics need no order, only the flat map
        out = self.pure_vector_field(X, U)
        _guards.check_finite(self, "vector field", out)
        return out

    def state_to_flat(self, X: JointState) -> FlatState:
        """Λ: state X (N, r, m) -> flat state Z (N, r, m); Z[i, q] is the q-th derivative of y^i."""
        X = _as_float("X", X, self.state_shape)
        _guards.check_domain(self, X)
        zero = jnp.zeros((self.n, self.m))
        # Λ with U = 0: y^(≤ r-1) never reads u, and the guard's maps are then the two compiled
        # for flat_to_state, not two more.
        Z, _ = self.pure_state_to_flat(X, zero)
        _guards.check_finite(self, "flat state Z", Z)
        if self.guard:
            X2, _ = self.pure_flat_to_state(Z, zero)
            _guards.guard_states(self, np.asarray(X2), np.asarray(X), "Φ(Λ(X))", "X")
        return Z

    def state_input_to_flat(self, X: JointState, U: JointInput) -> tuple[FlatState, VirtualInput]:
        """(X, U) -> (Z, V) with V = y^(r), shape (N, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        _guards.check_domain(self, X)
        Z, V = self.pure_state_to_flat(X, U)
        assert V is not None
        _guards.check_finite(self, "flat state Z", Z)
        _guards.check_finite(self, "virtual input V", V[:, None], order_offset=self.r)
        if self.guard:
            X2, U2 = self.pure_flat_to_state(Z, V)
            back = np.concatenate([np.asarray(X2), np.asarray(U2)[:, None]], axis=1)
            want = np.concatenate([np.asarray(X), np.asarray(U)[:, None]], axis=1)
            _guards.guard_states(self, back, want, "(Φ, Ψ)(Λ(X, U))", "(X, U)")
        return Z, V

    def flat_to_state(self, Z: FlatState, V: VirtualInput) -> tuple[JointState, JointInput]:
        """(Φ, Ψ): flat state Z (N, r, m) and V = y^(r) (N, m) -> state X (N, r, m), input U (N, m).

        Raises:
            SingularityError: the recovered point violates Assumption 1 (named by i and order k),
                or lies outside the coupling's domain.
            NonFiniteError: the map produced NaN/inf (named by i and order k).
            StructureError: the residual guard failed (named by i and order k).
        """
        Z = _as_float("Z", Z, self.state_shape)
        V = _as_float("V", V, (self.n, self.m))
        X, U = self.pure_flat_to_state(Z, V)
        # A singular point is the usual cause of non-finite higher orders: name it first.
        _guards.check_regular(self, X, U)
        _guards.check_finite(self, "state X", X)
        _guards.check_finite(self, "input U", U[:, None], order_offset=self.r)
        _guards.check_domain(self, X)
        if self.guard:
            Z2, V2 = self.pure_state_to_flat(X, U)
            back = np.concatenate([np.asarray(Z2), np.asarray(V2)[:, None]], axis=1)
            want = np.concatenate([np.asarray(Z), np.asarray(V)[:, None]], axis=1)
            _guards.guard_flat(self, back, want)
        return X, U

    def check_regularity(
        self, X: JointState, U: JointInput, *, rcond: float = SINGULAR_RCOND
    ) -> None:
        """Raise :class:`SingularityError` naming the subsystem i and order k that fail."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        _guards.check_regular(self, X, U, rcond=rcond)

    # -- graph and locality ---------------------------------------------------------------
    def graph(self, X: JointState) -> np.ndarray:
        """Coupling graph G(X): boolean (N, N), ``A[j, i]`` True iff edge (j, i)."""
        X = _as_float("X", X, self.state_shape)
        if self.coupling is None:
            return np.zeros((self.n, self.n), dtype=bool)
        return self.coupling.adjacency(X, self.params)

    def ancestors(self, X: JointState) -> list[list[int]]:
        """Anc(i) for every i (itself included), as sorted index lists (Corollary 1's bound)."""
        M = _graph.ancestors(self.graph(X))
        return [np.flatnonzero(row).tolist() for row in M]

    def k_hop(self, X: JointState, k: int) -> list[list[int]]:
        """N^{≤k}(i) for every i (itself included), as sorted index lists (Corollary 2's bound)."""
        M = _graph.k_hop(self.graph(X), k)
        return [np.flatnonzero(row).tolist() for row in M]

    def information_sets(self, X: JointState) -> np.ndarray:
        """All S^i_k as a boolean array (r+1, N, N); ``S[k-1, i, j]``: Φ^i_k needs subsystem j."""
        A = self.graph(X)
        if self.coupling is None:
            return _graph.information_sets(A, self.r, {}, "strong")
        cpl = self.coupling
        perm = None
        if cpl.order is not None:
            perm = np.asarray(cpl.permutation(jnp.asarray(X, jnp.float64)[:, 0], self.params))
        return _graph.information_sets(A, self.r, cpl.read_map(self.r), cpl.structure, perm)

    def information_set(self, i: int, k: int, X: JointState) -> list[int]:
        """Sorted 0-based indices of the subsystems whose flat data Φ^i_k needs at X.

        Args:
            i: subsystem, 0-based.
            k: order, 1..r+1 (k = r+1 is Ψ^i).
            X: joint state (N, r, m), which fixes the state-dependent graph.
        """
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self.n:
            raise ShapeError(f"i must be a subsystem index in 0..{self.n - 1}, got {i!r}")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= self.r + 1:
            raise ShapeError(f"k must be an order in 1..{self.r + 1} (r+1 is Ψ), got {k!r}")
        S = self.information_sets(X)
        return np.flatnonzero(S[k - 1, i]).tolist()
