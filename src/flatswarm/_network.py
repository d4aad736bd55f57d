"""A network of N identical pure-feedback subsystems joined by a coupling: the user-facing shell.

The maps are pure functions composed and jitted once at construction; the methods here only check
input, call them, and turn a non-finite or singular result into an error naming where it occurred.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from . import _graph
from ._coupling import Coupling
from ._errors import NonFiniteError, ShapeError, SingularityError, StructureError
from ._flatmap import build_flat_to_state, build_state_to_flat, build_vector_field, stage_kinds
from ._subsystem import SINGULAR_RCOND, PureFeedbackSystem
from ._types import Array, FlatState, JointInput, JointState, VirtualInput

#: Largest N·r·m at which the structure is probed automatically at construction.
AUTO_VALIDATE_SIZE = 4096


def _as_float(name: str, a: object, shape: tuple[int, ...]) -> Array:
    arr = jnp.asarray(a, dtype=jnp.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {tuple(arr.shape)}")
    bad = ~np.isfinite(np.asarray(arr))
    if bad.any():
        idx = tuple(int(v) for v in np.argwhere(bad)[0])
        raise NonFiniteError(f"{name} has a non-finite value at index {idx}")
    return arr


@dataclass(frozen=True)
class Network:
    """N copies of a pure-feedback subsystem coupled by Δ (Theorems 1–2).

    Args:
        subsystem: the :class:`PureFeedbackSystem` every node runs.
        n: number of subsystems N ≥ 1. Index order is the acyclic order of the coupling.
        coupling: a :class:`Coupling`, or None for the uncoupled network.
        validate: probe the coupling's declared structure at a few sampled states on construction.
            None (default) probes when N·r·m ≤ 4096, where the Jacobian probe is cheap.
        seed: seed of the probe states.
    """

    subsystem: PureFeedbackSystem
    n: int
    coupling: Coupling | None = None
    validate: bool | None = None
    seed: int = 0
    _maps: dict[str, Callable[..., object]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ShapeError(f"n (number of subsystems) must be an integer >= 1, got {self.n!r}")
        sub, cpl = self.subsystem, self.coupling
        if not isinstance(sub, PureFeedbackSystem):
            raise ShapeError("subsystem must be a PureFeedbackSystem")
        if cpl is not None and not isinstance(cpl, Coupling):
            raise ShapeError("coupling must be a Coupling or None")
        maps: dict[str, Callable[..., object]] = {
            "flat_to_state": jax.jit(build_flat_to_state(sub, cpl)),
            "state_to_flat": jax.jit(build_state_to_flat(sub, cpl)),
            "vector_field": jax.jit(build_vector_field(sub, cpl)),
            "regularity": jax.jit(jax.vmap(sub.regularity)),
        }
        object.__setattr__(self, "_maps", maps)
        size = self.n * sub.relative_degree * sub.block_dim
        do = self.validate if self.validate is not None else size <= AUTO_VALIDATE_SIZE
        if self.validate is None and not do and cpl is not None:
            warnings.warn(
                f"N·r·m = {size} > {AUTO_VALIDATE_SIZE}: the coupling's structure is not probed; "
                "pass validate=True to force it",
                stacklevel=2,
            )
        if do:
            for key in jax.random.split(jax.random.PRNGKey(self.seed), 3):
                sub.check_inverses(*sub.sample(key))
            probes = self.probe_states(3)
            if cpl is not None:
                for X in probes:
                    cpl.validate(X)
            self._probe_jet(probes[0])

    def _probe_jet(self, X: Array) -> None:
        """Trace the maps once so that an operation jet cannot handle fails here, clearly."""
        try:
            Z, _ = self.pure_state_to_flat(X, None)
            self.pure_flat_to_state(Z, jnp.zeros((self.n, self.m)))
        except (KeyError, TypeError, NotImplementedError) as exc:
            raise StructureError(
                f"the subsystem or coupling uses an operation that Taylor-mode AD "
                f"(jax.experimental.jet) cannot propagate ({type(exc).__name__}: {exc}); use "
                "masks, jnp.where or .at[].add instead of .at[].set, and no lax.cond/scan/sort"
            ) from None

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

    def probe_states(self, count: int) -> Array:
        """Sample states (count, N, r, m) inside the coupling's domain (for structure probes)."""
        key = jax.random.PRNGKey(self.seed)
        keys = jax.random.split(key, count)
        if self.coupling is not None and self.coupling.sampler is not None:
            return jnp.stack([self.coupling.sampler(k, self.n) for k in keys])
        return jax.random.normal(key, (count, *self.state_shape), dtype=jnp.float64)

    # -- pure maps (jitted, no checks): for use inside user jit/scan ----------------------
    @property
    def pure_flat_to_state(
        self,
    ) -> Callable[[FlatState, VirtualInput], tuple[JointState, JointInput]]:
        """Jitted (Z, V) -> (X, U) without input checks; safe to call inside jit."""
        return self._maps["flat_to_state"]  # type: ignore[return-value]

    @property
    def pure_state_to_flat(
        self,
    ) -> Callable[[JointState, JointInput | None], tuple[FlatState, VirtualInput | None]]:
        """Jitted (X, U | None) -> (Z, V | None) without input checks."""
        return self._maps["state_to_flat"]  # type: ignore[return-value]

    @property
    def pure_vector_field(self) -> Callable[[JointState, JointInput], JointState]:
        """Jitted joint dynamics f(X, U) = f̄(X, U) + Δ(X)."""
        return self._maps["vector_field"]  # type: ignore[return-value]

    # -- checked maps ---------------------------------------------------------------------
    def vector_field(self, X: JointState, U: JointInput) -> JointState:
        """Joint dynamics f(X, U), shape (N, r, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_domain(X)
        out = self.pure_vector_field(X, U)
        self._check_finite("vector field", out)
        return out

    def state_to_flat(self, X: JointState) -> FlatState:
        """Λ: state X (N, r, m) -> flat state Z (N, r, m); Z[i, q] is the q-th derivative of y^i."""
        X = _as_float("X", X, self.state_shape)
        self._check_domain(X)
        Z, _ = self.pure_state_to_flat(X, None)
        self._check_finite("flat state Z", Z)
        return Z

    def state_input_to_flat(self, X: JointState, U: JointInput) -> tuple[FlatState, VirtualInput]:
        """(X, U) -> (Z, V) with V = y^(r), shape (N, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_domain(X)
        Z, V = self.pure_state_to_flat(X, U)
        assert V is not None
        self._check_finite("flat state Z", Z)
        self._check_finite("virtual input V", V[:, None])
        return Z, V

    def flat_to_state(self, Z: FlatState, V: VirtualInput) -> tuple[JointState, JointInput]:
        """(Φ, Ψ): flat state Z (N, r, m) and V = y^(r) (N, m) -> state X (N, r, m), input U (N, m).

        Raises:
            SingularityError: the recovered point violates Assumption 1 (named by i and order k).
            NonFiniteError: the map produced NaN/inf (named by i and order k).
        """
        Z = _as_float("Z", Z, self.state_shape)
        V = _as_float("V", V, (self.n, self.m))
        X, U = self.pure_flat_to_state(Z, V)
        # A singular point is the usual cause of non-finite higher orders: name it first.
        self._check_regular(X, U)
        self._check_finite("state X", X)
        self._check_finite("input U", U[:, None], order_offset=self.r)
        self._check_domain(X)
        return X, U

    def check_regularity(
        self, X: JointState, U: JointInput, *, rcond: float = SINGULAR_RCOND
    ) -> None:
        """Raise :class:`SingularityError` naming the subsystem i and order k that fail."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_regular(X, U, rcond=rcond)

    def _check_regular(self, X: Array, U: Array, *, rcond: float = SINGULAR_RCOND) -> None:
        rc = np.asarray(self._maps["regularity"](X, U))  # type: ignore[operator]
        bad = np.isfinite(rc) & (rc < rcond)  # non-finite entries: reported by _check_finite
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0])
            raise SingularityError(
                f"singular point: subsystem i={i}, order k={k + 1}: the Jacobian of f̄_{k + 1} "
                f"with respect to {'u' if k + 1 == self.r else f'x_{k + 2}'} is singular "
                f"(reciprocal condition {rc[i, k]:.3g}); Assumption 1 fails there"
            )

    def _check_domain(self, X: Array) -> None:
        if self.coupling is None:
            return
        i = self.coupling.outside_domain(X)
        if i is not None:
            raise SingularityError(
                f"subsystem i={i} is outside the domain of {self.coupling.name}: "
                f"{self.coupling.domain_help or 'domain(X) is False there'}"
            )

    def _check_finite(self, what: str, A: Array, *, order_offset: int = 0) -> None:
        a = np.asarray(A)
        bad = ~np.isfinite(a)
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0][:2])
            raise NonFiniteError(
                f"{what} is non-finite at subsystem i={i}, order k={k + 1 + order_offset}"
            )

    # -- graph and locality ---------------------------------------------------------------
    def graph(self, X: JointState) -> np.ndarray:
        """Coupling graph G(X): boolean (N, N), ``A[j, i]`` True iff edge (j, i)."""
        X = _as_float("X", X, self.state_shape)
        if self.coupling is None:
            return np.zeros((self.n, self.n), dtype=bool)
        return self.coupling.adjacency(X)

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
        return _graph.information_sets(A, self.r, cpl.read_map(self.r), cpl.structure)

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
