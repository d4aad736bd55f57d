"""The run's size, bounded before anything is allocated: its step count and its estimate."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from .._errors import FlatswarmError
from ._fields import _count, _gib, quote
from ._vehicles import PLANAR

if TYPE_CHECKING:
    from ._scenario import Scenario

#: Most simulation steps (duration / dt) one planar scenario may ask for (each vehicle's
#: ``max_steps``).
MAX_STEPS = PLANAR.max_steps
#: Most memory [bytes] a run may need by :meth:`Scenario.estimate` (8 GiB).
MEMORY_BUDGET = 8 * 2**30


class Estimate(NamedTuple):
    """Rough cost of one ``simulate`` run (see :meth:`Scenario.estimate`)."""

    steps: int
    memory_bytes: float
    seconds: float

    def __str__(self) -> str:
        return f"{_count(self.steps)} steps, {_gib(self.memory_bytes)}, {self.seconds:.3g} s"


def steps(sc: Scenario) -> int:
    """T/τ, a whole number by construction (rounded against floating point)."""
    return max(1, round(min(sc.duration / sc.dt, 1e30)))


def estimate(sc: Scenario) -> Estimate:
    """:meth:`Scenario.estimate` (its docstring gives the model)."""
    from ..simulation._record import SERIES_AUTO_BYTES

    try:
        n = float(sc.vehicles)
    except OverflowError:
        n = math.inf
    k = sc.steps
    pairs = n * n if sc.reach() is None else 0.0
    series = k * 15 * 8 * n
    pair_bytes = sc.vehicle.pair_bytes
    memory = 4096 * n + pair_bytes * pairs + (series if series <= SERIES_AUTO_BYTES else 0)
    seconds = k * (3e-6 * n + 1e-8 * pairs)
    return Estimate(steps=k, memory_bytes=memory, seconds=seconds)


def check_size(sc: Scenario) -> None:
    """All pairs up to the vehicle's ``all_pairs_max`` only; the estimate within the budget."""
    most = sc.vehicle.all_pairs_max
    if most is not None and sc.reach() is None and sc.vehicles > most:
        raise FlatswarmError(
            f"scenario field 'plant_reach' = \"all\" sums the {sc.vehicle.label}' downwash "
            f"over all N² pairs, at most {most} vehicles (got {sc.vehicles}); give a reach "
            f'{sc.vehicle.reach_names} or "auto"'
        )
    est = sc.estimate()
    if est.memory_bytes > MEMORY_BUDGET:
        raise FlatswarmError(
            f"scenario field 'vehicles' ({quote(sc.vehicles)}) over {est.steps} steps needs "
            f"about {_gib(est.memory_bytes)}, more than the budget of {_gib(MEMORY_BUDGET)} "
            f"(estimate: {est}); use fewer 'vehicles' or fewer steps ('duration', 'dt')"
        )
