"""Aerodynamic downwash between planar quadrotors (paper eq. (downwash-coupling), appendix).

δ = p^top − p^bottom = (δx, δy), δy > 0. Closed forms from the appendix, with the corrections of
NOTES.md item 3 (torque bounds −L/2..L/2; wind centred under the upper vehicle).
"""

from __future__ import annotations

import math
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import erf

from .._errors import FlatswarmError
from .._types import Array
from ..model._coupling import Coupling
from ..neighbours._cells import CellList
from ._quadrotor import QuadrotorParams, load_quadrotor_params

Mode = Literal["exact", "approximate"]


class Ops(NamedTuple):
    """The elementary functions the closed forms need, so one formula serves jax and CasADi."""

    sqrt: Any
    erf: Any
    exp: Any


JNP = Ops(jnp.sqrt, erf, jnp.exp)


def force_formula(
    dx: Any, dy: Any, thrust: Any, Lt: Any, Lb: Any, C2: float, C3: Any, ops: Ops = JNP
) -> Any:
    """F_D from scalars (or arrays): the one place the appendix's closed form lives.

    :func:`downwash_force` calls it with ``jax.numpy``; the CasADi NMPC baseline with CasADi's
    symbols, so both see the same physics.
    """
    a = ops.sqrt(2.0 * C2) / dy
    scale = C3 * math.sqrt(math.pi) * Lt**2 * thrust / (2.0 * math.sqrt(2.0 * C2) * dy)
    return -scale * (ops.erf(a * (dx + Lb / 2)) - ops.erf(a * (dx - Lb / 2)))


def torque_formula(
    dx: Any, dy: Any, thrust: Any, Lt: Any, Lb: Any, C2: float, C3: Any, ops: Ops = JNP
) -> Any:
    """τ_D from scalars (or arrays), as :func:`force_formula`."""
    half = Lb / 2
    a = ops.sqrt(2.0 * C2) / dy
    k = 2.0 * C2 / dy**2
    first = dy**2 / (4.0 * C2) * (ops.exp(-k * (dx - half) ** 2) - ops.exp(-k * (dx + half) ** 2))
    second = (
        dx * math.sqrt(math.pi) * dy / (2.0 * math.sqrt(2.0 * C2))
        * (ops.erf(a * (dx - half)) - ops.erf(a * (dx + half)))
    )  # fmt: skip
    return C3 * thrust * Lt**2 / dy**2 * (first + second)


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
    Lt = p.L if L_top is None else L_top
    Lb = p.L if L_bottom is None else L_bottom
    return force_formula(delta[..., 0], delta[..., 1], thrust, Lt, Lb, p.C2, p.C3)


def downwash_torque(
    delta: Array,
    thrust: Array,
    p: QuadrotorParams,
    L_top: Array | float | None = None,
    L_bottom: Array | float | None = None,
) -> Array:
    """Drag torque τ_D(δ, T) [N m] on the lower vehicle; odd in δx, < 0 for δx > 0."""
    Lt = p.L if L_top is None else L_top
    Lb = p.L if L_bottom is None else L_bottom
    return torque_formula(delta[..., 0], delta[..., 1], thrust, Lt, Lb, p.C2, p.C3)


#: Relative size below which an interaction is treated as absent for the index-order check of the
#: exact model: outside the cone |δx| < L/2 + κ·δy the force is below this fraction of its
#: value directly below (exp(−2·C2·(κ·δy)²/δy²) = exp(−2·C2·κ²)).
ORDER_NEGLIGIBLE = 1e-12
#: Half-width, beyond L/2, of the footprint in which two vehicles at nearly one altitude are
#: singular [in units of the lower vehicle's size L].
FOOTPRINT_MARGIN = 0.5


#: Width [m] of the band inside the reach over which a truncated downwash tapers smoothly to
#: zero (a C⁴ step), so that the truncated plant stays smooth and the exact model can cancel it.
TAPER = 0.5


