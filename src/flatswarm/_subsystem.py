"""A single subsystem in pure-feedback form (paper eq. (flat-PFF)) with its inverse maps h_k.

Orders are 1-based as in the paper: ``dynamics[k-1]`` is f̄_k and ``inverses[k-1]`` is h_k.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import NonFiniteError, ShapeError, SingularityError, StructureError
from ._types import Array

#: Reciprocal condition number below which a Jacobian of Assumption 1 counts as singular.
SINGULAR_RCOND = 1e-10


@dataclass(frozen=True)
class PureFeedbackSystem:
    """Subsystem ẋ_k = f̄_k(x_1, …, x_{k+1}), k = 1..r, with x_{r+1} := u and flat output y = x_1.

    Args:
        relative_degree: r ≥ 1, the number of substates.
        block_dim: m ≥ 1, the size of every substate x_k and of the input u.
        dynamics: (f̄_1, …, f̄_r). ``f_k(x_1, …, x_{k+1}) -> (m,)``; for k = r the last argument is u.
        inverses: (h_1, …, h_r) of Assumption 2. ``h_k(x_1, …, x_k, w) -> (m,)`` returns x_{k+1}
            (u for k = r) such that f̄_k(x_1, …, x_k, x_{k+1}) = w.
        name: label used in messages and plots.
        sampler: optional ``sampler(key) -> (x (r, m), u (m,))`` drawing points of the region where
            Assumptions 1–2 hold (e.g. positive thrust). ``Network`` checks the maps' shapes and
            the inverses there at construction. Default: standard normal.

    All maps take and return plain ``jax.numpy`` arrays of shape (m,) and must be compatible with
    ``jax.experimental.jet`` (no ``lax.cond``/``scan`` inside).
    """

    relative_degree: int
    block_dim: int
    dynamics: tuple[Callable[..., Array], ...]
    inverses: tuple[Callable[..., Array], ...]
    name: str = "subsystem"
    params: Any = field(default=None, compare=False)
    sampler: Callable[[Array], tuple[Array, Array]] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        r, m = self.relative_degree, self.block_dim
        if not isinstance(r, (int, np.integer)) or isinstance(r, bool) or r < 1:
            raise ShapeError(f"relative_degree must be an integer >= 1, got {r!r}")
        if not isinstance(m, (int, np.integer)) or isinstance(m, bool) or m < 1:
            raise ShapeError(f"block_dim must be an integer >= 1, got {m!r}")
        for label, maps in (("dynamics", self.dynamics), ("inverses", self.inverses)):
            if not isinstance(maps, Sequence) or len(maps) != r:
                n = len(maps) if isinstance(maps, Sequence) else type(maps).__name__
                raise ShapeError(f"{label} must hold r = {r} callables (one per order), got {n}")
            for k, fn in enumerate(maps, start=1):
                if not callable(fn):
                    raise ShapeError(f"{label}[{k - 1}] (order k={k}) is not callable")
        object.__setattr__(self, "dynamics", tuple(self.dynamics))
        object.__setattr__(self, "inverses", tuple(self.inverses))

    # -- pure maps on one subsystem ---------------------------------------------------------
    def vector_field(self, x: Array, u: Array) -> Array:
        """Uncoupled f̄(x, u) for one subsystem. x: (r, m), u: (m,) -> (r, m)."""
        blocks = [x[k] for k in range(self.relative_degree)] + [u]
        return jnp.stack([jnp.asarray(f(*blocks[: k + 2])) for k, f in enumerate(self.dynamics)])

    def regularity(self, x: Array, u: Array) -> Array:
        """Reciprocal condition numbers of D_{x_{k+1}} f̄_k, k = 1..r (Assumption 1). -> (r,)."""
        blocks = [x[k] for k in range(self.relative_degree)] + [u]
        out = []
        for k, f in enumerate(self.dynamics):
            args = blocks[: k + 2]

            def fk(z: Array, args: list[Array] = args, f: Callable[..., Array] = f) -> Array:
                return jnp.asarray(f(*args[:-1], z))

            jac = jax.jacfwd(fk)(args[-1])
            s = jnp.linalg.svd(jnp.atleast_2d(jac), compute_uv=False)
            out.append(jnp.where(s[0] > 0, s[-1] / jnp.where(s[0] > 0, s[0], 1.0), 0.0))
        return jnp.stack(out)

    def check_regularity(self, x: Array, u: Array, *, rcond: float = SINGULAR_RCOND) -> None:
        """Raise :class:`SingularityError` naming the order k whose Jacobian is singular.

        Args:
            x: state, shape (r, m).
            u: input, shape (m,).
            rcond: threshold on σ_min/σ_max.
        """
        x = jnp.asarray(x, dtype=jnp.float64)
        u = jnp.asarray(u, dtype=jnp.float64)
        r, m = self.relative_degree, self.block_dim
        if x.shape != (r, m):
            raise ShapeError(f"x must have shape (r, m) = ({r}, {m}), got {x.shape}")
        if u.shape != (m,):
            raise ShapeError(f"u must have shape (m,) = ({m},), got {u.shape}")
        rc = np.asarray(self.regularity(x, u))
        for k in range(r):
            if not np.isfinite(rc[k]) or rc[k] < rcond:
                what = "D_u f̄_r" if k == r - 1 else f"D_x{k + 2} f̄_{k + 1}"
                raise SingularityError(
                    f"{self.name}: Assumption 1 fails at order k={k + 1}: {what} is singular "
                    f"(reciprocal condition {rc[k]:.3g} < {rcond:g})"
                )

    def sample(self, key: Array) -> tuple[Array, Array]:
        """A point (x (r, m), u (m,)) from ``sampler``, or standard normal without one."""
        if self.sampler is not None:
            return self.sampler(key)
        k1, k2 = jax.random.split(key)
        r, m = self.relative_degree, self.block_dim
        return (
            jax.random.normal(k1, (r, m), dtype=jnp.float64),
            jax.random.normal(k2, (m,), dtype=jnp.float64),
        )

    def check_inverses(self, x: Array, u: Array, *, atol: float = 1e-8) -> None:
        """Check Assumption 2 and the maps' shapes at one point.

        Raises :class:`ShapeError` if some f̄_k or h_k does not return shape (m,), and
        :class:`StructureError` if h_k(x_1..x_k, f̄_k(x_1..x_{k+1})) ≠ x_{k+1}.
        """
        m = self.block_dim
        blocks = [jnp.asarray(x[k]) for k in range(self.relative_degree)] + [jnp.asarray(u)]
        for k, (f, h) in enumerate(zip(self.dynamics, self.inverses, strict=True)):
            w = jnp.asarray(f(*blocks[: k + 2]))
            if w.shape != (m,):
                raise ShapeError(
                    f"{self.name}: dynamics[{k}] (f̄_{k + 1}) must return shape (m,) = ({m},), "
                    f"got {w.shape}"
                )
            back = np.asarray(h(*blocks[: k + 1], w))
            if back.shape != (m,):
                raise ShapeError(
                    f"{self.name}: inverses[{k}] (h_{k + 1}) must return shape (m,) = ({m},), "
                    f"got {back.shape}"
                )
            if not np.all(np.isfinite(back)):
                raise NonFiniteError(f"{self.name}: h_{k + 1} returned non-finite values")
            err = float(np.max(np.abs(back - np.asarray(blocks[k + 1]))))
            if err > atol * max(1.0, float(np.max(np.abs(np.asarray(blocks[k + 1]))))):
                raise StructureError(
                    f"{self.name}: Assumption 2 fails: h_{k + 1} does not invert f̄_{k + 1} at "
                    f"order k={k + 1} (error {err:.3g})"
                )
