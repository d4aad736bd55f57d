"""The run's size, bounded before anything is allocated: its step count and its estimate."""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, NamedTuple

from .._errors import FlatswarmError
from ._fields import _count, _gib, quote
from ._vehicles import PLANAR

if TYPE_CHECKING:
    from ._scenario import Scenario

#: Most simulation steps (duration / dt) one planar scenario may ask for (each vehicle's
#: ``max_steps``).
MAX_STEPS = PLANAR.max_steps
#: The least memory budget [bytes] (8 GiB): a run may need the larger of this and
#: ``MEMORY_FRACTION`` of the machine's memory by :meth:`Scenario.estimate` (:func:`budget`).
MEMORY_BUDGET = 8 * 2**30
#: Share of the machine's physical memory a run may need by its estimate.
MEMORY_FRACTION = 0.8
#: Peak bytes per cell of the far field's zero-padded mesh: its kernel's FFT and the FFT
#: temporaries of one evaluation (measured: 40 at 10^5 vehicles on 2.8e7 padded cells).
FAR_BYTES_PER_PADDED_CELL = 48


def budget() -> float:
    """Most memory [bytes] a run may need by its estimate: ``MEMORY_FRACTION`` of this
    machine's physical memory, at least ``MEMORY_BUDGET`` (where the memory cannot be read)."""
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        phys = 0
    return max(float(MEMORY_BUDGET), MEMORY_FRACTION * float(phys))  # physical, not available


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
    memory += far_mesh_bytes(sc) if math.isfinite(n) else 0.0  # 10^400 vehicles: inf already
    seconds = k * (3e-6 * n + 1e-8 * pairs)
    return Estimate(steps=k, memory_bytes=memory, seconds=seconds)


def far_mesh_bytes(sc: Scenario) -> float:
    """The far field's mesh [bytes], where the plant has one, 0 otherwise: the mesh of the
    default options (``FarFieldOptions()``; ``simulate(far=...)`` may lay another) for the
    planar layout's extent over the run (``Scenario``'s layout): its width v·T plus the columns,
    its height the layers plus the stagger, or the explicit ``altitudes``, plus every climb's
    rise."""
    from ..systems._farfield import FarFieldOptions, mesh_plan
    from ._reach import far_field_on

    if not far_field_on(sc.plant_reach, sc.vehicles, sc.vehicle):
        return 0.0
    C, L = min(sc.columns, sc.vehicles), sc.layers
    width = sc.speed * sc.duration * (L > 1) + sc.column_spacing * (C - 1)
    height = sc.spacing * (L - 1) + sc.stagger * (C - 1)
    alts = sc.altitudes
    if isinstance(alts, tuple) and alts and all(isinstance(a, float) for a in alts):
        height = max(alts) - min(alts)  # (unchecked altitudes reach here from check_time's text)
    height += sum(abs(c[1]) for c in sc.climbs)  # a bound: each climb may widen it
    try:
        _, (Sx, Sy) = mesh_plan((width, height), FarFieldOptions())
    except (FlatswarmError, OverflowError, ValueError):
        # no mesh fits (the plant refuses the run when it is built, naming the limit), or a
        # layout of 1e307 m, whose per-vehicle term is past any budget already
        return 0.0
    return float(FAR_BYTES_PER_PADDED_CELL * Sx * Sy)


def check_size(sc: Scenario) -> None:
    """All pairs up to the vehicle's ``all_pairs_max`` only; the estimate within the budget."""
    most = sc.vehicle.all_pairs_max
    if most is not None and sc.reach() is None and sc.vehicles > most:
        raise FlatswarmError(
            f"scenario field 'plant_reach' = \"all\" sums the {sc.vehicle.label}' downwash "
            f"over all N² pairs, at most {most} vehicles (got {sc.vehicles}); give a reach "
            f'{sc.vehicle.reach_names} or "auto"'
        )
    est, most_bytes = sc.estimate(), budget()
    if est.memory_bytes > most_bytes:
        raise FlatswarmError(
            f"scenario field 'vehicles' ({quote(sc.vehicles)}) over {est.steps} steps needs "
            f"about {_gib(est.memory_bytes)}, more than the budget of {_gib(most_bytes)} "
            f"({MEMORY_FRACTION:.0%} of this machine's memory, at least {_gib(MEMORY_BUDGET)}) "
            f"(estimate: {est}); use fewer 'vehicles' or fewer steps ('duration', 'dt')"
        )
