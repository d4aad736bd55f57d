"""Coupling terms Δ(X) on the joint state (paper Def. 1 and Def. 2), their graph and their checks.

Indices: subsystems are 0-based; orders are 1-based as in the paper. ``delta(X)[i, k-1]`` is Δ^i_k.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import NonFiniteError, ShapeError, StructureError
from ._types import Adjacency, Array, JointState

Structure = Literal["lower", "strong"]
STRUCTURES: tuple[str, ...] = ("lower", "strong")


@dataclass(frozen=True)
class Coupling:
    """A coupling Δ(X) whose structure is declared and can be checked.

    Args:
        delta: ``delta(X) -> (N, r, m)`` with X of shape (N, r, m). Row i, order k is Δ^i_k.
        structure: ``"lower"`` (Def. 1: Δ^i_k may use x_{≤k} of anyone and x^j_{k+1} for j < i) or
            ``"strong"`` (Def. 2: Δ^i_k uses x_{≤k} only). The index order is the acyclic order.
        graph: optional ``graph(X)`` giving G(X) cheaply, either as a boolean (N, N) adjacency with
            ``A[j, i]`` True iff Δ^i depends on x^j, or as an integer (E, 2) array of edges (j, i).
            Self-loops are ignored. Without it the graph is read off the Jacobian of Δ.
        row: optional ``row(X, i) -> (r, m)`` equal to ``delta(X)[i]`` but cheaper; it is what one
            vehicle evaluates, and what the top-down pass of a lower-triangular map calls.
        acts_on: the 1-based orders k at which Δ_k can be nonzero (default: all). Orders not listed
            are skipped by the flat map, and the validator checks they are zero.
        reads: optional ``{k: (s, ...)}``: the substate orders s of *other* subsystems that Δ^i_k
            reads (default: every order Def. 1/2 allows). It tightens the information sets, e.g.
            downwash on v̇ reads positions (s = 1) and thrusts (s = 3) only; the validator checks it.
        domain: optional ``domain(X) -> (N,) bool``, False where subsystem i is outside the region
            where Δ is valid (a singularity, or a broken acyclic order). Checked maps raise there.
        domain_help: what ``domain`` requires, for the error message.
        sampler: optional ``sampler(key, n) -> (n, r, m)`` giving states inside the coupling's
            domain, used to probe the structure. Default: standard normal.
        name: label for messages.
    """

    delta: Callable[[JointState], Array]
    structure: Structure = "lower"
    graph: Callable[[JointState], Adjacency] | None = None
    row: Callable[[JointState, Array], Array] | None = None
    acts_on: tuple[int, ...] | None = None
    reads: Mapping[int, tuple[int, ...]] | None = None
    domain: Callable[[JointState], Array] | None = None
    domain_help: str = ""
    sampler: Callable[[Array, int], JointState] | None = None
    name: str = "coupling"

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise StructureError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if not callable(self.delta):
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

    # -- evaluation -----------------------------------------------------------------------
    def delta_row(self, X: JointState, i: Array) -> Array:
        """Δ^i(X), shape (r, m)."""
        if self.row is not None:
            return self.row(X, i)
        return self.delta(X)[i]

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

    def outside_domain(self, X: JointState) -> int | None:
        """First subsystem index outside ``domain``, or None."""
        if self.domain is None:
            return None
        ok = np.asarray(self.domain(jnp.asarray(X)), dtype=bool)
        bad = np.flatnonzero(~ok)
        return int(bad[0]) if bad.size else None

    def adjacency(self, X: JointState) -> np.ndarray:
        """The coupling graph G(X) as a boolean (N, N) matrix, ``A[j, i]`` = edge (j, i)."""
        if self.graph is not None:
            A = _as_adjacency(self.graph(jnp.asarray(X)), X.shape[0], self.name)
        else:
            A = np.array(dependency_pattern(self.delta, X).any(axis=(1, 3)).T)  # [j, i]
        np.fill_diagonal(A, False)
        return A

    # -- checks ---------------------------------------------------------------------------
    def validate(self, X: JointState) -> None:
        """Probe the Jacobian of Δ at X and raise :class:`StructureError` on any violation.

        Checks: the declared structure, the declared ``acts_on`` orders, and that a supplied
        ``graph`` contains every dependency the Jacobian shows.
        """
        X = jnp.asarray(X, dtype=jnp.float64)
        N, r, m = X.shape
        out = jnp.asarray(self.delta(X))
        if out.shape != (N, r, m):
            raise ShapeError(
                f"{self.name}: delta(X) must return shape (N, r, m) = {(N, r, m)}, got {out.shape}"
            )
        if not bool(jnp.all(jnp.isfinite(out))):
            i, k = np.argwhere(~np.isfinite(np.asarray(out)))[0][:2]
            raise NonFiniteError(
                f"{self.name}: delta(X) is non-finite at subsystem i={i}, order k={k + 1}"
            )
        if self.row is not None:
            row = self.row
            rows = jax.vmap(lambda i: row(X, i))(jnp.arange(N))
            err = float(jnp.max(jnp.abs(rows - out)))
            if not err <= 1e-9 * max(1.0, float(jnp.max(jnp.abs(out)))):
                i = int(np.argmax(np.abs(np.asarray(rows - out)).max(axis=(1, 2))))
                raise StructureError(
                    f"{self.name}: row(X, i) differs from delta(X)[i] at subsystem i={i} "
                    f"(max error {err:.3g})"
                )
        dep = dependency_pattern(self.delta, X)  # (i, k, j, s), 0-based k and s
        acting = set(self.orders(r))
        for i, k, j, s in np.argwhere(dep):
            bad_order = (k + 1) not in acting
            if self.structure == "strong":
                allowed = s <= k
            else:
                allowed = s <= k or (s == k + 1 and j < i)
            if not bad_order and allowed and j != i and (s + 1) not in self.reads_of(k + 1):
                raise StructureError(
                    f"{self.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) depends on "
                    f"subsystem j={j}, substate order {s + 1}, which reads[{k + 1}] = "
                    f"{self.reads_of(k + 1)} excludes"
                )
            if bad_order:
                raise StructureError(
                    f"{self.name}: Δ^{i}_{k + 1} (subsystem i={i}, order k={k + 1}) is nonzero-"
                    f"dependent on subsystem j={j}, substate order {s + 1}, but acts_on="
                    f"{self.acts_on} excludes order {k + 1}"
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
        if self.graph is not None:
            A = _as_adjacency(self.graph(X), N, self.name)
            # At X itself: a state-dependent graph may differ at the perturbed probes.
            needed = np.array(dependency_pattern(self.delta, X, probes=0).any(axis=(1, 3)).T)
            np.fill_diagonal(needed, False)
            missing = np.argwhere(needed & ~A)
            if len(missing):
                j, i = missing[0]
                raise StructureError(
                    f"{self.name}: graph(X) lacks edge (j={j}, i={i}), but Δ^{i} depends on x^{j}"
                )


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


#: Relative size of the perturbations at which the Jacobian pattern is also read.
PROBE_EPS = 1e-3


@lru_cache(maxsize=64)
def _jitted_jacobian(delta: Callable[[JointState], Array]) -> Callable[[JointState], Array]:
    return jax.jit(jax.jacfwd(delta))


def dependency_pattern(
    delta: Callable[[JointState], Array], X: JointState, probes: int = 2
) -> np.ndarray:
    """Boolean pattern ``dep[i, k, j, s]``: Δ^i_{k+1} depends on x^j_{s+1} near X (0-based k, s).

    The paper's graph counts any derivative order, so a first derivative that vanishes at X alone
    (Δ = (x^j)² at x^j = 0) must not hide the edge: the pattern is the union of the Jacobian's
    nonzeros at X and at ``probes`` small seeded perturbations of it.
    """
    X = jnp.asarray(X, dtype=jnp.float64)
    jac = _jitted_jacobian(delta)  # one compile per coupling and shape
    dep = np.any(np.asarray(jac(X)) != 0, axis=(2, 5))
    scale = PROBE_EPS * (1.0 + jnp.abs(X))
    for key in jax.random.split(jax.random.PRNGKey(0), probes):
        Xp = X + scale * jax.random.normal(key, X.shape, dtype=X.dtype)
        dep |= np.any(np.asarray(jac(Xp)) != 0, axis=(2, 5))
    return dep
