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

import math
import os
import stat
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple

from .._errors import FlatswarmError
from ..systems._downwash3d import NODES_RANGE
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
from ._vehicles import PLANAR, VEHICLES, CrossingVehicle

ControllerKind = Literal["exact", "approximate", "nominal"]
OrderingKind = Literal["index", "altitude"]
ORDERINGS: tuple[str, ...] = ("index", "altitude")
#: Most climbs one scenario may list.
MAX_CLIMBS = 1000
MeasurementKind = Literal["model", "sensor"]
CONTROLLERS: tuple[str, ...] = ("exact", "approximate", "nominal")
MEASUREMENTS: tuple[str, ...] = ("model", "sensor")

#: Most simulation steps (duration / dt) one planar scenario may ask for (each vehicle's
#: ``max_steps``).
MAX_STEPS = PLANAR.max_steps
#: Most memory [bytes] a run may need by :meth:`Scenario.estimate` (8 GiB).
MEMORY_BUDGET = 8 * 2**30
#: Largest scenario file [bytes] :meth:`Scenario.from_toml` reads (1 MiB).
MAX_SCENARIO_BYTES = 2**20
#: Largest distance [m] a vehicle may travel in one run (speed · duration).
MAX_TRAVEL = 1e5
#: Relative tolerance of "dt divides duration".
DIVIDE_RTOL = 1e-9
#: Most columns (and the most neighbour capacity) a scenario may ask for.
MAX_COLUMNS = 10**6
MAX_CAPACITY = 4096

#: The fields only some vehicles read (each vehicle's ``own``); any other vehicle refuses them
#: unless they keep their default.
VEHICLE_FIELDS = frozenset(
    {"measurement", "torque", "altitudes", "observer_bandwidth", "capacity", "climbs", "turn",
     "nodes"}
)  # fmt: skip
#: Field names of the former 3D scenario, named in the message that refuses them.
RENAMED = {"per_layer": "columns", "layer_spacing": "spacing", "lane_spacing": "column_spacing"}
#: "Use the vehicle's default": the fields whose default depends on ``system`` start as this and
#: are filled in on construction (typed as what they become).
_BY_VEHICLE: Any = None


def controller_field(controller: Any) -> None:
    """A scenario's ``controller`` checked: one of ``CONTROLLERS``."""
    if not isinstance(controller, str) or controller not in CONTROLLERS:
        raise FlatswarmError(
            f"scenario field 'controller' must be one of {', '.join(CONTROLLERS)}, "
            f"got {quote(controller)}"
        )


