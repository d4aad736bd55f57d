"""The experiment's scenario (paper §6): typed, validated, readable from TOML, for every vehicle.

One scenario type serves every vehicle the library flies (``system``: "planar", the paper's, or
"quadrotor3d"): the fields, the TOML reader and the checks are the same, and the vehicle's bundle
(:class:`~flatswarm.experiments._vehicles.CrossingVehicle`) supplies its defaults and limits.

Every field is checked on construction; a bad one raises :class:`FlatswarmError` naming it and,
for numbers, the allowed range. The checks are by class rather than by case: every number has a
finite range, the step count and the memory of a run are estimated and bounded before anything is
allocated (:meth:`Scenario.estimate`), and every value quoted in a message is escaped and capped
(:func:`quote`), so a message is always one short line.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from . import _scenario_size as _size
from ._fields import (  # noqa: F401 (re-exported)
    _RANGES,
    LQR_WEIGHT_RANGE,
    MAX_RHO,
    QUOTE_LIMIT,
    _count,
    _gib,
    _number,
    _range_text,
    clip,
    quote,
)
from ._reach import ALL_PAIRS_MAX, DEFAULT_REACH, plant_reach_field, resolve_reach  # noqa: F401
from ._scenario_checks import (  # noqa: F401 (re-exported)
    CONTROLLERS,
    DIVIDE_RTOL,
    MAX_CAPACITY,
    MAX_CLIMBS,
    MAX_COLUMNS,
    MAX_TRAVEL,
    MEASUREMENTS,
    ORDERINGS,
    VEHICLE_FIELDS,
    _is_default,
    check_scenario,
    controller_field,
)
from ._scenario_size import MAX_STEPS, MEMORY_BUDGET, Estimate  # noqa: F401 (re-exported)
from ._scenario_toml import (  # noqa: F401 (re-exported)
    MAX_SCENARIO_BYTES,
    RENAMED,
    _check_regular,
    _key,
    _os_reason,
    _read_toml,
    scenario_from_toml,
)
from ._vehicles import VEHICLES, CrossingVehicle

ControllerKind = Literal["exact", "approximate", "nominal"]
OrderingKind = Literal["index", "altitude"]
MeasurementKind = Literal["model", "sensor"]
#: "Use the vehicle's default": the fields whose default depends on ``system`` start as this and
#: are filled in on construction (typed as what they become).
_BY_VEHICLE: Any = None


@dataclass(frozen=True)
class Scenario:
    """Crossing formations of quadrotors under downwash, planar (the paper's) or 3D.

    The fields are the same for every vehicle (``system``); a few have a default of their own per
    vehicle (``columns``, ``cutoff``, and the 3D ``turn``, ``nodes``), and those of
    ``VEHICLE_FIELDS`` that a vehicle does not read must keep their defaults.

    Attributes:
        system: the vehicle: "planar" (default) or "quadrotor3d" (:data:`VEHICLES`).
        vehicles: N ≥ 1 (3D: at most 10⁵), in ``columns`` C ≥ 1 (default 1: one stack; 3D: 2).
            Planar: vehicle i (0-based) sits
            in layer l = i // C and column c = i % C of L = ceil(N / C) layers, at altitude
            ``spacing·(L − l) − stagger·c`` and x = σ_l·(vT/2 − v t) + ``column_spacing``·(c −
            (C−1)/2), σ_l = (−1)^(l+1): alternate layers cross at x = 0, t = duration/2, and no
            two vehicles of one layer ever meet. With C = 1 this is the paper's stack.
            3D: layer l heads at l·``turn`` degrees from +x along e_l, its C lanes abreast at
            ``column_spacing``·(c − (C−1)/2) along e_l rotated by +90°, at the same altitudes;
            p = v (t − T/2) e_l + lane offset, yaw the heading. Every layer passes over the
            origin at T/2; with the default 2 × 2, vehicle 0 passes over vehicle 3 and vehicle
            1 over vehicle 2, 1 m apart, 0.5 s before and after.
        controller: "exact", "approximate" or "nominal" (Algorithm 1 with that coupling model).
        measurement: "model" (flat state rebuilt through the controller's own coupling model, the
            paper's reading) or "sensor" (true acceleration plus a Luenberger observer for jerk).
        cutoff: δ̄ = (δ̄x, δ̄y) [m] of the approximate model, each in (0, 1000] (default (0.5,
            2.5); 3D: the cylinder (R_h, R_z), default (1.0, 2.5), see ``_vehicles``).
        speed: v [m/s] in [0, 100]; duration: T [s] > 0, with v·T ≤ ``MAX_TRAVEL``;
            dt: RK4 step τ and control period [s] in [1e-6, 1], dividing T into whole steps.
        rho: air density [kg/m³] in [0, ``MAX_RHO``] (default 1.0, see README);
            torque: apply the drag torque τ_D.
        spacing: layer spacing [m] in [0, 1000]; column_spacing: [m] in [0, 1000] (default 1);
            stagger: altitude step between the columns of a layer [m] (default 0.01, so that the
            index order is the altitude order); altitudes: explicit altitudes [m], one per
            vehicle, each in [-1e4, 1e4].
        plant_reach: the plant's downwash range: "all" (every vehicle above, the paper's), a
            pair (R_x, R_y) [m] truncating it to |δx| < R_x, 0 < δy < R_y (at most
            ``downwash_tail_bound`` neglected per pair), "truncated" (``DEFAULT_REACH``),
            "far" (planar: the near field on lists within ``DEFAULT_REACH`` plus the rest on a
            particle mesh, ``systems._farfield``), or "auto" (default): "all" for
            N ≤ ``ALL_PAIRS_MAX``, else "far" (3D: "truncated", which has no far field). A
            truncated plant, the far field's near part, and the approximate model above
            ``ALL_PAIRS_MAX`` sum over neighbour lists.
        capacity: neighbour-list capacity K; None (default) sizes it from the reference and
            reruns with a larger one on overflow; an integer fixes it (overflow is an error).
        observer_bandwidth: double pole of the jerk observer [rad/s] in (0, 1e6]; with the sensor
            measurement also ≤ 1/dt (the observer is integrated by explicit Euler).
        disturbance_observer: None (default: none) or the bandwidth [rad/s] in (0, 1/dt] of a
            :class:`~flatswarm.control.DisturbanceObserver` (order 1) on every vehicle.
        lqr_q, lqr_r: flat-space LQR weights, Q = q·I, R = r·I, each in ``LQR_WEIGHT_RANGE``.
        ordering: the exact model's acyclic order: "index" (default: vehicle i must stay above
            every later vehicle it interacts with, else the run is rejected) or "altitude"
            (re-derived from the state at every step, highest first: vehicles may overtake).
        climbs: altitude changes of the reference, each ``[vehicle, rise [m], t_start [s],
            t_end [s]]``: the vehicle's reference altitude changes by ``rise`` between the two
            times along a degree-9 polynomial step whose first four derivatives vanish at both
            ends, so the reference is smooth up to snap (what r = 4 needs). Its derivatives come
            from jet, like everything else.
        turn: 3D only, the heading step between layers [deg] in [-360, 360] (default 90: each
            layer crosses the one below at right angles).
        nodes: 3D only, points of the downwash's disk quadrature (default 48; see
            :func:`~flatswarm.systems.downwash3d_coupling`).

    Planar only: ``measurement``, ``torque``, ``altitudes``, ``observer_bandwidth``,
    ``capacity``, ``climbs`` (3D runs model-based, capacities sized along the reference).

    The run's size is bounded too: at most the vehicle's ``max_steps`` steps (planar
    ``MAX_STEPS``, 3D 10⁶) and, by :meth:`estimate`, 80 % of the machine's memory (at least
    ``MEMORY_BUDGET``, 8 GiB), checked before anything is allocated.
    """

    vehicles: int = 4
    controller: ControllerKind = "exact"
    measurement: MeasurementKind = "model"
    cutoff: tuple[float, float] = _BY_VEHICLE
    speed: float = 1.0
    duration: float = 5.0
    dt: float = 0.01
    rho: float = 1.0
    torque: bool = False
    spacing: float = 1.0
    altitudes: tuple[float, ...] | None = None
    observer_bandwidth: float = 20.0
    lqr_q: float = 100.0
    lqr_r: float = 1.0
    columns: int = _BY_VEHICLE
    column_spacing: float = 1.0
    stagger: float = 0.01
    plant_reach: str | tuple[float, float] = "auto"
    capacity: int | None = None
    ordering: OrderingKind = "index"
    climbs: tuple[tuple[int, float, float, float], ...] = ()
    system: str = "planar"
    turn: float | None = None
    nodes: int | None = None
    disturbance_observer: float | None = None

    def __post_init__(self) -> None:
        check_scenario(self)  # fills the vehicle's defaults, then checks every field

    @property
    def vehicle(self) -> CrossingVehicle:
        """The vehicle model of ``system`` (its bundle)."""
        return VEHICLES[self.system]

    @property
    def layers(self) -> int:
        """L = ceil(N / C)."""
        return -(-self.vehicles // self.columns)

    def altitude_list(self) -> list[float]:
        """Reference altitude of each vehicle [m]."""
        return self.altitude_array().tolist()

    def altitude_array(self) -> np.ndarray:
        """:meth:`altitude_list` as a float64 array (N,), built without a Python loop: a list of
        10^6 floats costs seconds to build and convert (the same IEEE operations, bit for bit)."""
        if self.altitudes is not None:
            return np.asarray(self.altitudes, np.float64)
        n, C, L = self.vehicles, self.columns, self.layers
        i = np.arange(n)
        if C == 1:
            return self.spacing * (n - i).astype(np.float64)
        return self.spacing * (L - i // C).astype(np.float64) - self.stagger * (i % C)

    def reach(self) -> tuple[float, float] | None:
        """The plant's downwash reach (R_x, R_y) [m], or None for all pairs."""
        return resolve_reach(self.plant_reach, self.vehicles, self.vehicle.default_reach)

    @property
    def steps(self) -> int:
        """T/τ, a whole number by construction (rounded against floating point)."""
        return _size.steps(self)

    def estimate(self) -> Estimate:
        """Rough cost of simulating this scenario: steps, memory [bytes] and time [s].

        Memory: a working set of about 4 KiB per vehicle for the loop and its neighbour lists,
        plus the vehicle's ``pair_bytes``·N² (planar 64) where downwash is summed over all
        pairs, plus the far field's zero-padded mesh where the plant has one (about 48 bytes a
        padded cell, for the mesh the layout's extent over the run needs); the series (states,
        inputs, references, two channels, 15·8 bytes per vehicle-step) are kept only while
        they fit ``SERIES_AUTO_BYTES``. Time: about 3 µs per vehicle-step plus 10 ns · N² per
        step for all pairs, an order of magnitude from the CPU benchmarks only (compilation
        not included). Cheap: nothing of size N is built, so it can refuse N = 10⁹ at once.
        """
        return _size.estimate(self)

    def with_(self, **changes: Any) -> Scenario:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON: ``system`` first, then the fields this vehicle reads."""
        unread = VEHICLE_FIELDS - self.vehicle.own
        d: dict[str, Any] = {"system": self.system}
        d.update((k, v) for k, v in asdict(self).items() if k not in unread and k != "system")
        d["cutoff"] = list(self.cutoff)
        if isinstance(self.plant_reach, tuple):
            d["plant_reach"] = list(self.plant_reach)
        if self.altitudes is not None:
            d["altitudes"] = list(self.altitudes)
        if "climbs" in d:
            d["climbs"] = [list(c) for c in self.climbs]
        if self.disturbance_observer is None:
            del d["disturbance_observer"]  # absent: the dicts (and digests) of runs without one
        return d

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> Scenario:
        """Read a scenario file of any vehicle; its keys are the field names (``system``
        among them), at the top level or all in one ``[scenario]`` table (not both). Unknown
        keys are errors (the former 3D names are pointed to theirs); ``overrides`` win over the
        file.

        The file must be a regular file of at most ``MAX_SCENARIO_BYTES``, UTF-8 TOML.
        """
        return scenario_from_toml(cls, path, **overrides)
