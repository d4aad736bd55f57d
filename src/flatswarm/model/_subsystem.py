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

from .._errors import NonFiniteError, ShapeError, SingularityError, StructureError
from .._types import Array
from ._signature import check_signature, params_or_empty, trace_shape

#: Reciprocal condition number below which a Jacobian of Assumption 1 counts as singular.
SINGULAR_RCOND = 1e-10


@dataclass(frozen=True)
class PureFeedbackSystem:
    """Subsystem ẋ_k = f̄_k(x_1, …, x_{k+1}), k = 1..r, with x_{r+1} := u and flat output y = x_1.

    Args:
        relative_degree: r ≥ 1, the number of substates.
        block_dim: m ≥ 1, the size of every substate x_k and of the input u.
        dynamics: (f̄_1, …, f̄_r). ``f_k(x_1, …, x_{k+1}, p) -> (m,)``; for k = r, x_{r+1} is u.
        inverses: (h_1, …, h_r) of Assumption 2. ``h_k(x_1, …, x_k, w, p) -> (m,)`` returns x_{k+1}
            (u for k = r) such that f̄_k(x_1, …, x_k, x_{k+1}, p) = w.
        name: label used in messages and plots.
        params: optional default parameters of one subsystem, a pytree (e.g. ``{"mass": 1.0}``).
            Every map gets subsystem i's parameters as its last positional argument ``p``, always:
            its own slice of ``Network(..., params=...)`` (leaves with a leading N axis), else these
            defaults, else the empty pytree ``{}``.
        sampler: optional ``sampler(key, p) -> (x (r, m), u (m,))`` drawing points of the region
            where Assumptions 1–2 hold (e.g. positive thrust). ``Network`` checks the maps' shapes
            and the inverses there at construction. Default: standard normal.
        region: optional ``region(x, u, p) -> bool``:
            False where the subsystem leaves the region its maps are meant for even though
            Assumption 1 may still hold there (e.g. thrust T ≤ 0, where h_2 picks the other
            branch). The simulator checks it on every recorded state.
        region_help: what ``region`` requires, for the error message.

    All maps take and return plain ``jax.numpy`` arrays of shape (m,) and must be compatible with
    ``jax.experimental.jet`` (see ``docs/your_own_system.md`` for what it cannot propagate).
    """

    relative_degree: int
    block_dim: int
    dynamics: tuple[Callable[..., Array], ...]
    inverses: tuple[Callable[..., Array], ...]
    name: str = "subsystem"
    params: Any = field(default=None, compare=False)
    sampler: Callable[[Array, Any], tuple[Array, Array]] | None = field(default=None, compare=False)
    region: Callable[..., Array] | None = field(default=None, compare=False)
    region_help: str = ""

    def __post_init__(self) -> None:
        r, m = self.relative_degree, self.block_dim
        if not isinstance(r, (int, np.integer)) or isinstance(r, bool) or r < 1:
            raise ShapeError(f"relative_degree must be an integer >= 1, got {r!r}")
        if not isinstance(m, (int, np.integer)) or isinstance(m, bool) or m < 1:
            raise ShapeError(f"block_dim must be an integer >= 1, got {m!r}")
        pairs = (("dynamics", self.dynamics), ("inverses", self.inverses))
        for label, maps in pairs:  # counts first: a missing map hides no signature error
            if not isinstance(maps, Sequence) or len(maps) != r:
                n = len(maps) if isinstance(maps, Sequence) else type(maps).__name__
                raise ShapeError(f"{label} must hold r = {r} callables (one per order), got {n}")
        for label, maps in pairs:
            for k, fn in enumerate(maps, start=1):
                if not callable(fn):
                    raise ShapeError(f"{label}[{k - 1}] (order k={k}) is not callable")
                sym = "f" if label == "dynamics" else "h"
                args = [f"x_{s}" for s in range(1, k + 1)]
                args.append(("u" if k == r else f"x_{k + 1}") if label == "dynamics" else "w")
                check_signature(
                    fn, k + 2, f"{self.name}: {label}[{k - 1}] ({sym}_{k})",
                    f"{sym}_{k}({', '.join(args)}, p)",
                )  # fmt: skip
        optional: tuple[tuple[str, Any, int, str], ...] = (
            ("region", self.region, 3, "region(x, u, p)"),
            ("sampler", self.sampler, 2, "sampler(key, p)"),
        )
        for label, given, n, form in optional:
            if given is not None:
                if not callable(given):
                    raise ShapeError(f"{self.name}: {label} is not callable")
                check_signature(given, n, f"{self.name}: {label}", form)
        object.__setattr__(self, "dynamics", tuple(self.dynamics))
        object.__setattr__(self, "inverses", tuple(self.inverses))

    # -- pure maps on one subsystem ---------------------------------------------------------
    def _p(self, params: Any) -> Any:
        return params_or_empty(self.params if params is None else params)

    def f(self, k: int, *blocks: Array, params: Any = None) -> Array:
        """f̄_k(x_1, …, x_{k+1}, p) of this subsystem (k 1-based)."""
        return jnp.asarray(self.dynamics[k - 1](*blocks, self._p(params)))

    def h(self, k: int, *blocks: Array, params: Any = None) -> Array:
        """h_k(x_1, …, x_k, w, p) of this subsystem (k 1-based): x_{k+1}, or u for k = r."""
        return jnp.asarray(self.inverses[k - 1](*blocks, self._p(params)))

    def in_region(self, x: Array, u: Array, params: Any = None) -> Array:
        """``region(x, u, p)`` as a bool scalar (True without a region); jittable."""
        if self.region is None:
            return jnp.asarray(True)
        return jnp.asarray(self.region(x, u, self._p(params)), bool)

    def vector_field(self, x: Array, u: Array, params: Any = None) -> Array:
        """Uncoupled f̄(x, u) for one subsystem. x: (r, m), u: (m,) -> (r, m)."""
        p = self.params if params is None else params
        blocks = [x[k] for k in range(self.relative_degree)] + [u]
        return jnp.stack(
            [self.f(k, *blocks[: k + 1], params=p) for k in range(1, self.relative_degree + 1)]
        )

    def regularity(self, x: Array, u: Array, params: Any = None) -> Array:
        """Reciprocal condition numbers of D_{x_{k+1}} f̄_k, k = 1..r (Assumption 1). -> (r,)."""
        p = self.params if params is None else params
        blocks = [x[k] for k in range(self.relative_degree)] + [u]
        out = []
        for k in range(1, self.relative_degree + 1):
            args = blocks[: k + 1]

            def fk(z: Array, args: list[Array] = args, k: int = k) -> Array:
                return self.f(k, *args[:-1], z, params=p)

            jac = jax.jacfwd(fk)(args[-1])
            s = jnp.linalg.svd(jnp.atleast_2d(jac), compute_uv=False)
            out.append(jnp.where(s[0] > 0, s[-1] / jnp.where(s[0] > 0, s[0], 1.0), 0.0))
        return jnp.stack(out)

    def check_regularity(
        self, x: Array, u: Array, *, rcond: float = SINGULAR_RCOND, params: Any = None
    ) -> None:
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
        rc = np.asarray(self.regularity(x, u, params))
        for k in range(r):
            if not np.isfinite(rc[k]) or rc[k] < rcond:
                what = "D_u f̄_r" if k == r - 1 else f"D_x{k + 2} f̄_{k + 1}"
                raise SingularityError(
                    f"{self.name}: Assumption 1 fails at order k={k + 1}: {what} is singular "
                    f"(reciprocal condition {rc[k]:.3g} < {rcond:g})"
                )

    def sample(self, key: Array, params: Any = None) -> tuple[Array, Array]:
        """A point (x (r, m), u (m,)) from ``sampler``, or standard normal without one."""
        if self.sampler is not None:
            return self.sampler(key, self._p(params))
        k1, k2 = jax.random.split(key)
        r, m = self.relative_degree, self.block_dim
        return (
            jax.random.normal(k1, (r, m), dtype=jnp.float64),
            jax.random.normal(k2, (m,), dtype=jnp.float64),
        )

    def check_shapes(self, params: Any = None) -> None:
        """Trace every f̄_k and h_k abstractly (no compile) and check they return shape (m,)."""
        r, m = self.relative_degree, self.block_dim
        p = self.params if params is None else params
        blk = jax.ShapeDtypeStruct((m,), jnp.float64)
        name = self.name
        for k in range(1, r + 1):
            for label, fn, n_args in (("dynamics", self.f, k + 1), ("inverses", self.h, k + 1)):
                sym = "f̄" if label == "dynamics" else "h"
                what = f"{name}: {label}[{k - 1}] ({sym}_{k})"

                def fails(e: str, label: str = label, sym: str = sym, k: int = k) -> str:
                    return (
                        f"{name}: {label}[{k - 1}] ({sym}_{k}) fails on {k + 1} arguments "
                        f"of shape (m,) = ({m},): {e}"
                    )

                def wrong(got: str, label: str = label, sym: str = sym, k: int = k) -> str:
                    return (
                        f"{name}: {label}[{k - 1}] ({sym}_{k}) must return shape (m,) = "
                        f"({m},), got {got}"
                    )

                trace_shape(
                    lambda *b, fn=fn, k=k: fn(k, *b, params=p), (blk,) * n_args,
                    what=what, want=(m,), params=p, fails=fails, wrong=wrong,
                )  # fmt: skip

    def inverse_residuals(self, x: Array, u: Array, params: Any = None) -> Array:
        """Relative error of h_k(x_1..x_k, f̄_k(x_1..x_{k+1})) against x_{k+1}, k = 1..r. -> (r,).

        Pure and jittable, so ``Network`` checks many sample points in one compiled call.
        """
        p = self.params if params is None else params
        blocks = [x[k] for k in range(self.relative_degree)] + [u]
        out = []
        for k in range(1, self.relative_degree + 1):
            w = self.f(k, *blocks[: k + 1], params=p)
            back = self.h(k, *blocks[:k], w, params=p)
            target = blocks[k]
            err = jnp.max(jnp.abs(back - target)) / jnp.maximum(1.0, jnp.max(jnp.abs(target)))
            out.append(jnp.where(jnp.all(jnp.isfinite(back)), err, jnp.inf))
        return jnp.stack(out)

    def raise_for_inverse_residuals(self, res: np.ndarray, *, atol: float = 1e-8) -> None:
        """Raise for the first order whose residual (from :meth:`inverse_residuals`) is too big."""
        res = np.asarray(res).reshape(-1, self.relative_degree)
        for k in range(self.relative_degree):
            col = res[:, k]
            if np.all(col <= atol):
                continue
            worst = float(np.max(col))
            if not np.isfinite(worst):
                where = (
                    " at points drawn by the default standard-normal sampler (a √x or log x "
                    "of a state that must stay positive?): give PureFeedbackSystem a sampler= "
                    "that draws from the region where the maps are defined"
                    if self.sampler is None
                    else " at points drawn by its sampler"
                )
                raise NonFiniteError(
                    f"{self.name}: f̄_{k + 1} or h_{k + 1} returned non-finite values{where}"
                )
            hint = (
                " at points drawn by the default standard-normal sampler; if h_"
                f"{k + 1} is the inverse only on part of the state space (a positive thrust, a "
                "heading in (-π, π)), give PureFeedbackSystem a sampler= that draws from that "
                "region"
                if self.sampler is None
                else " at points drawn by its sampler"
            )
            raise StructureError(
                f"{self.name}: Assumption 2 fails: h_{k + 1} does not invert f̄_{k + 1} at "
                f"order k={k + 1} (error {worst:.3g}){hint}"
            )

    def check_inverses(self, x: Array, u: Array, *, atol: float = 1e-8, params: Any = None) -> None:
        """Check Assumption 2 and the maps' shapes at one point.

        Raises :class:`ShapeError` if some f̄_k or h_k does not return shape (m,), and
        :class:`StructureError` if h_k(x_1..x_k, f̄_k(x_1..x_{k+1})) ≠ x_{k+1}.
        """
        self.check_shapes(params)
        res = self.inverse_residuals(jnp.asarray(x), jnp.asarray(u), params)
        self.raise_for_inverse_residuals(np.asarray(res), atol=atol)
