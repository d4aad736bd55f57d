"""The library's scenarios as :class:`~flatswarm.Setup` factories.

``crossing_setup(system=..., **fields)`` is what ``--setup flatswarm.experiments:crossing_setup``
names, and what ``fly`` hands each vehicle's process for a scenario: the fields of
:class:`Scenario` (``system="planar"``) or :class:`Scenario3D` (``system="quadrotor3d"``), as JSON
values. Neighbour lists are sized along the reference once, when the Setup is made.
"""

from __future__ import annotations

from typing import Any

from .._errors import FlatswarmError
from .._setup import Setup, SetupSource
from ._crossing3d import (
    Scenario3D,
    channels3d,
    controller3d,
    initial_state3d,
    plant_network3d,
    reference3d,
    size_capacities3d,
)
from ._scenario import ALL_PAIRS_MAX, Scenario
from ._simulation import (
    Capacities,
    channels,
    controller,
    initial_state,
    plant_network,
    reference,
    size_capacities,
)

#: The factory reference of a scenario's Setup.
FACTORY = "flatswarm.experiments:crossing_setup"
#: ``system`` values, by scenario type.
SYSTEMS = {"planar": Scenario, "quadrotor3d": Scenario3D}


def _tuples(v: Any) -> Any:
    """JSON lists back to the tuples a scenario's fields hold."""
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    return v


def scenario_of(system: str = "planar", **fields: Any) -> Scenario | Scenario3D:
    """The scenario ``crossing_setup`` builds its Setup from."""
    cls = SYSTEMS.get(system)
    if cls is None:
        raise FlatswarmError(
            f"setup field 'system': expected one of {', '.join(SYSTEMS)}, got {system!r}"
        )
    return cls(**{k: _tuples(v) for k, v in fields.items()})


def scenario_setup(sc: Scenario | Scenario3D) -> Setup:
    """The Setup of a planar or 3D crossing scenario, with its source attached (see module)."""
    small = sc.vehicles <= ALL_PAIRS_MAX
    if isinstance(sc, Scenario3D):
        caps = size_capacities3d(sc) if sc.reach() is not None or not small else Capacities()
        plant = plant_network3d(sc, caps)
        ctl = controller3d(sc, caps)
        x0, ref = initial_state3d(sc, plant), reference3d(sc)
        chans = channels3d(plant) if small else None
        tracked: tuple[int, ...] | None = (0, 1, 2)
        system = "quadrotor3d"
    else:
        caps = size_capacities(sc)
        plant = plant_network(sc, caps)
        ctl = controller(sc, caps=caps)
        x0, ref = initial_state(sc, plant), reference(sc)
        chans = channels(sc, plant) if small else None
        tracked = None
        system = "planar"
    return Setup(
        plant, ctl, x0, ref, t1=sc.steps * sc.dt, dt=sc.dt, channels=chans, tracked=tracked,
        source=SetupSource(FACTORY, {"system": system, **sc.to_dict()}),
        name=f"{system} crossing, {sc.controller}",
    )  # fmt: skip


def crossing_setup(system: str = "planar", **fields: Any) -> Setup:
    """The crossing scenario's Setup from its fields (see module)."""
    return scenario_setup(scenario_of(system, **fields))