class Estimate(NamedTuple):
    """Rough cost of one ``simulate`` run (see :meth:`Scenario.estimate`)."""

    steps: int
    memory_bytes: float
    seconds: float

    def __str__(self) -> str:
        return f"{_count(self.steps)} steps, {_gib(self.memory_bytes)}, {self.seconds:.3g} s"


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
            N ≤ ``ALL_PAIRS_MAX``, else "far" (3D: "truncated"). A truncated plant, and the
            approximate model above ``ALL_PAIRS_MAX``, sum over neighbour lists.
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
    ``MAX_STEPS``, 3D 10⁶) and ``MEMORY_BUDGET`` bytes by
    :meth:`estimate`, checked before anything is allocated.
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
        vehicle = self._fill_vehicle()
        n = self.vehicles
        most = vehicle.max_vehicles or math.inf
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= most:
            allowed = ">= 1" if most == math.inf else f"in [1, {most}]"
            raise FlatswarmError(
                f"scenario field 'vehicles' must be an integer {allowed}, got {quote(n)}"
            )
        c = self.columns
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= MAX_COLUMNS:
            raise FlatswarmError(
                f"scenario field 'columns' must be an integer in [1, {MAX_COLUMNS}], got {quote(c)}"
            )
        k = self.capacity
        if k is not None and (
            isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_CAPACITY
        ):
            raise FlatswarmError(
                f"scenario field 'capacity' must be an integer in [1, {MAX_CAPACITY}] (or absent "
                f"for automatic), got {quote(k)}"
            )
        object.__setattr__(
            self, "plant_reach", plant_reach_field(self.plant_reach, vehicle.reach_names)
        )
        controller_field(self.controller)
        if not isinstance(self.measurement, str) or self.measurement not in MEASUREMENTS:
            raise FlatswarmError(
                f"scenario field 'measurement' must be one of {', '.join(MEASUREMENTS)}, "
                f"got {quote(self.measurement)}"
            )
        if not isinstance(self.cutoff, (tuple, list)) or len(self.cutoff) != 2:
            raise FlatswarmError(
                f"scenario field 'cutoff' must be two numbers, got {quote(self.cutoff)}"
            )
        object.__setattr__(self, "cutoff", tuple(_number("cutoff", c) for c in self.cutoff))
        for name in (
            "speed", "duration", "dt", "rho", "spacing", "observer_bandwidth", "lqr_q", "lqr_r",
            "column_spacing", "stagger",
        ):  # fmt: skip
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        if self.turn is not None:
            object.__setattr__(self, "turn", _number("turn", self.turn))
        if self.disturbance_observer is not None:
            bw = _number("disturbance_observer", self.disturbance_observer)
            object.__setattr__(self, "disturbance_observer", bw)
        if self.nodes is not None:
            lo, hi = NODES_RANGE
            k = self.nodes
            if isinstance(k, bool) or not isinstance(k, int) or not lo <= k <= hi:
                raise FlatswarmError(
                    f"scenario field 'nodes' must be an integer in [{lo}, {hi}], got {quote(k)}"
                )
        if not isinstance(self.torque, bool):
            raise FlatswarmError(
                f"scenario field 'torque' must be true or false, got {quote(self.torque)}"
            )
        self._check_time()
        if self.altitudes is not None:
            if not isinstance(self.altitudes, (tuple, list)):
                raise FlatswarmError(
                    "scenario field 'altitudes' must be a list of numbers, "
                    f"got {quote(self.altitudes)}"
                )
            if len(self.altitudes) != n:
                raise FlatswarmError(
                    f"scenario field 'altitudes' needs {quote(n)} values (one per vehicle), "
                    f"got {len(self.altitudes)}"
                )
            alts = tuple(_number("altitudes", a) for a in self.altitudes)
            object.__setattr__(self, "altitudes", alts)
        if not isinstance(self.ordering, str) or self.ordering not in ORDERINGS:
            raise FlatswarmError(
                f"scenario field 'ordering' must be one of {', '.join(ORDERINGS)}, "
                f"got {quote(self.ordering)}"
            )
        self._check_climbs()
        self._check_size()  # before anything of size N is built
        self._check_altitudes()

    def _fill_vehicle(self) -> CrossingVehicle:
        """The ``system``'s vehicle; its defaults filled in, the fields it does not read refused
        unless at their defaults."""
        vehicle = VEHICLES.get(self.system) if isinstance(self.system, str) else None
        if vehicle is None:
            raise FlatswarmError(
                f"scenario field 'system' must be one of {', '.join(VEHICLES)}, "
                f"got {quote(self.system)}"
            )
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in vehicle.defaults:
                if value is None:
                    object.__setattr__(self, f.name, vehicle.defaults[f.name])
            elif f.name in VEHICLE_FIELDS - vehicle.own and not _is_default(value, f.default):
                raise FlatswarmError(
                    f"scenario field '{f.name}' is not available with system "
                    f"{quote(vehicle.name)} (got {quote(value)})"
                )
        return vehicle

    @property
    def vehicle(self) -> CrossingVehicle:
        """The vehicle model of ``system`` (its bundle)."""
        return VEHICLES[self.system]

    def _check_climbs(self) -> None:
        cl = self.climbs
        if not isinstance(cl, (tuple, list)) or len(cl) > MAX_CLIMBS:
            raise FlatswarmError(
                f"scenario field 'climbs' must be a list of at most {MAX_CLIMBS} "
                f"[vehicle, rise, t_start, t_end], got {quote(cl)}"
            )
        out = []
        for c, item in enumerate(cl):
            if not isinstance(item, (tuple, list)) or len(item) != 4:
                raise FlatswarmError(
                    f"scenario field 'climbs' entry {c} must be [vehicle, rise, t_start, t_end], "
                    f"got {quote(item)}"
                )
            i, rise, t0, t1 = item
            if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < self.vehicles:
                raise FlatswarmError(
                    f"scenario field 'climbs' entry {c}: vehicle must be an index in "
                    f"0..{self.vehicles - 1}, got {quote(i)}"
                )
            rise, t0, t1 = (_number("altitudes", v) for v in (rise, t0, t1))
            if not 0.0 <= t0 < t1 <= self.duration:
                raise FlatswarmError(
                    f"scenario field 'climbs' entry {c}: need 0 <= t_start < t_end <= duration "
                    f"= {self.duration:g} s, got t_start = {t0:g}, t_end = {t1:g}"
                )
            out.append((i, rise, t0, t1))
        object.__setattr__(self, "climbs", tuple(out))

    def _check_time(self) -> None:
        T, dt = self.duration, self.dt
        if dt > T:
            raise FlatswarmError(
                f"scenario field 'dt' ({quote(dt)}) exceeds 'duration' ({quote(T)})"
            )
        steps, most = self.steps, self.vehicle.max_steps
        if steps > most:
            raise FlatswarmError(
                f"scenario fields 'duration' ({quote(T)}) and 'dt' ({quote(dt)}) give "
                f"{_count(steps)} steps, more than the limit of {most} "
                f"(estimate: {self.estimate()})"
            )
        if abs(steps * dt - T) > DIVIDE_RTOL * T:
            raise FlatswarmError(
                f"scenario field 'dt' ({quote(dt)}) must divide 'duration' ({quote(T)}) into whole "
                f"steps (duration/dt = {T / dt:.10g})"
            )
        if self.speed * T > MAX_TRAVEL:
            raise FlatswarmError(
                f"scenario fields 'speed' ({quote(self.speed)}) and 'duration' ({quote(T)}): "
                f"speed·duration = {self.speed * T:.3g} m exceeds {MAX_TRAVEL:g} m"
            )
        if self.measurement == "sensor" and self.observer_bandwidth * dt > 1.0:
            raise FlatswarmError(
                f"scenario field 'observer_bandwidth' ({quote(self.observer_bandwidth)}) must be "
                f"<= 1/dt = {1 / dt:.6g} with measurement = 'sensor' (explicit-Euler observer)"
            )
        bw = self.disturbance_observer
        if bw is not None and bw * dt > 1.0:
            raise FlatswarmError(
                f"scenario field 'disturbance_observer' ({quote(bw)}) must be <= 1/dt = "
                f"{1 / dt:.6g} (the sampled observer needs bandwidth·dt <= 1)"
            )

    def _check_size(self) -> None:
        most = self.vehicle.all_pairs_max
        if most is not None and self.reach() is None and self.vehicles > most:
            raise FlatswarmError(
                f"scenario field 'plant_reach' = \"all\" sums the {self.vehicle.label}' downwash "
                f"over all N² pairs, at most {most} vehicles (got {self.vehicles}); give a reach "
                f'{self.vehicle.reach_names} or "auto"'
            )
        est = self.estimate()
        if est.memory_bytes > MEMORY_BUDGET:
            raise FlatswarmError(
                f"scenario field 'vehicles' ({quote(self.vehicles)}) over {est.steps} steps needs "
                f"about {_gib(est.memory_bytes)}, more than the budget of {_gib(MEMORY_BUDGET)} "
                f"(estimate: {est}); use fewer 'vehicles' or fewer steps ('duration', 'dt')"
            )

    def _check_altitudes(self) -> None:
        C = min(self.columns, self.vehicles)  # a single vehicle has no neighbour in its layer
        if C > 1 and self.altitudes is None:
            if self.stagger * (C - 1) >= self.spacing:
                raise FlatswarmError(
                    f"scenario fields 'stagger' ({quote(self.stagger)}) and 'spacing' "
                    f"({quote(self.spacing)}): the columns of a layer span stagger·(C−1) = "
                    f"{self.stagger * (C - 1):.6g} m, which must stay below the layer spacing"
                )
            if self.column_spacing <= 0.3:
                raise FlatswarmError(
                    f"scenario field 'column_spacing' ({quote(self.column_spacing)}) must exceed "
                    "a vehicle's footprint (0.3 m) with several columns: vehicles of one layer "
                    "would meet"
                )
            return
        alts = self.altitude_list()
        field = "altitudes" if self.altitudes is not None else "spacing"
        for i in range(1, len(alts)):
            if alts[i] == alts[i - 1]:
                raise FlatswarmError(
                    f"scenario field '{field}': vehicles {i - 1} and {i} fly at the same altitude "
                    f"{alts[i]:g} m; downwash F_D is singular there (δy → 0)"
                )
            if alts[i] > alts[i - 1] and self.ordering == "index":
                raise FlatswarmError(
                    f"scenario field '{field}': vehicle {i} is above vehicle {i - 1}; index order "
                    "must be the altitude order (highest first) for the lower-triangular coupling "
                    "(or ordering = 'altitude')"
                )

    @property
    def layers(self) -> int:
        """L = ceil(N / C)."""
        return -(-self.vehicles // self.columns)

    def altitude_list(self) -> list[float]:
        """Reference altitude of each vehicle [m]."""
        if self.altitudes is not None:
            return list(self.altitudes)
        n, C, L = self.vehicles, self.columns, self.layers
        if C == 1:
            return [self.spacing * (n - i) for i in range(n)]
        return [self.spacing * (L - i // C) - self.stagger * (i % C) for i in range(n)]

    def reach(self) -> tuple[float, float] | None:
        """The plant's downwash reach (R_x, R_y) [m], or None for all pairs."""
        return resolve_reach(self.plant_reach, self.vehicles, self.vehicle.default_reach)

    @property
    def steps(self) -> int:
        """T/τ, a whole number by construction (rounded against floating point)."""
        return max(1, round(min(self.duration / self.dt, 1e30)))

    def estimate(self) -> Estimate:
        """Rough cost of simulating this scenario: steps, memory [bytes] and time [s].

        Memory: a working set of about 4 KiB per vehicle for the loop and its neighbour lists,
        plus the vehicle's ``pair_bytes``·N² (planar 64) where downwash is summed over all
        pairs; the series (states, inputs, references, two channels, 15·8 bytes per
        vehicle-step) are kept only while they fit
        ``SERIES_AUTO_BYTES``. Time: about 3 µs per vehicle-step plus 10 ns · N² per step for
        all pairs, an order of magnitude from the CPU benchmarks only (compilation not
        included). Cheap: nothing of size N is built, so it can refuse N = 10⁹ at once.
        """
        from ..simulation._simulator import SERIES_AUTO_BYTES

        try:
            n = float(self.vehicles)
        except OverflowError:
            n = math.inf
        k = self.steps
        pairs = n * n if self.reach() is None else 0.0
        series = k * 15 * 8 * n
        pair_bytes = self.vehicle.pair_bytes
        memory = 4096 * n + pair_bytes * pairs + (series if series <= SERIES_AUTO_BYTES else 0)
        seconds = k * (3e-6 * n + 1e-8 * pairs)
        return Estimate(steps=k, memory_bytes=memory, seconds=seconds)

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
        name, data = _read_toml(path)
        if "scenario" in data:
            table = data["scenario"]
            if not isinstance(table, dict):
                raise FlatswarmError(
                    f"scenario file {name}: 'scenario' must be a table, got {quote(table)}"
                )
            others = [k for k in data if k != "scenario"]
            twice = [k for k in others if k in table]
            if twice:
                raise FlatswarmError(
                    f"scenario file {name}: key {quote(twice[0])} is given twice, in the "
                    "[scenario] table and at the top level"
                )
            if others:
                raise FlatswarmError(
                    f"scenario file {name}: top-level key {quote(others[0])} beside a [scenario] "
                    "table; give all fields in the table or all at the top level"
                )
            data = dict(table)
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in {*data, *overrides} - known)
        if unknown:
            shown = ", ".join(
                _key(k) + (f" (now '{RENAMED[k]}')" if k in RENAMED else "") for k in unknown[:5]
            )
            more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
            raise FlatswarmError(
                f"scenario file {name}: unknown field(s) {shown}{more}; "
                f"known: {', '.join(sorted(known))}"
            )
        for key in ("cutoff", "altitudes", "plant_reach", "climbs"):
            if key in data and isinstance(data[key], list):
                data[key] = tuple(data[key])
        data.update(overrides)
        return cls(**data)


def _is_default(value: Any, default: Any) -> bool:
    """True if ``value`` is the field's default (a list as the tuple it stands for)."""
    if isinstance(value, list):
        value = tuple(value)
    try:
        # False == 0: only a bool stands for a bool's default, only a number for a number's
        return bool(value == default) and isinstance(value, bool) == isinstance(default, bool)
    except Exception:  # an array, say: not a default
        return False


def _key(k: str) -> str:
    """A TOML key for a message: bare if it is a short identifier, else quoted and escaped."""
    return k if k.isidentifier() and len(k) <= 40 else quote(k, 40)


def _read_toml(path: str | Path) -> tuple[str, dict[str, Any]]:
    """(quoted name, parsed table) of a scenario file; refuses anything but a small regular file
    before reading it, and turns every parser failure into a :class:`FlatswarmError`."""
    if not isinstance(path, (str, os.PathLike)):
        raise FlatswarmError(f"scenario file must be a path, got {quote(path)}")
    if os.fspath(path) in ("", b""):
        raise FlatswarmError("scenario file path is empty")
    p = Path(path)
    name = quote(str(p))
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise FlatswarmError(f"scenario file {name} does not exist") from None
    except (OSError, ValueError) as exc:
        raise FlatswarmError(f"scenario file {name} cannot be read: {_os_reason(exc)}") from None
    _check_regular(name, st)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
        with os.fdopen(fd, "rb") as fh:
            _check_regular(name, os.fstat(fh.fileno()))  # the file may have changed since stat
            raw = fh.read(MAX_SCENARIO_BYTES + 1)
    except (OSError, ValueError) as exc:
        raise FlatswarmError(f"scenario file {name} cannot be read: {_os_reason(exc)}") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise FlatswarmError(f"scenario file {name} is larger than {MAX_SCENARIO_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FlatswarmError(
            f"scenario file {name} is not UTF-8 text (byte {exc.start}: {clip(exc.reason, 60)})"
        ) from None
    try:
        data = tomllib.loads(text)
    except (RecursionError, MemoryError):
        raise FlatswarmError(
            f"scenario file {name} is not valid TOML: nested too deeply or too large to parse"
        ) from None
    except ValueError as exc:  # tomllib.TOMLDecodeError, or an integer too long for int()
        raise FlatswarmError(f"scenario file {name} is not valid TOML: {clip(str(exc))}") from None
    return name, data


def _check_regular(name: str, st: os.stat_result) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise FlatswarmError(f"scenario file {name} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device or special file"
        raise FlatswarmError(f"scenario file {name} is {kind}, not a regular file")
    if st.st_size > MAX_SCENARIO_BYTES:
        raise FlatswarmError(
            f"scenario file {name} has {st.st_size} bytes, more than the limit of "
            f"{MAX_SCENARIO_BYTES} (1 MiB)"
        )


def _os_reason(exc: BaseException) -> str:
    """The reason of an OS error without the file name (the caller quotes it, capped)."""
    if isinstance(exc, OSError) and exc.strerror:
        return clip(exc.strerror, 120)
    return clip(str(exc) or type(exc).__name__, 120)
