"""Aerodynamic downwash between planar quadrotors (paper eq. (downwash-coupling), appendix).

δ = p^top − p^bottom = (δx, δy), δy > 0. Closed forms from the appendix, with the corrections of
NOTES.md item 3 (torque bounds −L/2..L/2; wind centred under the upper vehicle).
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp
from jax.scipy.special import erf

from .._coupling import Coupling
from .._errors import FlatswarmError
from .._types import Array
from ._quadrotor import QuadrotorParams, load_quadrotor_params

Mode = Literal["exact", "approximate"]


def downwash_force(
    delta: Array,
    thrust: Array,
    p: QuadrotorParams,
    L_top: Array | float | None = None,
    L_bottom: Array | float | None = None,
) -> Array:
    """Vertical drag force F_D(δ, T) [N] on the lower vehicle (negative: downward).

    Args:
        delta: (..., 2) separation p^top − p^bottom [m], δy > 0.
        thrust: (...) thrust of the upper vehicle [N].
        p: the downwash constants C1, C2, C_D, ρ (and the default size L).
        L_top: size of the upper vehicle, which scales its wind (V ∝ L/δy); default ``p.L``.
        L_bottom: size of the lower vehicle, the span the drag is integrated over; default ``p.L``.
    """
    dx, dy = delta[..., 0], delta[..., 1]
    Lt = p.L if L_top is None else L_top
    Lb = p.L if L_bottom is None else L_bottom
    c2 = p.C2
    a = jnp.sqrt(2.0 * c2) / dy
    scale = p.C3 * jnp.sqrt(jnp.pi) * Lt**2 * thrust / (2.0 * jnp.sqrt(2.0 * c2) * dy)
    return -scale * (erf(a * (dx + Lb / 2)) - erf(a * (dx - Lb / 2)))


def downwash_torque(
    delta: Array,
    thrust: Array,
    p: QuadrotorParams,
    L_top: Array | float | None = None,
    L_bottom: Array | float | None = None,
) -> Array:
    """Drag torque τ_D(δ, T) [N m] on the lower vehicle; odd in δx, < 0 for δx > 0."""
    dx, dy = delta[..., 0], delta[..., 1]
    Lt = p.L if L_top is None else L_top
    Lb = p.L if L_bottom is None else L_bottom
    c2, half = p.C2, Lb / 2
    k = 2.0 * c2 / dy**2
    sk = jnp.sqrt(k)
    first = dy**2 / (4.0 * c2) * (jnp.exp(-k * (dx - half) ** 2) - jnp.exp(-k * (dx + half) ** 2))
    second = (
        dx
        * jnp.sqrt(jnp.pi)
        * dy
        / (2.0 * jnp.sqrt(2.0 * c2))
        * (erf(sk * (dx - half)) - erf(sk * (dx + half)))
    )
    return p.C3 * thrust * Lt**2 / dy**2 * (first + second)


def downwash_coupling(
    params: QuadrotorParams | None = None,
    *,
    mode: Mode = "exact",
    cutoff: tuple[float, float] | Array = (0.5, 2.5),
    torque: bool = False,
    min_gap: float = 1e-3,
) -> Coupling:
    """Downwash as a pairwise :class:`Coupling` on planar quadrotors (x_1 = p, x_3 = (T, θ)).

    Args:
        params: downwash constants and gravity (default: the paper's table, ρ = 1). The vehicles'
            own mass, inertia and size come from the network's per-vehicle parameters
            (``uses_params``), so vehicles may differ.
        mode: ``"exact"`` — every vehicle above acts with its true thrust T^j (lower-triangular:
            Δ^i_2 reads x^j_3 of j < i); ``"approximate"`` — F̂_D(δ) = F_D(δ, m^j g), only vehicles
            inside the cut-off box −δ̄ ≺ δ ≺ δ̄ (strongly lower-triangular: reads positions only).
        cutoff: δ̄ = (δ̄x, δ̄y) [m] for the approximate mode.
        torque: also apply τ_D on ω̇ (order 4).
        min_gap: smallest vertical separation [m] inside the validity domain (NOTES.md item 10).

    The index order must be the altitude order (index 0 highest) for the exact mode to be
    lower-triangular; equal altitudes under downwash are singular (F_D ~ 1/δy).
    """
    p = params if params is not None else load_quadrotor_params()
    approx = mode == "approximate"
    if mode not in ("exact", "approximate"):
        raise FlatswarmError(f"downwash mode must be 'exact' or 'approximate', got {mode!r}")
    # Left as given (float or traced array) so a sweep can vmap over the cut-off.
    cx, cy = cutoff[0], cutoff[1]
    g = p.gravity

    def active(d: Array) -> Array:
        above = d[..., 1] > 0
        if not approx:
            return above
        return above & (jnp.abs(d[..., 0]) < cx) & (jnp.abs(d[..., 1]) < cy)

    def pair(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0] - xi[0]  # p^top − p^bottom
        act = active(d)
        # Double-where: inactive pairs (the vehicle itself, vehicles below) must not produce inf
        # even in discarded branches, or derivatives pick up NaN.
        safe = jnp.where(act, d, jnp.array([0.0, 1.0]))
        T = pj["mass"] * g if approx else xj[2, 0]
        F = jnp.where(act, downwash_force(safe, T, p, pj["L"], pi["L"]), 0.0)
        zero = jnp.zeros(2)
        rows = [zero, jnp.stack([jnp.zeros_like(F), F / pi["mass"]]), zero]
        if torque:
            tau = jnp.where(act, downwash_torque(safe, T, p, pj["L"], pi["L"]), 0.0)
            rows.append(jnp.stack([jnp.zeros_like(tau), tau / pi["inertia"]]))
        else:
            rows.append(zero)
        return jnp.stack(rows)

    def graph(X: Array, params: Any = None) -> Array:
        pos = X[:, 0]
        A = active(pos[:, None] - pos[None, :])  # [j, i]
        return A & ~jnp.eye(X.shape[0], dtype=bool)

    hover = p.mass * g

    def sampler(key: Array, n: int) -> Array:
        k1, k2, k3 = jax.random.split(key, 3)
        X = 0.3 * jax.random.normal(k1, (n, 4, 2), dtype=jnp.float64)
        x = 0.4 * jax.random.normal(k2, (n,), dtype=jnp.float64)
        y = (n - jnp.arange(n)) * 0.6 + 0.1 * jax.random.uniform(k3, (n,), dtype=jnp.float64)
        X = X.at[:, 0, 0].set(x).at[:, 0, 1].set(y)
        return X.at[:, 2, 0].set(hover * (1 + 0.2 * X[:, 2, 0]))

    def domain(X: Array, params: Any = None) -> Array:
        pos = X[:, 0]
        if approx:  # strong: any order, but F̂_D diverges as δy → 0 inside the box
            d = pos[:, None] - pos[None, :]
            near = (jnp.abs(d[..., 1]) <= min_gap) & (jnp.abs(d[..., 0]) < cx)
            near = near & ~jnp.eye(X.shape[0], dtype=bool)
            return ~near.any(axis=0)
        # exact: the index order must be the altitude order, with a gap
        gap = pos[:-1, 1] - pos[1:, 1]
        return jnp.concatenate([jnp.array([True]), gap > min_gap])

    help_text = (
        f"no two vehicles within {min_gap:g} m of altitude inside the cut-off box (F̂_D ~ 1/δy)"
        if approx
        else f"vehicle i must fly more than {min_gap:g} m below vehicle i-1: the index order is "
        "the altitude order of the lower-triangular coupling, and F_D ~ 1/δy"
    )
    acts_on = (2, 4) if torque else (2,)
    reads = (1,) if approx else (1, 3)  # positions, and thrusts T^j of the exact model
    return Coupling(
        pair=pair,
        structure="strong" if approx else "lower",
        graph=graph,
        acts_on=acts_on,
        reads={k: reads for k in acts_on},
        domain=domain,
        domain_help=help_text,
        sampler=sampler,
        name=f"downwash({mode}{', torque' if torque else ''})",
        uses_params=True,
    )
