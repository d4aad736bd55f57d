"""Aerodynamic downwash between 3D quadrotors: the appendix's wind model made axisymmetric.

δ = p^top − p^bottom = (δx, δy, δz), δz > 0, ρ_h = ‖(δx, δy)‖. The wind below the upper
vehicle is the appendix's, with the horizontal offset replaced by the radial distance r from its
(vertical, near-hover) thrust axis: V = C1 √T L_t/δz · exp(−C2 r²/δz²). Its dynamic pressure
½ ρ C_D V² = C3 T L_t²/δz² · exp(−k r²), k = 2 C2/δz², acts on the lower vehicle's horizontal
disk of diameter L_b, and F_D is its integral over that disk (negative: downward):

    F_D = −C3 T L_t²/δz² · I,   I = ∫_{|q| ≤ L_b/2} exp(−k ‖q − (δx, δy)‖²) dA.

I has no elementary closed form off the axis (it is a Marcum-Q function). One direction is done
in closed form: with q = (a sin t, y), a = L_b/2, the chord integral over y is an erf pair,

    I = √π/(2√k) ∫_{−π/2}^{π/2} a cos t · exp(−k (a sin t − δx)²)
                 · [erf(√k (a cos t − δy)) + erf(√k (a cos t + δy))] dt,

an analytic integrand in t, taken by a fixed Gauss–Legendre rule (``NODES`` = 48 points;
jet-compatible: no adaptive quadrature, no loops). The erf pair is evaluated as a difference of
erfc tails, so it keeps its relative accuracy far aside. Against a 200 × 400 polar tensor
rule, wherever F_D exceeds 1e-12 of its value on the axis: ≤ 1e-13 relative for δz ≥ 0.07 m,
3e-12 at 0.05 m, 6e-7 at 0.03 m (vehicles 3 cm apart; 32 points would reach 1e-8 only from
0.07 m). On the axis I = π/k · (1 − exp(−k a²)) in closed form
(:func:`downwash3d_force_on_axis`).

How it differs from the planar model (:func:`~flatswarm.systems.downwash_force`), which has the
same pressure law but integrates it along a span, a line integral of length L_b:

- normalization: the planar D is a force per unit length (an implicit unit depth), the 3D one a
  pressure, and the Gaussian's own normalizations differ (√(π/k) along a line, π/k over a
  plane); far below (δz ≫ L, the pressure uniform over the vehicle) F_3D/F_2D → πL_b²/4 / L_b =
  πL_b/4 (0.24 for L = 0.3 m): the same C3 gives a disk a quarter of the span's force;
- near field: on the axis the planar force diverges like 1/δz, the 3D one is bounded,
  |F_D| → C3 T L_t² π/(2 C2) as δz → 0⁺ (the 1/δz² pressure acts on a spot of area ∝ δz²); it
  still jumps to 0 at δz = 0 and its derivatives blow up at the footprint's edge there, so two
  vehicles inside each other's footprint at nearly one altitude stay singular (``pair_domain``);
- both are even in the offset, peak directly below and decay like exp(−2C2 ρ_h²/δz²) sideways.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erfc

from .._errors import FlatswarmError
from .._types import Array
from ..model._coupling import Coupling
from ..neighbours._cells import CellList
from ._downwash import TAPER, list_support, reach_pair, taper_step
from ._quadrotor3d import Quadrotor3DParams, load_quadrotor3d_params

Mode = Literal["exact", "approximate"]

#: Fraction of the on-axis pressure below which a pair is treated as not interacting for the
#: exact model's index-order check (the planar model's value).
ORDER_NEGLIGIBLE = 1e-12
#: Radius, beyond L/2, of the footprint in which two vehicles at nearly one altitude are
#: singular [in units of the vehicle size L] (the planar model's value).
FOOTPRINT_MARGIN = 0.5

#: Gauss–Legendre points of the rule in t ∈ [−π/2, π/2] (see the module docstring for accuracy).
NODES = 48
#: Fewest and most points a coupling may ask for. Worst relative error of a rule of n points
#: against 200, wherever F_D exceeds 1e-12 of its value on the axis (L = 0.3 m, C2 = 0.7):
#: n = 16: 3e-4 at δz = 0.1 m, 5e-7 at 0.2, 8e-11 at 0.5, 4e-14 at 1; n = 24: 7e-8 at 0.1 m,
#: 2e-12 at 0.2, 1e-14 from 0.3. The rule is fixed, so a plant and a controller model built with
#: the same n see the same force.
NODES_RANGE = (4, 256)


@functools.lru_cache(maxsize=8)
def _rule(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, w = np.polynomial.legendre.leggauss(n)
    return np.sin(t * np.pi / 2), np.cos(t * np.pi / 2), w * np.pi / 2


def disk_integral(
    dx: Array, dy: Array, dz: Array, L_bottom: Array | float, C2: float, nodes: int = NODES
) -> Array:
    """I = ∫ over the disk of diameter L_b of exp(−2C2 ‖q − (δx, δy)‖²/δz²) dA [m²] (scalars).

    Smooth in (δx, δy) including the axis (no ‖δ_h‖ is taken), jet-compatible; δz > 0.
    ``nodes``: points of the Gauss–Legendre rule in t (accuracy: ``NODES_RANGE``'s note).
    """
    sin, cos, wt = _rule(int(nodes))
    a = L_bottom / 2
    sk = math.sqrt(2.0 * C2) / dz  # √k
    h = a * jnp.asarray(cos)  # half-chord at each node
    g = jnp.exp(-((sk * (a * jnp.asarray(sin) - dx)) ** 2))
    # erf(√k(h + δy)) + erf(√k(h − δy)) = erfc(√k(s − h)) − erfc(√k(s + h)), s = |δy|: the same
    # even analytic function on both sides of δy = 0, without erf's cancellation far aside
    # (1 − 1 where the chord lies deep in the Gaussian's tail). One erfc call: one jet series.
    s = jnp.where(dy >= 0, dy, -dy)
    tails = erfc(sk * jnp.stack([s - h, s + h]))
    chord = tails[0] - tails[1]
    return math.sqrt(math.pi) / (2.0 * sk) * jnp.sum(jnp.asarray(wt) * h * g * chord)


def downwash3d_force(
    delta: Array,
    thrust: Array | float,
    p: Quadrotor3DParams,
    L_top: Array | float | None = None,
    L_bottom: Array | float | None = None,
    nodes: int = NODES,
) -> Array:
    """Vertical drag force F_D(δ, T) [N] on the lower vehicle (negative: downward).

    Args:
        delta: (..., 3) separation p^top − p^bottom [m], δz > 0.
        thrust: (...) thrust of the upper vehicle [N].
        p: the downwash constants C1, C2, C_D, ρ (and the default size L).
        L_top: size of the upper vehicle, which scales its wind (V ∝ L/δz); default ``p.L``.
        L_bottom: diameter of the lower vehicle's disk the pressure acts on; default ``p.L``.
        nodes: points of the quadrature rule (:data:`NODES`).
    """
    Lt = p.L if L_top is None else L_top
    Lb = p.L if L_bottom is None else L_bottom
    d = jnp.asarray(delta)
    flat = d.reshape(-1, 3)
    lb = jnp.broadcast_to(jnp.asarray(Lb, dtype=d.dtype), d.shape[:-1]).reshape(-1)
    I = jax.vmap(lambda q, b: disk_integral(q[0], q[1], q[2], b, p.C2, nodes))(flat, lb)
    I = I.reshape(d.shape[:-1])
    return -p.C3 * thrust * Lt**2 / d[..., 2] ** 2 * I


def downwash3d_force_on_axis(
    dz: Array,
    thrust: Array | float,
    p: Quadrotor3DParams,
    L_top: float | None = None,
    L_bottom: float | None = None,
) -> Array:
    """F_D directly below (δx = δy = 0) in closed form [N]:
    −C3 T L_t² π/(2 C2) · (1 − exp(−2 C2 a²/δz²)), a = L_b/2. Bounded as δz → 0⁺."""
    Lt = p.L if L_top is None else L_top
    a = (p.L if L_bottom is None else L_bottom) / 2
    return -p.C3 * thrust * Lt**2 * math.pi / (2 * p.C2) * (1 - jnp.exp(-2 * p.C2 * a**2 / dz**2))


def downwash3d_tail_bound(
    params: Quadrotor3DParams | None,
    reach: tuple[float, float],
    thrust: float | None = None,
    taper: float = 0.0,
) -> float:
    """Largest force [N] one vehicle can exert on another where a truncated 3D plant drops (part
    of) it: outside (R_h − taper, R_z − taper).

    The pressure is at most its value at the disk's nearest point, so I ≤ πa² exp(−k s²), s =
    ρ_h − a (a = L/2). There either δz ≥ R_z, where |F_D| ≤ C3·L²·T·πa²/R_z², or ρ_h ≥ R_h,
    where the bound C3·L²·T·πa²·exp(−2C2 s²/δz²)/δz² is at most C3·L²·T·πa²/(2e·C2·s²) over all
    δz (R_h, R_z reduced by the taper). T defaults to the hover thrust m·g. Per pair, as the
    planar :func:`~flatswarm.systems.downwash_tail_bound`.
    """
    p = params if params is not None else load_quadrotor3d_params()
    T = p.mass * p.gravity if thrust is None else float(thrust)
    a = p.L / 2
    rh, rz = (v - taper for v in reach_pair(reach, (a + taper, taper)))
    scale = p.C3 * p.L**2 * T * math.pi * a**2
    return scale * max(1.0 / rz**2, 1.0 / (2.0 * math.e * p.C2 * (rh - a) ** 2))


def downwash3d_coupling(
    params: Quadrotor3DParams | None = None,
    *,
    mode: Mode = "exact",
    cutoff: tuple[float, float] | Array = (0.5, 2.5),
    min_gap: float = 1e-3,
    reach: tuple[float, float] | None = None,
    capacity: int | None = None,
    cell_capacity: int = 8,
    skin: float = 0.2,
    edge_capacity: int | None = None,
    ordering: Literal["index", "altitude"] = "index",
    nodes: int = NODES,
) -> Coupling:
    """3D downwash as a pairwise :class:`Coupling` on :func:`quadrotor3d` (x_1 = (p, ψ),
    x_3 = (T, φ, θ, ψ̈)): F_D/m^i on the vertical acceleration, x_2's third component (order 2).

    Args:
        params: downwash constants and gravity (default: the packaged table, ρ = 1). Mass and
            size come from the network's per-vehicle parameters (the maps' last argument).
        mode: ``"exact"`` — every vehicle above acts with its true thrust T^j (lower-triangular:
            Δ^i_2 reads x^j_3 of j < i); ``"approximate"`` — F̂_D(δ) = F_D(δ, m^j g), only from
            vehicles inside the cut-off cylinder ‖(δx, δy)‖ < R_h, 0 < δz < R_z (strongly
            lower-triangular: reads positions only).
        cutoff: (R_h, R_z) [m], horizontal radius and vertical range of the approximate model.
        min_gap: vertical separation [m] below which two vehicles inside each other's footprint
            (‖δ_h‖ < L/2 + ``FOOTPRINT_MARGIN``·L) are singular (F_D jumps at δz = 0).
        reach: (R_h, R_z) [m]: truncate the exact downwash to vehicles above within ‖δ_h‖ < R_h
            and δz < R_z, tapered to zero over the last ``TAPER`` metres of each (a C⁴ step, in
            ‖δ_h‖² so that it stays smooth on the axis). The force dropped per pair is at most
            :func:`downwash3d_tail_bound`. None: all vehicles above.
        capacity: K, to sum over a neighbour list (:class:`~flatswarm.CellList` over the
            positions, O(N·K)) instead of all pairs; needs a finite support (``reach``, or the
            cut-off).
        cell_capacity, skin, edge_capacity: the cell list's cell capacity, skin [m] and edge-list
            capacity (see CellList).
        ordering: the exact model's acyclic order: ``"index"`` (vehicle i above i+1 wherever
            they interact, else the run is rejected) or ``"altitude"`` (re-derived from the
            state at every evaluation, highest first, as the planar coupling's).
        nodes: points of the Gauss–Legendre rule of the disk integral (default ``NODES`` = 48,
            accurate to 1e-13 from δz = 0.07 m; 16 points cost a third and keep 1e-10 from
            δz = 0.5 m, see ``NODES_RANGE``): a swarm whose vehicles never pass closer allows
            fewer.

    Only interacting vehicles need an order: in the exact model a vehicle j above i inside the
    cone ‖δ_h‖ < L_i/2 + κ δz (outside it the pressure on i's disk is below ``ORDER_NEGLIGIBLE``
    of its value on j's axis) and inside the reach must come before i (``pair_order``).
    """
    p = params if params is not None else load_quadrotor3d_params()
    if mode not in ("exact", "approximate"):
        raise FlatswarmError(f"downwash mode must be 'exact' or 'approximate', got {mode!r}")
    if ordering not in ("index", "altitude"):
        raise FlatswarmError(f"downwash ordering must be 'index' or 'altitude', got {ordering!r}")
    approx = mode == "approximate"
    rh, rz = cutoff[0], cutoff[1]  # left as given so a sweep can vmap over the cut-off
    if not isinstance(rh, jax.Array) and not (float(rh) > 0 and float(rz) > 0):
        raise FlatswarmError(f"downwash cutoff (R_h, R_z) must be positive, got {tuple(cutoff)}")
    if not (isinstance(min_gap, (int, float)) and min_gap >= 0):
        raise FlatswarmError(f"downwash min_gap must be a number >= 0, got {min_gap!r}")
    lo, hi = NODES_RANGE
    if isinstance(nodes, bool) or not isinstance(nodes, (int, np.integer)) or not lo <= nodes <= hi:
        raise FlatswarmError(f"downwash nodes must be an integer in [{lo}, {hi}], got {nodes!r}")
    if reach is not None:
        qh, qz = reach_pair(reach, (TAPER + p.L / 2, TAPER))
        # the horizontal taper runs in ρ_h² from (R_h − taper)² to R_h²
        h_in, h_band = (qh - TAPER) ** 2, qh**2 - (qh - TAPER) ** 2
    g = p.gravity
    kappa = math.sqrt(math.log(1.0 / ORDER_NEGLIGIBLE) / (2.0 * p.C2))

    def horizontal2(d: Array) -> Array:
        return d[..., 0] ** 2 + d[..., 1] ** 2

    def active(d: Array) -> Array:
        on = d[..., 2] > 0
        if reach is not None:
            on = on & (horizontal2(d) < qh**2) & (d[..., 2] < qz)
        if not approx:
            return on
        return on & (horizontal2(d) < rh**2) & (d[..., 2] < rz)

    def pair(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0, :3] - xi[0, :3]  # p^top − p^bottom
        act = active(d)
        # Double-where: inactive pairs (itself, vehicles below) must not make inf even in a
        # discarded branch, or derivatives pick up NaN.
        safe = jnp.where(act, d, jnp.array([0.0, 0.0, 1.0]))
        T = pj["mass"] * g if approx else xj[2, 0]
        if reach is not None:
            w = taper_step((horizontal2(safe) - h_in) / h_band)
            T = T * w * taper_step((safe[2] - (qz - TAPER)) / TAPER)
        I = disk_integral(safe[0], safe[1], safe[2], pi["L"], p.C2, nodes)
        F = jnp.where(act, -p.C3 * T * pj["L"] ** 2 / safe[2] ** 2 * I, 0.0)
        zero = jnp.zeros(4)
        acc = jnp.stack([jnp.zeros_like(F), jnp.zeros_like(F), F / pi["mass"], jnp.zeros_like(F)])
        return jnp.stack([zero, acc, zero, zero])

    def graph(X: Array, P: Any) -> Array:
        pos = X[:, 0, :3]
        A = active(pos[:, None] - pos[None, :])  # [j, i]
        return A & ~jnp.eye(X.shape[0], dtype=bool)

    def pair_edge(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        return active(xj[0, :3] - xi[0, :3])

    def pair_order(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0, :3] - xi[0, :3]
        cone = pi["L"] / 2 + kappa * jnp.maximum(d[2], 0.0)
        return active(d) & (horizontal2(d) < cone**2)

    def pair_domain(xj: Array, xi: Array, pj: Any, pi: Any) -> Array:
        d = xj[0, :3] - xi[0, :3]
        foot = jnp.maximum(pi["L"], pj["L"]) * (0.5 + FOOTPRINT_MARGIN)
        return ~((jnp.abs(d[2]) <= min_gap) & (horizontal2(d) < foot**2))

    hover = p.mass * g

    def sampler(key: Array, n: int, P: Any) -> Array:
        k1, k2, k3 = jax.random.split(key, 3)
        X = 0.3 * jax.random.normal(k1, (n, 4, 4), dtype=jnp.float64)
        xy = 0.4 * jax.random.normal(k2, (n, 2), dtype=jnp.float64)
        z = (n - jnp.arange(n)) * 0.6 + 0.1 * jax.random.uniform(k3, (n,), dtype=jnp.float64)
        X = X.at[:, 0, :2].set(xy).at[:, 0, 2].set(z)
        tilt = 0.5 * jnp.tanh(X[:, 2, 1:3])  # roll and pitch, well inside |φ|, |θ| < π/2
        X = X.at[:, 2, 1:3].set(tilt)
        return X.at[:, 2, 0].set(hover * (1 + 0.2 * X[:, 2, 0]))

    cells = None
    if capacity is not None:
        bh, bz = list_support(approx, cutoff, None if reach is None else (qh, qz), "(R_h, R_z)")
        foot = p.L * (0.5 + FOOTPRINT_MARGIN) * 2.0  # sizes may differ per vehicle: margin
        b = max(bh, foot)
        # A box over the positions alone: yaw, y's fourth coordinate, is unbounded.
        cells = CellList(
            lower=(-b, -b, -2.0 * min_gap), upper=(b, b, bz), capacity=capacity,
            cell_capacity=cell_capacity, skin=skin, edge_capacity=edge_capacity, axes=(0, 1, 2),
        )  # fmt: skip

    help_text = (
        f"two vehicles within {min_gap:g} m of altitude inside each other's footprint "
        f"(‖δ_h‖ < L/2 + {FOOTPRINT_MARGIN:g}·L): F_D jumps at δz = 0 there"
    )
    name = f"downwash3d({mode}"
    name += ", altitude order" if ordering == "altitude" else ""
    name += f", {nodes} nodes" if nodes != NODES else ""
    name += f", reach={qh:g}x{qz:g} m)" if reach is not None else ")"
    return Coupling(
        pair=pair,
        structure="strong" if approx else "lower",
        graph=graph,
        acts_on=(2,),
        reads={2: (1,) if approx else (1, 3)},
        domain_help=help_text,
        sampler=sampler,
        name=name,
        neighbours=cells,
        pair_edge=pair_edge,
        pair_order=None if approx else pair_order,
        pair_domain=pair_domain,
        order=(lambda y, p: -y[2]) if ordering == "altitude" else None,
    )