def reach_pair(reach: Any, low: tuple[float, float]) -> tuple[float, float]:
    """A reach (R_1, R_2) [m] checked: two finite numbers above ``low`` (half a vehicle plus
    the taper, and the taper), or a one-line :class:`FlatswarmError`."""
    try:
        a, b = (float(v) for v in reach)
    except (TypeError, ValueError):
        raise FlatswarmError(f"downwash reach must be two numbers, got {reach!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a > low[0] and b > low[1]):
        raise FlatswarmError(
            f"downwash reach must exceed (L/2 + taper, taper) = ({low[0]:g}, {low[1]:g}) m, "
            f"got {tuple(reach)}"
        )
    return a, b


def list_support(
    approx: bool, cutoff: Any, reach: tuple[float, float] | None, names: str
) -> tuple[float, float]:
    """The two extents of a downwash neighbour list's box: the approximate model's cut-off
    (within the reach, if any), or the exact model's reach, which it must have (``names``:
    how the reach's two numbers are called in the message)."""
    if approx:
        try:
            a, b = float(cutoff[0]), float(cutoff[1])
        except TypeError:
            raise FlatswarmError(
                "a neighbour list needs a concrete cut-off (not a traced one)"
            ) from None
        return (a, b) if reach is None else (min(a, reach[0]), min(b, reach[1]))
    if reach is None:
        raise FlatswarmError(
            f"exact downwash has no finite range: give reach={names} to truncate it before "
            "asking for a neighbour list (capacity=)"
        )
    return reach


def taper_step(z: Array) -> Array:
    """1 for z ≤ 0, 0 for z ≥ 1, and C⁴ in between: 1 − (126z⁵ − 420z⁶ + 540z⁷ − 315z⁸ + 70z⁹).

    Four continuous derivatives are what the flat maps of r = 4 and RK4 need; a polynomial costs
    a tenth of a C∞ step built from exponentials, on every pair at each coupling evaluation.
    """
    u = jnp.where(z <= 0, 0.0, jnp.where(z >= 1, 1.0, z))
    p = u**5 * (126.0 + u * (-420.0 + u * (540.0 + u * (-315.0 + u * 70.0))))
    return 1.0 - p


def downwash_tail_bound(
    params: QuadrotorParams | None,
    reach: tuple[float, float],
    thrust: float | None = None,
    taper: float = 0.0,
) -> float:
    """Largest force [N] one vehicle can exert on another where a truncated plant drops (part
    of) it: outside (R_x − taper, R_y − taper).

    There either δy ≥ R_y, where F_D ≤ C3·L³·T/δy² ≤ C3·L³·T/R_y², or |δx| ≥ R_x, where
    F_D ≤ C3·L³·T·exp(−2·C2·(|δx| − L/2)²/δy²)/δy², at most C3·L³·T/(2·e·C2·(R_x − L/2)²) over
    all δy (R_x, R_y reduced by the taper). T defaults to the hover thrust m·g.

    This is per pair: the paper's downwash falls off as 1/δy² with a width growing like δy, so
    its sum over a tall formation grows like the log of its height, and no finite reach bounds
    the total (docs/swarm_scale.md, "The plant at scale").
    """
    p = params if params is not None else load_quadrotor_params()
    T = p.mass * p.gravity if thrust is None else float(thrust)
    rx, ry = (v - taper for v in reach_pair(reach, (p.L / 2 + taper, taper)))
    scale = p.C3 * p.L**3 * T
    return scale * max(1.0 / ry**2, 1.0 / (2.0 * math.e * p.C2 * (rx - p.L / 2) ** 2))


def downwash_coupling(
    params: QuadrotorParams | None = None,
    *,
    mode: Mode = "exact",
    cutoff: tuple[float, float] | Array = (0.5, 2.5),
    torque: bool = False,
    min_gap: float = 1e-3,
    reach: tuple[float, float] | None = None,
    capacity: int | None = None,
    cell_capacity: int = 8,
    skin: float = 0.2,
    edge_capacity: int | None = None,
    ordering: Literal["index", "altitude"] = "index",
    taper: tuple[float, float] = (TAPER, TAPER),
) -> Coupling:
    """Downwash as a pairwise :class:`Coupling` on planar quadrotors (x_1 = p, x_3 = (T, θ)).

    Args:
        params: downwash constants and gravity (default: the paper's table, ρ = 1). The vehicles'
            own mass, inertia and size come from the network's per-vehicle parameters
            (the maps' last argument), so vehicles may differ.
        mode: ``"exact"`` — every vehicle above acts with its true thrust T^j (lower-triangular:
            Δ^i_2 reads x^j_3 of j < i); ``"approximate"`` — F̂_D(δ) = F_D(δ, m^j g), only vehicles
            inside the cut-off box −δ̄ ≺ δ ≺ δ̄ (strongly lower-triangular: reads positions only).
        cutoff: δ̄ = (δ̄x, δ̄y) [m] for the approximate mode.
        torque: also apply τ_D on ω̇ (order 4).
        min_gap: vertical separation [m] below which two vehicles inside each other's footprint
            (|δx| < L/2 + ``FOOTPRINT_MARGIN``·L) are singular (F_D ~ 1/δy; NOTES.md item 10).
        reach: (R_x, R_y) [m]: truncate the exact downwash to vehicles above within |δx| < R_x
            and δy < R_y (a swarm simulator must: the exact force has no finite range), tapered
            smoothly to zero over the last ``TAPER`` metres of each (a C⁴ step, so the plant stays
            smooth). The force dropped per pair is at most :func:`downwash_tail_bound`. None: all
            vehicles above.
        capacity: K, to sum over a neighbour list (:class:`~flatswarm.CellList`, O(N·K)) found
            inside jit instead of all pairs; needs a finite support (``reach``, or the cut-off).
        cell_capacity, skin, edge_capacity: the cell list's cell capacity, skin [m] and edge-list
            capacity (see CellList).
        ordering: the exact model's acyclic order: ``"index"`` (default: vehicle i above i+1
            wherever they interact, else the run is rejected) or ``"altitude"`` (the order is
            re-derived from the state at every evaluation, highest first, so vehicles may
            overtake in altitude; edges point only from above, so the graph is acyclic at every
            state away from equal altitude, which ``pair_domain`` flags).
        taper: (W_x, W_y) [m], the widths of the reach's two tapers (default ``TAPER`` each); the
            far field's near part tapers wider, so that its remainder is smooth on a mesh
            (``_farfield``).

    Only vehicles that interact need an order: the exact model's top-down recursion needs a
    vehicle j that acts on i (inside the cone |δx| < L/2 + κ·δy where the force exceeds
    ``ORDER_NEGLIGIBLE`` of its peak, and inside the reach) to come before i in the index order
    (``pair_order``). The plant, the approximate model and Nominal need no order at all; every
    mode is singular only where two vehicles meet in one another's footprint (``pair_domain``).
    """
    p = params if params is not None else load_quadrotor_params()
    approx = mode == "approximate"
    if mode not in ("exact", "approximate"):
        raise FlatswarmError(f"downwash mode must be 'exact' or 'approximate', got {mode!r}")
    if ordering not in ("index", "altitude"):
        raise FlatswarmError(f"downwash ordering must be 'index' or 'altitude', got {ordering!r}")
    # Left as given (float or traced array) so a sweep can vmap over the cut-off.
    cx, cy = cutoff[0], cutoff[1]
    wx, wy = (float(v) for v in taper)
    if reach is not None:
        rx, ry = reach_pair(reach, (wx + p.L / 2, wy))
    g = p.gravity
    kappa = math.sqrt(math.log(1.0 / ORDER_NEGLIGIBLE) / (2.0 * p.C2))

    def active(d: Array) -> Array:
        on = d[..., 1] > 0
        if reach is not None:
            on = on & (jnp.abs(d[..., 0]) < rx) & (d[..., 1] < ry)
        if not approx:
            return on
        return on & (jnp.abs(d[..., 0]) < cx) & (jnp.abs(d[..., 1]) < cy)

    def pair(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0] - xi[0]  # p^top − p^bottom
        act = active(d)
        # Double-where: inactive pairs (the vehicle itself, vehicles below) must not produce inf
        # even in discarded branches, or derivatives pick up NaN.
        safe = jnp.where(act, d, jnp.array([0.0, 1.0]))
        T = pj["mass"] * g if approx else xj[2, 0]
        if reach is not None:
            w = taper_step((jnp.abs(d[0]) - (rx - wx)) / wx)
            T = T * w * taper_step((d[1] - (ry - wy)) / wy)
        F = jnp.where(act, downwash_force(safe, T, p, pj["L"], pi["L"]), 0.0)
        zero = jnp.zeros(2)
        rows = [zero, jnp.stack([jnp.zeros_like(F), F / pi["mass"]]), zero]
        if torque:
            tau = jnp.where(act, downwash_torque(safe, T, p, pj["L"], pi["L"]), 0.0)
            rows.append(jnp.stack([jnp.zeros_like(tau), tau / pi["inertia"]]))
        else:
            rows.append(zero)
        return jnp.stack(rows)

    def graph(X: Array, P: Any) -> Array:
        pos = X[:, 0]
        A = active(pos[:, None] - pos[None, :])  # [j, i]
        return A & ~jnp.eye(X.shape[0], dtype=bool)

    def pair_edge(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        return active(xj[0] - xi[0])

    def pair_order(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0] - xi[0]
        cone = jnp.abs(d[0]) < pi["L"] / 2 + kappa * jnp.maximum(d[1], 0.0)
        return active(d) & cone

    def pair_domain(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0] - xi[0]
        reach_x = jnp.maximum(pi["L"], pj["L"]) * (0.5 + FOOTPRINT_MARGIN)
        return ~((jnp.abs(d[1]) <= min_gap) & (jnp.abs(d[0]) < reach_x))

    hover = p.mass * g

    def sampler(key: Array, n: int, P: Any) -> Array:
        k1, k2, k3 = jax.random.split(key, 3)
        X = 0.3 * jax.random.normal(k1, (n, 4, 2), dtype=jnp.float64)
        x = 0.4 * jax.random.normal(k2, (n,), dtype=jnp.float64)
        y = (n - jnp.arange(n)) * 0.6 + 0.1 * jax.random.uniform(k3, (n,), dtype=jnp.float64)
        X = X.at[:, 0, 0].set(x).at[:, 0, 1].set(y)
        return X.at[:, 2, 0].set(hover * (1 + 0.2 * X[:, 2, 0]))

    cells = None
    if capacity is not None:
        bx, by = list_support(approx, cutoff, None if reach is None else (rx, ry), "(R_x, R_y)")
        foot = p.L * (0.5 + FOOTPRINT_MARGIN) * 2.0  # sizes may differ per vehicle: margin
        cells = CellList(
            lower=(-max(bx, foot), -2.0 * min_gap), upper=(max(bx, foot), by),
            capacity=capacity, cell_capacity=cell_capacity, skin=skin, edge_capacity=edge_capacity,
        )  # fmt: skip

    help_text = (
        f"two vehicles within {min_gap:g} m of altitude inside each other's footprint "
        f"(|δx| < L/2 + {FOOTPRINT_MARGIN:g}·L): F_D ~ 1/δy is singular there"
    )
    acts_on = (2, 4) if torque else (2,)
    reads = (1,) if approx else (1, 3)  # positions, and thrusts T^j of the exact model
    name = f"downwash({mode}{', torque' if torque else ''}"
    name += ", altitude order" if ordering == "altitude" else ""
    name += f", reach={rx:g}x{ry:g} m)" if reach is not None else ")"
    return Coupling(
        pair=pair,
        structure="strong" if approx else "lower",
        graph=graph,
        acts_on=acts_on,
        reads={k: reads for k in acts_on},
        domain_help=help_text,
        sampler=sampler,
        name=name,
        neighbours=cells,
        pair_edge=pair_edge,
        pair_order=None if approx else pair_order,
        pair_domain=pair_domain,
        order=(lambda y, p: -y[1]) if ordering == "altitude" else None,
    )
