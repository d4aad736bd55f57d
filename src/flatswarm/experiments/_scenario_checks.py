"""The scenario's checks on construction: its vehicle's defaults filled in, then every field.

:func:`check_scenario` is the whole of ``Scenario.__post_init__``: it fills the fields whose default
depends on the vehicle (``system``), refuses the vehicle-specific fields a vehicle does not read
unless they keep their defaults, and checks each field, the time grid, the run's size (before
anything of size N is built) and the altitudes. A bad field raises :class:`FlatswarmError` naming
it; the values written back (numbers as floats, lists as tuples) go through ``object.__setattr__``,
as the frozen dataclass's own ``__post_init__`` would.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import TYPE_CHECKING, Any

from .._errors import FlatswarmError
from ..systems._downwash3d import NODES_RANGE
from ._fields import _count, _number, quote
from ._reach import plant_reach_field
from ._scenario_size import check_size
from ._vehicles import VEHICLES, CrossingVehicle

if TYPE_CHECKING:
    from ._scenario import Scenario

CONTROLLERS: tuple[str, ...] = ("exact", "approximate", "nominal")
MEASUREMENTS: tuple[str, ...] = ("model", "sensor")
ORDERINGS: tuple[str, ...] = ("index", "altitude")
#: Most climbs one scenario may list.
MAX_CLIMBS = 1000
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


def controller_field(controller: Any) -> None:
    """A scenario's ``controller`` checked: one of ``CONTROLLERS``."""
    if not isinstance(controller, str) or controller not in CONTROLLERS:
        raise FlatswarmError(
            f"scenario field 'controller' must be one of {', '.join(CONTROLLERS)}, "
            f"got {quote(controller)}"
        )


def check_scenario(sc: Scenario) -> None:
    """Every field of ``sc`` checked (and normalized in place); see the module."""
    vehicle = fill_vehicle(sc)
    n = sc.vehicles
    most = vehicle.max_vehicles or math.inf
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= most:
        allowed = ">= 1" if most == math.inf else f"in [1, {most}]"
        raise FlatswarmError(
            f"scenario field 'vehicles' must be an integer {allowed}, got {quote(n)}"
        )
    c = sc.columns
    if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= MAX_COLUMNS:
        raise FlatswarmError(
            f"scenario field 'columns' must be an integer in [1, {MAX_COLUMNS}], got {quote(c)}"
        )
    k = sc.capacity
    if k is not None and (
        isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_CAPACITY
    ):
        raise FlatswarmError(
            f"scenario field 'capacity' must be an integer in [1, {MAX_CAPACITY}] (or absent "
            f"for automatic), got {quote(k)}"
        )
    object.__setattr__(sc, "plant_reach", plant_reach_field(sc.plant_reach, vehicle.reach_names))
    controller_field(sc.controller)
    if not isinstance(sc.measurement, str) or sc.measurement not in MEASUREMENTS:
        raise FlatswarmError(
            f"scenario field 'measurement' must be one of {', '.join(MEASUREMENTS)}, "
            f"got {quote(sc.measurement)}"
        )
    if not isinstance(sc.cutoff, (tuple, list)) or len(sc.cutoff) != 2:
        raise FlatswarmError(f"scenario field 'cutoff' must be two numbers, got {quote(sc.cutoff)}")
    object.__setattr__(sc, "cutoff", tuple(_number("cutoff", c) for c in sc.cutoff))
    for name in (
        "speed", "duration", "dt", "rho", "spacing", "observer_bandwidth", "lqr_q", "lqr_r",
        "column_spacing", "stagger",
    ):  # fmt: skip
        object.__setattr__(sc, name, _number(name, getattr(sc, name)))
    if sc.turn is not None:
        object.__setattr__(sc, "turn", _number("turn", sc.turn))
    if sc.disturbance_observer is not None:
        bw = _number("disturbance_observer", sc.disturbance_observer)
        object.__setattr__(sc, "disturbance_observer", bw)
    if sc.nodes is not None:
        lo, hi = NODES_RANGE
        k = sc.nodes
        if isinstance(k, bool) or not isinstance(k, int) or not lo <= k <= hi:
            raise FlatswarmError(
                f"scenario field 'nodes' must be an integer in [{lo}, {hi}], got {quote(k)}"
            )
    if not isinstance(sc.torque, bool):
        raise FlatswarmError(
            f"scenario field 'torque' must be true or false, got {quote(sc.torque)}"
        )
    check_time(sc)
    if sc.altitudes is not None:
        if not isinstance(sc.altitudes, (tuple, list)):
            raise FlatswarmError(
                f"scenario field 'altitudes' must be a list of numbers, got {quote(sc.altitudes)}"
            )
        if len(sc.altitudes) != n:
            raise FlatswarmError(
                f"scenario field 'altitudes' needs {quote(n)} values (one per vehicle), "
                f"got {len(sc.altitudes)}"
            )
        alts = tuple(_number("altitudes", a) for a in sc.altitudes)
        object.__setattr__(sc, "altitudes", alts)
    if not isinstance(sc.ordering, str) or sc.ordering not in ORDERINGS:
        raise FlatswarmError(
            f"scenario field 'ordering' must be one of {', '.join(ORDERINGS)}, "
            f"got {quote(sc.ordering)}"
        )
    check_climbs(sc)
    check_size(sc)  # before anything of size N is built
    check_altitudes(sc)


