"""The vehicles a crossing scenario can fly, each as one bundle of data and pure functions.

A :class:`CrossingVehicle` is everything of a vehicle model that the crossing composition
(``_simulation.py``) needs: its subsystem and per-vehicle parameters, its downwash (the plant's
and the controller model's coupling), its reference, which output axis is up, and its limits and
scenario defaults. Planar and 3D quadrotors differ only here; a third vehicle is a third bundle.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import jax.numpy as jnp
import numpy as np
from jax.experimental.jet import jet

from .._types import Array
from ..model._coupling import Coupling
from ..model._subsystem import PureFeedbackSystem
from ..systems import downwash_coupling, load_quadrotor_params, planar_quadrotor, vehicle_params
from ..systems._downwash import taper_step
from ..systems._downwash3d import NODES, downwash3d_coupling
from ..systems._quadrotor3d import load_quadrotor3d_params, quadrotor3d, vehicle3d_params

if TYPE_CHECKING:
    from ._scenario import Scenario
    from ._simulation import CrossingResult

Reference = Callable[[Array], tuple[Array, Array]]


@dataclass(frozen=True)
class CrossingVehicle:
    """One vehicle model of the crossing scenario (see module).

    Attributes:
        name: the scenario's ``system`` value; label: words for messages and titles.
        defaults: the scenario fields whose default depends on the vehicle.
        own: the vehicle-specific scenario fields this vehicle reads (of
            ``_scenario.VEHICLE_FIELDS``); the others must stay at their defaults.
        reach_names: how messages name the two numbers of ``plant_reach``.
        default_reach: the plant's reach above ``ALL_PAIRS_MAX`` vehicles (``"auto"``).
        max_vehicles, max_steps: the largest N and step count of one scenario.
        all_pairs_max: most vehicles whose plant may sum over all pairs (None: memory decides).
        pair_bytes: memory of one pair's downwash when summed over all pairs (the estimate).
        up: the output axis of altitude (the downwash channel's axis of x_2).
        outputs: m, the flat output's dimension; position: how many leading output coordinates
            are the position; tracked: the output coordinates the errors measure (None: all);
            yaw: the output index of yaw, or None.
        load_params: the parameter table at a given ``rho``; subsystem: one vehicle's
            subsystem from that table; vehicle_params: its per-vehicle parameters for N.
        downwash: the vehicle's downwash coupling from the scenario, the table and the
            keyword arguments the composition chose (mode, cut-off, reach, lists, ordering).
        reference: the scenario's flat reference t ↦ (Z_ref, v_ref).
        plot: the figure of one run, as PNG.
    """

    name: str
    label: str
    defaults: Mapping[str, Any]
    own: frozenset[str]
    reach_names: str
    default_reach: tuple[float, float]
    max_vehicles: int | None
    max_steps: int
    all_pairs_max: int | None
    pair_bytes: float
    up: int
    outputs: int
    position: int
    tracked: tuple[int, ...] | None
    yaw: int | None
    load_params: Callable[..., Any]
    subsystem: Callable[[Any], PureFeedbackSystem]
    vehicle_params: Callable[[Any, int], Any]
    downwash: Callable[..., Coupling]
    reference: Callable[[Scenario], Reference]
    plot: Callable[[CrossingResult, str | Path], Path]


# -- planar quadrotors (the paper's) ---------------------------------------------------------
def taper_rise(z: Array) -> Array:
    """0 for z ≤ 0, 1 for z ≥ 1, a degree-9 polynomial in between whose first four derivatives
    vanish at both ends (1 − :func:`~flatswarm.systems.taper_step`)."""
    return 1.0 - taper_step(z)


def planar_reference(sc: Scenario) -> Reference:
    """Flat reference: p_ref,1 = σ_l (vT/2 − v t) + column offset, constant altitude (see
    :class:`Scenario`; with one column, the paper's (−1)^i (vT/2 − v t), 1-based i)."""
    n, C = sc.vehicles, sc.columns
    layer, col = np.arange(n) // C, np.arange(n) % C
    sign = jnp.asarray((-1.0) ** (layer + 1))
    offset = jnp.asarray(sc.column_spacing * (col - (C - 1) / 2)) if C > 1 else 0.0
    alt = jnp.asarray(sc.altitude_array())
    v, T = sc.speed, sc.duration
    if not sc.climbs:

        def ref(t: Array) -> tuple[Array, Array]:
            x = sign * (v * T / 2 - v * t) + offset
            p = jnp.stack([x, alt], axis=-1)
            vel = jnp.stack([-sign * v, jnp.zeros(n)], axis=-1)
            zero = jnp.zeros((n, 2))
            return jnp.stack([p, vel, zero, zero], axis=1), zero

        return ref
    who = np.asarray([c[0] for c in sc.climbs])  # numpy: the reference may be built under jit
    rise = jnp.asarray([c[1] for c in sc.climbs])
    t0 = jnp.asarray([c[2] for c in sc.climbs])
    t1 = jnp.asarray([c[3] for c in sc.climbs])
    onto = jnp.asarray(np.arange(n)[:, None] == who[None, :], float)  # (N, climbs)

    def position(t: Array) -> Array:
        x = sign * (v * T / 2 - v * t) + offset
        y = alt + onto @ (rise * taper_rise((t - t0) / (t1 - t0)))
        return jnp.stack([x, y], axis=-1)

    def ref_climbing(t: Array) -> tuple[Array, Array]:
        # p and its four derivatives (v, a, jerk, snap) by Taylor-mode AD: jet's terms are
        # derivatives, and t's own series is (1, 0, 0, 0).
        one, zero = jnp.ones_like(t), jnp.zeros_like(t)
        p, terms = jet(position, (t,), ((one, zero, zero, zero),))
        return jnp.stack([p, *terms[:3]], axis=1), terms[3]

    return ref_climbing


def _planar_downwash(sc: Scenario, params: Any, **kw: Any) -> Coupling:
    return downwash_coupling(params, torque=sc.torque, **kw)


def _planar_plot(res: CrossingResult, path: str | Path) -> Path:
    """Trajectories with references (left) and per-vehicle error over time (right), as PNG."""
    fig = res.result.figure(f"{res.scenario.controller}: e_pos = {res.e_pos:.3g} m")
    ax1, ax2 = fig.axes
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("altitude y [m]")
    ax2.set_ylabel("position error [m]")
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out


PLANAR = CrossingVehicle(
    name="planar", label="planar quadrotors",
    defaults=MappingProxyType({"columns": 1, "cutoff": (0.5, 2.5)}),
    own=frozenset({"measurement", "torque", "altitudes", "observer_bandwidth", "capacity",
                   "climbs"}),
    reach_names="[R_x, R_y]", default_reach=(2.75, 4.75),
    max_vehicles=None, max_steps=10**7, all_pairs_max=None, pair_bytes=64.0,
    up=1, outputs=2, position=2, tracked=None, yaw=None,
    load_params=load_quadrotor_params, subsystem=planar_quadrotor, vehicle_params=vehicle_params,
    downwash=_planar_downwash, reference=planar_reference, plot=_planar_plot,
)  # fmt: skip


# -- 3D quadrotors ---------------------------------------------------------------------------
def layout3d(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per vehicle: heading e_l (N, 2), lane offset o_c e_l⊥ (N, 2), altitude (N,) and yaw
    (N,) of the 3D reference: layer l heads at l·``turn`` degrees from +x."""
    n, C = sc.vehicles, sc.columns
    assert sc.turn is not None  # filled in for this vehicle
    layer, lane = np.arange(n) // C, np.arange(n) % C
    h = np.deg2rad(sc.turn) * layer
    e = np.stack([np.cos(h), np.sin(h)], axis=-1)
    perp = np.stack([-np.sin(h), np.cos(h)], axis=-1)
    off = (sc.column_spacing * (lane - (C - 1) / 2))[:, None] * perp
    L = sc.layers
    alt = sc.spacing * (L - layer) - sc.stagger * lane
    yaw = np.angle(np.exp(1j * h))
    return e, off, alt, yaw


def reference3d(sc: Scenario) -> Reference:
    """Flat reference: y = (p, ψ), p = v (t − T/2) e_l + lane offset at constant altitude."""
    e, off, alt, yaw = (jnp.asarray(a) for a in layout3d(sc))
    n, v, T = sc.vehicles, sc.speed, sc.duration

    def ref(t: Array) -> tuple[Array, Array]:
        xy = v * (t - T / 2) * e + off
        p = jnp.concatenate([xy, alt[:, None], yaw[:, None]], axis=-1)
        vel = jnp.concatenate([v * e, jnp.zeros((n, 2))], axis=-1)
        zero = jnp.zeros((n, 4))
        return jnp.stack([p, vel, zero, zero], axis=1), zero

    return ref


def _downwash3d(sc: Scenario, params: Any, **kw: Any) -> Coupling:
    assert sc.nodes is not None  # filled in for this vehicle
    return downwash3d_coupling(params, nodes=sc.nodes, **kw)


def _plot3d(res: CrossingResult, path: str | Path) -> Path:
    from ._crossing3d import plot3d  # matplotlib: loaded on first use

    return plot3d(res, path)


#: The 3D plant's reach above ``ALL_PAIRS_MAX`` vehicles (R_h, R_z) is the planar one: full
#: force within (2.25, 4.25) m, at most 0.0022 N dropped per pair at hover
#: (downwash3d_tail_bound). The 3D default cut-off (R_h, R_z) is wider than the planar δ̄x:
#: the axisymmetric wake 1 m below is wide (its pressure e-folds at δz/√(2 C2) = 0.85 m), so
#: 0.5 m keeps too little of it (e_pos 7.2e-3 against Nominal's 9.9e-3 at the defaults, against
#: 2.9e-3 with 1.0). Each pair
#: of an all-pairs sum is a disk quadrature: about 4 KiB of intermediates (1 GiB at N = 512).
QUADROTOR3D = CrossingVehicle(
    name="quadrotor3d", label="3D quadrotors",
    defaults=MappingProxyType({"columns": 2, "cutoff": (1.0, 2.5), "turn": 90.0, "nodes": NODES}),
    own=frozenset({"turn", "nodes"}),
    reach_names="[R_h, R_z]", default_reach=(2.75, 4.75),
    max_vehicles=10**5, max_steps=10**6, all_pairs_max=512, pair_bytes=4096.0,
    up=2, outputs=4, position=3, tracked=(0, 1, 2), yaw=3,
    load_params=load_quadrotor3d_params, subsystem=quadrotor3d, vehicle_params=vehicle3d_params,
    downwash=_downwash3d, reference=reference3d, plot=_plot3d,
)  # fmt: skip

#: The vehicles, by the scenario's ``system`` value.
VEHICLES: Mapping[str, CrossingVehicle] = MappingProxyType(
    {v.name: v for v in (PLANAR, QUADROTOR3D)}
)
