"""Planar quadrotor of eq. (2dquad), thrust extended twice: r = 4, m = 2.

x_1 = p, x_2 = v, x_3 = (T, θ), x_4 = (Ṫ, ω), u = (T̈, τ). Parameters live in
``data/planar_quadrotor.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from .._types import Array
from ..model._subsystem import PureFeedbackSystem
from ._params import check_fields, load_params, per_vehicle_table


@dataclass(frozen=True)
class QuadrotorParams:
    """Vehicle and downwash parameters (SI units). Defaults: the paper's table, ρ = 1.

    Each field is a number, checked (finite, positive; ρ ≥ 0), or a concrete jax scalar, checked
    the same way. A traced value, e.g. in a vmapped study (a plant whose C_D or ρ is drawn per
    seed), is taken unchecked: its values exist only inside the trace. :func:`downwash_coupling`
    reads ``CD`` and ``rho`` only through ``C3``, so those two may be traced there; it, and
    :func:`vehicle_params`, take ``C2``, ``mass``, ``inertia`` and ``L`` as Python floats (vary a
    vehicle's mass through the network's per-vehicle parameters instead).
    """

    mass: float = 1.0
    inertia: float = 0.1
    gravity: float = 9.81
    C1: float = 1.0
    C2: float = 0.7
    CD: float = 1.18
    L: float = 0.3
    rho: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def C3(self) -> float:
        """C3 = ½ ρ C_D C1² (appendix)."""
        return 0.5 * self.rho * self.CD * self.C1**2

    def with_(self, **changes: Any) -> QuadrotorParams:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)


def load_quadrotor_params(path: str | Path | None = None, **overrides: float) -> QuadrotorParams:
    """Read parameters from a TOML file (default: the packaged paper table)."""
    return load_params(QuadrotorParams, "planar_quadrotor.toml", path, overrides, "quadrotor")


def vehicle_params(
    params: QuadrotorParams | None = None, n: int | None = None, **per_vehicle: Any
) -> dict[str, Any]:
    """Per-vehicle parameters ``{"mass", "inertia", "L"}`` as a pytree for ``Network(params=...)``.

    Args:
        params: the shared defaults (default: the packaged table).
        n: number of vehicles; every leaf gets a leading axis of that length.
        per_vehicle: arrays (n,) overriding some of them, e.g. ``mass=[1.0, 1.2, 0.9]``.
    """
    p = params if params is not None else load_quadrotor_params()
    return per_vehicle_table(p, VEHICLE_FIELDS, n, per_vehicle)


#: Parameters that may differ between vehicles (the rest, g and the downwash constants, are shared).
VEHICLE_FIELDS = ("mass", "inertia", "L")


def planar_quadrotor(params: QuadrotorParams | None = None) -> PureFeedbackSystem:
    """The planar quadrotor as a :class:`PureFeedbackSystem`.

    Its maps take ``p = {"mass", "inertia", "L"}`` last (one vehicle's values), so a network may mix
    vehicles; ``params`` gives the defaults and the shared gravity.
    """
    p = params if params is not None else load_quadrotor_params()
    g = p.gravity

    def f1(x1: Array, x2: Array, params: Any) -> Array:
        return x2

    def f2(x1: Array, x2: Array, x3: Array, params: Any) -> Array:
        T, th, m = x3[0], x3[1], params["mass"]
        return jnp.stack([-T * jnp.sin(th) / m, T * jnp.cos(th) / m - g])

    def f3(x1: Array, x2: Array, x3: Array, x4: Array, params: Any) -> Array:
        return x4

    def f4(x1: Array, x2: Array, x3: Array, x4: Array, u: Array, params: Any) -> Array:
        return jnp.stack([u[0], u[1] / params["inertia"]])

    def h1(x1: Array, w: Array, params: Any) -> Array:
        return w

    def h2(x1: Array, x2: Array, w: Array, params: Any) -> Array:
        fx, fy = w[0], w[1] + g
        return jnp.stack([params["mass"] * jnp.sqrt(fx**2 + fy**2), jnp.arctan2(-fx, fy)])

    def h3(x1: Array, x2: Array, x3: Array, w: Array, params: Any) -> Array:
        return w

    def h4(x1: Array, x2: Array, x3: Array, x4: Array, w: Array, params: Any) -> Array:
        return jnp.stack([w[0], params["inertia"] * w[1]])

    hover = p.mass * g

    def sampler(key: Array, params: Any) -> tuple[Array, Array]:
        # Near hover, T > 0 and |θ| < π/2: where h_2 (which picks the positive-thrust branch) is
        # the inverse.
        x = 0.3 * jax.random.normal(key, (4, 2), dtype=jnp.float64)
        x = x.at[2, 0].set(hover * (1.0 + 0.2 * jnp.tanh(x[2, 0])))
        return x, 0.3 * jax.random.normal(jax.random.split(key)[0], (2,), dtype=jnp.float64)

    return PureFeedbackSystem(
        relative_degree=4,
        block_dim=2,
        dynamics=(f1, f2, f3, f4),
        inverses=(h1, h2, h3, h4),
        name="planar_quadrotor",
        params=vehicle_params(p),
        sampler=sampler,
        region=lambda x, u, p: x[2, 0] > 0,
        region_help="thrust T > 0 (the flat map is singular at T = 0, and h_2 takes T = m‖a+g‖)",
    )
