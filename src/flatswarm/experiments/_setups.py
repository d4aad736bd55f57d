"""The library's scenarios as :class:`~flatswarm.Setup` factories.

``crossing_setup(system=..., **fields)`` is what ``--setup flatswarm.experiments:crossing_setup``
names, and what ``fly`` hands each vehicle's process for a scenario: the fields of
:class:`Scenario` (``system`` among them: "planar" or "quadrotor3d"), as JSON values. Neighbour
lists are sized along the reference once, when the Setup is made.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ..simulation._factory import load_setup
from ..simulation._setup import Setup, SetupSource
from ._scenario import ALL_PAIRS_MAX, Scenario
from ._simulation import (
    channels,
    controller,
    initial_state,
    plant_network,
    reference,
    size_capacities,
)

#: The factory reference of a scenario's Setup.
FACTORY = "flatswarm.experiments:crossing_setup"
#: The factory that adds a disturbance observer to another factory's Setup.
OBSERVED = "flatswarm.experiments:observed_setup"


def _tuples(v: Any) -> Any:
    """JSON lists back to the tuples a scenario's fields hold."""
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    return v


def scenario_of(system: str = "planar", **fields: Any) -> Scenario:
    """The scenario ``crossing_setup`` builds its Setup from."""
    return Scenario(system=system, **{k: _tuples(v) for k, v in fields.items()})


def scenario_setup(sc: Scenario) -> Setup:
    """The Setup of a crossing scenario of any vehicle, with its source attached (see module)."""
    caps = size_capacities(sc)
    plant = plant_network(sc, caps)
    chans = channels(sc, plant) if sc.vehicles <= ALL_PAIRS_MAX else None
    return Setup(
        plant, controller(sc, caps=caps), initial_state(sc, plant), reference(sc),
        t1=sc.steps * sc.dt, dt=sc.dt, channels=chans, tracked=sc.vehicle.tracked,
        source=SetupSource(FACTORY, sc.to_dict()), name=f"{sc.system} crossing, {sc.controller}",
    )  # fmt: skip


def crossing_setup(system: str = "planar", **fields: Any) -> Setup:
    """The crossing scenario's Setup from its fields (see module)."""
    return scenario_setup(scenario_of(system, **fields))


def observed_setup(
    setup: str, disturbance_observer: float, kwargs: dict[str, Any] | None = None
) -> Setup:
    """The Setup of the factory ``setup`` (called with ``kwargs``) with a
    :class:`~flatswarm.control.DisturbanceObserver` of bandwidth ``disturbance_observer`` [rad/s]
    added to its FlatnessController: what ``--setup F --disturbance-observer BW`` names, and what
    every process of a flight rebuilds."""
    from .._errors import FlatswarmError
    from ..control import DisturbanceObserver

    bw = disturbance_observer
    if isinstance(bw, bool) or not isinstance(bw, (int, float)):
        raise FlatswarmError(f"argument --disturbance-observer: must be a number, got {bw!r}")
    inner = load_setup(setup, **dict(kwargs or {}))
    ctl = flatness_controller(inner, "--disturbance-observer", "the observer is added to it")
    observer = DisturbanceObserver(float(bw))
    observer.check(ctl.model.r, observer.measured_orders(ctl.model.r, ctl.meas), inner.dt)
    source = SetupSource(OBSERVED, {"setup": setup, "disturbance_observer": float(bw),
                                    "kwargs": dict(kwargs or {})})  # fmt: skip
    return replace(inner, controller=replace(ctl, disturbance=observer), source=source,
                   name=f"{inner.name}, disturbance observer {float(bw):g} rad/s")  # fmt: skip


def flatness_controller(setup: Any, study: str, why: str) -> Any:
    """``setup.controller``, checked to be a FlatnessController, for a study that rebuilds or
    wraps it (``why``); a FlatswarmError naming the field otherwise."""
    from .._errors import FlatswarmError
    from ..control import FlatnessController

    if not isinstance(setup, Setup):
        raise FlatswarmError(
            f"{study}: setup must be a flatswarm Setup, got {type(setup).__name__}"
        )
    ctl = setup.controller
    if not isinstance(ctl, FlatnessController):
        raise FlatswarmError(
            f"{study}: Setup.controller must be a FlatnessController ({why}), got "
            f"{type(ctl).__name__} in setup {setup.name!r}"
        )
    return ctl
