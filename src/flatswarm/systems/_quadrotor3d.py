"""3D quadrotor with flat outputs (p, ψ), thrust and yaw extended twice: r = 4, m = 4.

State blocks (ZYX Euler angles, R = R_z(ψ) R_y(θ) R_x(φ); body rates ω = W(φ, θ) η̇):

- x_1 = (p, ψ): position [m] and yaw [rad], the flat output;
- x_2 = (v, ψ̇): velocity and yaw rate;
- x_3 = (T, φ, θ, ψ̈): thrust [N], roll, pitch, yaw acceleration;
- x_4 = (Ṫ, φ̇, θ̇, ψ⃛): their derivatives;
- u = (T̈, τ_x, τ_y, ψ⁗): thrust's second derivative, body torques [N m] about x, y, yaw snap.

Why this layout. Position has relative degree 4 through (T̈, τ_x, τ_y) once thrust is extended
twice (as in the planar model); yaw has relative degree 2 through τ_z. Equal blocks need yaw
raised to 4 as well, so its acceleration and jerk become states and ψ⁗ the fourth input; the yaw
torque is then whatever the rigid body needs, τ_z = J_z ω̇_z + (ω × Jω)_z (:func:`body_torque`).
Roll and pitch stay physical: f̄_4 is the exact rigid-body law J ω̇ + ω × Jω = τ (J diagonal)
solved for (φ̈, θ̈) given ψ̈, so the two torque inputs are the vehicle's own. Every h_k is exact:
h_2 reads T = m‖a + g e_3‖ and (φ, θ) off the thrust direction in the yaw frame, h_4 is the
rigid-body law forward.

Where it is singular. D_{x_3} f̄_2 has determinant ∝ T² cos φ and D_u f̄_4 = diag(1, 1/J_x,
1/(J_y cos φ), 1): the flat map is singular at T = 0 and at φ = ±π/2, where the ZYX chart of
the thrust direction (φ, θ) ↦ R e_3 folds. At θ = ±π/2, the ZYX gimbal lock (det W = cos θ),
the thrust is horizontal (e_3·R e_3 = cos φ cos θ = 0) and (η, η̇) no longer cover every body
rate. ``region`` keeps T > 0, |φ| < π/2 and |θ| < π/2 (upright), where h_2's branch is the
inverse. Parameters live in ``data/quadrotor3d.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .._types import Array
from ..model._subsystem import PureFeedbackSystem
from ._params import check_fields, load_params, per_vehicle_table

#: Parameters that may differ between vehicles (gravity and the downwash constants are shared).
VEHICLE3D_FIELDS = ("mass", "Jx", "Jy", "Jz", "L")

REGION_HELP = (
    "thrust T > 0 and roll, pitch |φ|, |θ| < π/2: the flat map is singular at T ≤ 0 (h_2 takes "
    "T = m‖a+g‖) and at φ = ±π/2 (the ZYX thrust-direction chart folds); θ = ±π/2 is the ZYX "
    "gimbal lock, where the thrust turns horizontal"
)


@dataclass(frozen=True)
class Quadrotor3DParams:
    """Vehicle and downwash parameters of the 3D quadrotor (SI units).

    Defaults: the paper's table (m, g, C1, C2, C_D, L), ρ = 1, J_x = J_y = 0.1 (the planar I) and
    J_z = J_x + J_y. Each field must be a finite number, positive (ρ ≥ 0: ρ = 0 switches downwash
    off); a concrete jax scalar is checked the same way, a traced one is taken unchecked.
    """

    mass: float = 1.0
    Jx: float = 0.1
    Jy: float = 0.1
    Jz: float = 0.2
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

    def with_(self, **changes: Any) -> Quadrotor3DParams:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)


def load_quadrotor3d_params(
    path: str | Path | None = None, **overrides: float
) -> Quadrotor3DParams:
    """Read parameters from a TOML file (default: the packaged ``data/quadrotor3d.toml``).

    Raises:
        FlatswarmError: an unknown key, or a value out of range (named).
    """
    return load_params(Quadrotor3DParams, "quadrotor3d.toml", path, overrides, "3D quadrotor")


def vehicle3d_params(
    params: Quadrotor3DParams | None = None, n: int | None = None, **per_vehicle: Any
) -> dict[str, Any]:
    """Per-vehicle parameters ``{"mass", "Jx", "Jy", "Jz", "L"}`` for ``Network(params=...)``.

    Args:
        params: the shared defaults (default: the packaged table).
        n: number of vehicles; every leaf gets a leading axis of that length.
        per_vehicle: arrays (n,) overriding some of them, e.g. ``mass=[1.0, 1.2]``.
    """
    p = params if params is not None else load_quadrotor3d_params()
    return per_vehicle_table(p, VEHICLE3D_FIELDS, n, per_vehicle)


def thrust_direction(phi: Array, theta: Array, psi: Array) -> Array:
    """R e_3 for ZYX angles: (cψ sθ cφ + sψ sφ, sψ sθ cφ − cψ sφ, cθ cφ). -> (3,)."""
    sf, cf, st, ct, sp, cp = (
        jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta), jnp.sin(psi), jnp.cos(psi),
    )  # fmt: skip
    return jnp.stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf])


def body_rates(eta: Array, eta_dot: Array) -> Array:
    """ω = W(φ, θ) η̇ for ZYX angles η = (φ, θ, ψ): body angular velocity [rad/s]. -> (3,)."""
    sf, cf, st, ct = jnp.sin(eta[0]), jnp.cos(eta[0]), jnp.sin(eta[1]), jnp.cos(eta[1])
    dphi, dth, dpsi = eta_dot[0], eta_dot[1], eta_dot[2]
    return jnp.stack([dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi])


class _Kinematics(NamedTuple):
    """What f̄_4, h_4 and :func:`body_torque` share, computed once per call: every sin and cos
    costs a Taylor series in the jet-built flat maps (and compile time with it)."""

    sf: Array
    cf: Array
    st: Array
    ct: Array
    psi_dd: Array
    omega: Array  # ω = W η̇, (3,)
    rate: Array  # Ẇ η̇, the part of ω̇ = W η̈ + Ẇ η̇ without η̈, (3,)
    gyro: Array  # ω × Jω, (3,)


def _kinematics(x1: Array, x2: Array, x3: Array, x4: Array, params: Any) -> _Kinematics:
    sf, cf, st, ct = jnp.sin(x3[1]), jnp.cos(x3[1]), jnp.sin(x3[2]), jnp.cos(x3[2])
    dphi, dth, dpsi = x4[1], x4[2], x2[3]
    sct, cct = sf * ct, cf * ct
    wx, wy, wz = dphi - st * dpsi, cf * dth + sct * dpsi, -sf * dth + cct * dpsi
    rate = jnp.stack([
        -ct * dth * dpsi,
        -sf * dphi * dth + cct * dphi * dpsi - sf * st * dth * dpsi,
        -cf * dphi * dth - sct * dphi * dpsi - cf * st * dth * dpsi,
    ])  # fmt: skip
    Jx, Jy, Jz = params["Jx"], params["Jy"], params["Jz"]
    gyro = jnp.stack([(Jz - Jy) * wy * wz, (Jx - Jz) * wz * wx, (Jy - Jx) * wx * wy])
    return _Kinematics(sf, cf, st, ct, x3[3], jnp.stack([wx, wy, wz]), rate, gyro)


def _euler_accelerations(k: _Kinematics, u: Array, params: Any) -> tuple[Array, Array]:
    """(φ̈, θ̈) from the torques (τ_x, τ_y) = u[1:3], given ψ̈: rows x, y of J ω̇ + ω × Jω = τ,
    with ω̇_x = φ̈ − sθ ψ̈ + rate_x and ω̇_y = cφ θ̈ + sφ cθ ψ̈ + rate_y."""
    wx_dot = (u[1] - k.gyro[0]) / params["Jx"]
    wy_dot = (u[2] - k.gyro[1]) / params["Jy"]
    phi_dd = wx_dot + k.st * k.psi_dd - k.rate[0]
    theta_dd = (wy_dot - k.sf * k.ct * k.psi_dd - k.rate[1]) / k.cf
    return phi_dd, theta_dd


def body_torque(x: Array, u: Array, params: dict[str, Any] | None = None) -> Array:
    """Body torques τ = J ω̇ + ω × Jω [N m] the vehicle applies, yaw torque τ_z included.

    Args:
        x: state (4, 4); u: input (4,); params: one vehicle's ``{"Jx", "Jy", "Jz", ...}``
            (default: the packaged table).
    Returns:
        (3,): (τ_x, τ_y) equal u[1:3]; τ_z is what ψ̈ = x_3[3] and the other channels require.
    """
    P = params if params is not None else vehicle3d_params()
    k = _kinematics(x[0], x[1], x[2], x[3], P)
    _, theta_dd = _euler_accelerations(k, u, P)
    wz_dot = -k.sf * theta_dd + k.cf * k.ct * k.psi_dd + k.rate[2]
    return jnp.stack([u[1], u[2], P["Jz"] * wz_dot + k.gyro[2]])


def quadrotor3d(params: Quadrotor3DParams | None = None) -> PureFeedbackSystem:
    """The 3D quadrotor as a :class:`PureFeedbackSystem` (r = 4, m = 4; layout: module doc).

    Its maps take ``p = {"mass", "Jx", "Jy", "Jz", "L"}`` last (one vehicle's values), so a
    network may mix vehicles; ``params`` gives the defaults and the shared gravity.
    """
    p = params if params is not None else load_quadrotor3d_params()
    g = p.gravity

    def f1(x1: Array, x2: Array, params: Any) -> Array:
        return x2

    def f2(x1: Array, x2: Array, x3: Array, params: Any) -> Array:
        acc = x3[0] * thrust_direction(x3[1], x3[2], x1[3]) / params["mass"]
        return jnp.stack([acc[0], acc[1], acc[2] - g, x3[3]])

    def f3(x1: Array, x2: Array, x3: Array, x4: Array, params: Any) -> Array:
        return x4

    def f4(x1: Array, x2: Array, x3: Array, x4: Array, u: Array, params: Any) -> Array:
        phi_dd, theta_dd = _euler_accelerations(_kinematics(x1, x2, x3, x4, params), u, params)
        return jnp.stack([u[0], phi_dd, theta_dd, u[3]])

    def h1(x1: Array, w: Array, params: Any) -> Array:
        return w

    def h2(x1: Array, x2: Array, w: Array, params: Any) -> Array:
        # Thrust vector f = a + g e_3, seen in the yaw frame: (sθ cφ, −sφ, cθ cφ)·‖f‖.
        fx, fy, fz = w[0], w[1], w[2] + g
        c, s = jnp.cos(x1[3]), jnp.sin(x1[3])
        bx, by = c * fx + s * fy, -s * fx + c * fy
        phi = jnp.arctan2(-by, jnp.sqrt(bx**2 + fz**2))
        theta = jnp.arctan2(bx, fz)
        T = params["mass"] * jnp.sqrt(fx**2 + fy**2 + fz**2)
        return jnp.stack([T, phi, theta, w[3]])

    def h3(x1: Array, x2: Array, x3: Array, w: Array, params: Any) -> Array:
        return w

    def h4(x1: Array, x2: Array, x3: Array, x4: Array, w: Array, params: Any) -> Array:
        k = _kinematics(x1, x2, x3, x4, params)
        wx_dot = w[1] - k.st * k.psi_dd + k.rate[0]
        wy_dot = k.cf * w[2] + k.sf * k.ct * k.psi_dd + k.rate[1]
        tau_x = params["Jx"] * wx_dot + k.gyro[0]
        tau_y = params["Jy"] * wy_dot + k.gyro[1]
        return jnp.stack([w[0], tau_x, tau_y, w[3]])

    hover = p.mass * g

    def sampler(key: Array, params: Any) -> tuple[Array, Array]:
        # Near hover and upright (T > 0, |φ|, |θ| < π/2): where h_2's branch is the inverse.
        k1, k2 = jax.random.split(key)
        x = 0.3 * jax.random.normal(k1, (4, 4), dtype=jnp.float64)
        x = x.at[0, 3].set(2.0 * x[0, 3])  # any heading
        x = x.at[2, 0].set(hover * (1.0 + 0.2 * jnp.tanh(x[2, 0])))
        x = x.at[2, 1].set(0.8 * jnp.tanh(x[2, 1])).at[2, 2].set(0.8 * jnp.tanh(x[2, 2]))
        return x, 0.3 * jax.random.normal(k2, (4,), dtype=jnp.float64)

    def region(x: Array, u: Array, params: Any) -> Array:
        half = jnp.pi / 2
        return (x[2, 0] > 0) & (jnp.abs(x[2, 1]) < half) & (jnp.abs(x[2, 2]) < half)

    return PureFeedbackSystem(
        relative_degree=4,
        block_dim=4,
        dynamics=(f1, f2, f3, f4),
        inverses=(h1, h2, h3, h4),
        name="quadrotor3d",
        params=vehicle3d_params(p),
        sampler=sampler,
        region=region,
        region_help=REGION_HELP,
    )
