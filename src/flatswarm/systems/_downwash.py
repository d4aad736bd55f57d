"""Aerodynamic downwash between planar quadrotors (paper eq. (downwash-coupling), appendix).

δ = p^top − p^bottom = (δx, δy), δy > 0. Closed forms from the appendix, with the corrections of
NOTES.md item 3 (torque bounds −L/2..L/2; wind centred under the upper vehicle).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
from jax.scipy.special import erf

from .._coupling import Coupling
from .._types import Array
from ._quadrotor import QuadrotorParams, load_quadrotor_params

Mode = Literal["exact", "approximate"]


def downwash_force(delta: Array, thrust: Array, p: QuadrotorParams) -> Array:
    """Vertical drag force F_D(δ, T) [N] on the lower vehicle (negative: downward).

    Args:
        delta: (..., 2) separation p^top − p^bottom [m], δy > 0.
        thrust: (...) thrust of the upper vehicle [N].
    """
    dx, dy = delta[..., 0], delta[..., 1]
    c2 = p.C2
    a = jnp.sqrt(2.0 * c2) / dy
    scale = p.C3 * jnp.sqrt(jnp.pi) * p.L**2 * thrust / (2.0 * jnp.sqrt(2.0 * c2) * dy)
    return -scale * (erf(a * (dx + p.L / 2)) - erf(a * (dx - p.L / 2)))


def downwash_torque(delta: Array, thrust: Array, p: QuadrotorParams) -> Array:
    """Drag torque τ_D(δ, T) [N m] on the lower vehicle; odd in δx, < 0 for δx > 0."""
    dx, dy = delta[..., 0], delta[..., 1]
    c2, half = p.C2, p.L / 2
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
    return p.C3 * thrust * p.L**2 / dy**2 * (first + second)


def _pair_terms(
    p_top: Array, T_top: Array, p_bot: Array, active: Array, p: QuadrotorParams, torque: bool
) -> tuple[Array, Array]:
    """Force and torque of upper vehicles on lower ones, zero where ``active`` is False."""
    delta = p_top - p_bot
    # Double-where: inactive pairs (the vehicle itself, vehicles below) must not produce inf
    # even in discarded branches, or derivatives pick up NaN.
    safe = jnp.where(active[..., None], delta, jnp.array([0.0, 1.0]))
    F = jnp.where(active, downwash_force(safe, T_top, p), 0.0)
    tau = jnp.where(active, downwash_torque(safe, T_top, p), 0.0) if torque else jnp.zeros_like(F)
    return F, tau


def downwash_coupling(
    params: QuadrotorParams | None = None,
    *,
    mode: Mode = "exact",
    cutoff: tuple[float, float] | Array = (0.5, 2.5),
    torque: bool = False,
    min_gap: float = 1e-3,
) -> Coupling:
    """Downwash as a :class:`Coupling` on planar quadrotors (x_1 = p, x_3 = (T, θ)).

    Args:
        params: vehicle and downwash parameters (default: the paper's table, ρ = 1).
        mode: ``"exact"`` — every vehicle above acts with its true thrust T^j (lower-triangular:
            Δ^i_2 reads x^j_3 of j < i); ``"approximate"`` — F̂_D(δ) = F_D(δ, m g), only vehicles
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
        raise ValueError(f"mode must be 'exact' or 'approximate', got {mode!r}")
    # Left as given (float or traced array) so a sweep can vmap over the cut-off.
    cx, cy = cutoff[0], cutoff[1]
    hover = p.mass * p.gravity

    def active(pj: Array, pi: Array) -> Array:
        above = pj[..., 1] > pi[..., 1]
        if not approx:
            return above
        d = pj - pi
        return above & (jnp.abs(d[..., 0]) < cx) & (jnp.abs(d[..., 1]) < cy)

    def thrust(X: Array) -> Array:
        return jnp.full(X.shape[0], hover) if approx else X[:, 2, 0]

    def assemble(F: Array, tau: Array) -> Array:
        zero = jnp.zeros_like(F)
        acc = jnp.stack([zero, F / p.mass], axis=-1)
        rows = [jnp.zeros_like(acc), acc, jnp.zeros_like(acc)]
        rows.append(jnp.stack([zero, tau / p.inertia], axis=-1))
        return jnp.stack(rows, axis=-2)

    def delta(X: Array) -> Array:
        pos = X[:, 0]
        act = active(pos[:, None], pos[None, :])  # [j, i]
        F, tau = _pair_terms(pos[:, None], thrust(X)[:, None], pos[None, :], act, p, torque)
        return assemble(F.sum(axis=0), tau.sum(axis=0))

    def row(X: Array, i: Array) -> Array:
        pos = X[:, 0]
        act = active(pos, pos[i])
        F, tau = _pair_terms(pos, thrust(X), pos[i], act, p, torque)
        return assemble(F.sum(), tau.sum())

    def graph(X: Array) -> Array:
        pos = X[:, 0]
        A = active(pos[:, None], pos[None, :])
        return A & ~jnp.eye(X.shape[0], dtype=bool)

    def sampler(key: Array, n: int) -> Array:
        k1, k2, k3 = jax.random.split(key, 3)
        X = 0.3 * jax.random.normal(k1, (n, 4, 2), dtype=jnp.float64)
        x = 0.4 * jax.random.normal(k2, (n,), dtype=jnp.float64)
        y = (n - jnp.arange(n)) * 0.6 + 0.1 * jax.random.uniform(k3, (n,), dtype=jnp.float64)
        X = X.at[:, 0, 0].set(x).at[:, 0, 1].set(y)
        return X.at[:, 2, 0].set(hover * (1 + 0.2 * X[:, 2, 0]))

    def domain(X: Array) -> Array:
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
        delta,
        structure="strong" if approx else "lower",
        graph=graph,
        row=row,
        acts_on=acts_on,
        reads={k: reads for k in acts_on},
        domain=domain,
        domain_help=help_text,
        sampler=sampler,
        name=f"downwash({mode}{', torque' if torque else ''})",
    )