def fill_vehicle(sc: Scenario) -> CrossingVehicle:
    """The ``system``'s vehicle; its defaults filled in, the fields it does not read refused
    unless at their defaults."""
    vehicle = VEHICLES.get(sc.system) if isinstance(sc.system, str) else None
    if vehicle is None:
        raise FlatswarmError(
            f"scenario field 'system' must be one of {', '.join(VEHICLES)}, got {quote(sc.system)}"
        )
    for f in fields(sc):
        value = getattr(sc, f.name)
        if f.name in vehicle.defaults:
            if value is None:
                object.__setattr__(sc, f.name, vehicle.defaults[f.name])
        elif f.name in VEHICLE_FIELDS - vehicle.own and not _is_default(value, f.default):
            raise FlatswarmError(
                f"scenario field '{f.name}' is not available with system "
                f"{quote(vehicle.name)} (got {quote(value)})"
            )
    return vehicle


def check_climbs(sc: Scenario) -> None:
    """``climbs`` as a tuple of (vehicle, rise, t_start, t_end), each inside the run."""
    cl = sc.climbs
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
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < sc.vehicles:
            raise FlatswarmError(
                f"scenario field 'climbs' entry {c}: vehicle must be an index in "
                f"0..{sc.vehicles - 1}, got {quote(i)}"
            )
        rise, t0, t1 = (_number("altitudes", v) for v in (rise, t0, t1))
        if not 0.0 <= t0 < t1 <= sc.duration:
            raise FlatswarmError(
                f"scenario field 'climbs' entry {c}: need 0 <= t_start < t_end <= duration "
                f"= {sc.duration:g} s, got t_start = {t0:g}, t_end = {t1:g}"
            )
        out.append((i, rise, t0, t1))
    object.__setattr__(sc, "climbs", tuple(out))


def check_time(sc: Scenario) -> None:
    """The time grid: whole steps within the vehicle's limit, the travel and the observers."""
    T, dt = sc.duration, sc.dt
    if dt > T:
        raise FlatswarmError(f"scenario field 'dt' ({quote(dt)}) exceeds 'duration' ({quote(T)})")
    steps, most = sc.steps, sc.vehicle.max_steps
    if steps > most:
        raise FlatswarmError(
            f"scenario fields 'duration' ({quote(T)}) and 'dt' ({quote(dt)}) give "
            f"{_count(steps)} steps, more than the limit of {most} "
            f"(estimate: {sc.estimate()})"
        )
    if abs(steps * dt - T) > DIVIDE_RTOL * T:
        raise FlatswarmError(
            f"scenario field 'dt' ({quote(dt)}) must divide 'duration' ({quote(T)}) into whole "
            f"steps (duration/dt = {T / dt:.10g})"
        )
    if sc.speed * T > MAX_TRAVEL:
        raise FlatswarmError(
            f"scenario fields 'speed' ({quote(sc.speed)}) and 'duration' ({quote(T)}): "
            f"speed·duration = {sc.speed * T:.3g} m exceeds {MAX_TRAVEL:g} m"
        )
    if sc.measurement == "sensor" and sc.observer_bandwidth * dt > 1.0:
        raise FlatswarmError(
            f"scenario field 'observer_bandwidth' ({quote(sc.observer_bandwidth)}) must be "
            f"<= 1/dt = {1 / dt:.6g} with measurement = 'sensor' (explicit-Euler observer)"
        )
    bw = sc.disturbance_observer
    if bw is not None and bw * dt > 1.0:
        raise FlatswarmError(
            f"scenario field 'disturbance_observer' ({quote(bw)}) must be <= 1/dt = "
            f"{1 / dt:.6g} (the sampled observer needs bandwidth·dt <= 1)"
        )


def check_altitudes(sc: Scenario) -> None:
    """Distinct altitudes, in index order unless ``ordering = "altitude"``; columns apart."""
    C = min(sc.columns, sc.vehicles)  # a single vehicle has no neighbour in its layer
    if C > 1 and sc.altitudes is None:
        if sc.stagger * (C - 1) >= sc.spacing:
            raise FlatswarmError(
                f"scenario fields 'stagger' ({quote(sc.stagger)}) and 'spacing' "
                f"({quote(sc.spacing)}): the columns of a layer span stagger·(C−1) = "
                f"{sc.stagger * (C - 1):.6g} m, which must stay below the layer spacing"
            )
        if sc.column_spacing <= 0.3:
            raise FlatswarmError(
                f"scenario field 'column_spacing' ({quote(sc.column_spacing)}) must exceed "
                "a vehicle's footprint (0.3 m) with several columns: vehicles of one layer "
                "would meet"
            )
        return
    alts = sc.altitude_list()
    field = "altitudes" if sc.altitudes is not None else "spacing"
    for i in range(1, len(alts)):
        if alts[i] == alts[i - 1]:
            raise FlatswarmError(
                f"scenario field '{field}': vehicles {i - 1} and {i} fly at the same altitude "
                f"{alts[i]:g} m; downwash F_D is singular there (δy → 0)"
            )
        if alts[i] > alts[i - 1] and sc.ordering == "index":
            raise FlatswarmError(
                f"scenario field '{field}': vehicle {i} is above vehicle {i - 1}; index order "
                "must be the altitude order (highest first) for the lower-triangular coupling "
                "(or ordering = 'altitude')"
            )


def _is_default(value: Any, default: Any) -> bool:
    """True if ``value`` is the field's default (a list as the tuple it stands for)."""
    if isinstance(value, list):
        value = tuple(value)
    try:
        # False == 0: only a bool stands for a bool's default, only a number for a number's
        return bool(value == default) and isinstance(value, bool) == isinstance(default, bool)
    except Exception:  # an array, say: not a default
        return False
