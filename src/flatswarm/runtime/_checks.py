"""What a flight needs before anything starts: a Setup each process can rebuild and fly, and
the memory for its vehicle processes on this host."""

from __future__ import annotations

from .._errors import FlatswarmError
from ..control import FlatnessController
from ..simulation._setup import Setup

#: Most vehicles one world flies (the exact model's member sets cost it O(N³) per tick).
MAX_VEHICLES = 4096


#: Resident memory of one vehicle process (JAX, Zenoh and the compiled per-agent functions),
#: measured at 400–440 MiB peak in flight (N = 16 and 32); the launcher adds about 450 MiB.
VEHICLE_BYTES = 440 * 2**20
LAUNCHER_BYTES = 512 * 2**20


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [bytes], or None where there is none."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def kept_per_vehicle_tick(r: int, m: int) -> int:
    """Bytes per vehicle-tick that a flight keeps: the world's state (r·m), input (m) and error
    (1) as float64, and each vehicle's timings (three Python floats)."""
    return 8 * (r * m + m + 1) + 3 * 32


def check_memory(
    n: int, steps: int = 0, available: int | None = None, r: int = 4, m: int = 2,
    local: int | None = None,
) -> None:  # fmt: skip
    """Raise before anything starts if ``local`` vehicle processes (default n) and what a
    flight of n vehicles and ``steps`` ticks keeps would not fit in memory."""
    avail = available_memory() if available is None else available
    procs = n if local is None else local
    need = procs * VEHICLE_BYTES + LAUNCHER_BYTES + n * steps * kept_per_vehicle_tick(r, m)
    if avail is not None and need > 0.8 * avail:
        raise FlatswarmError(
            f"setup field 'vehicles': {procs} vehicle processes for {steps} ticks need about "
            f"{need / 2**30:.1f} GiB ({VEHICLE_BYTES // 2**20} MiB each), but "
            f"{avail / 2**30:.1f} GiB is available; fly fewer vehicles or ticks on this host, or "
            "use simulate"
        )


def check_setup(setup: Setup) -> None:
    """Raise unless a flight can run ``setup``: a Setup from a factory (each process rebuilds
    it), a :class:`FlatnessController` whose model is pairwise or uncoupled (a vehicle sums its
    own neighbours' effects), and at most ``MAX_VEHICLES`` vehicles."""
    if not isinstance(setup, Setup):
        raise FlatswarmError(
            f"fly needs a flatswarm Setup (fs.load_setup('file.py:NAME') or a scenario's "
            f"Setup), got {type(setup).__name__}"
        )
    if setup.source is None:
        raise FlatswarmError(
            "fly needs a Setup made by a factory, so that every vehicle's process can rebuild "
            "it: write a function that returns the Setup and load it with "
            "fs.load_setup('file.py:NAME') (or --setup file.py:NAME)"
        )
    ctl = setup.controller
    if not isinstance(ctl, FlatnessController):
        raise FlatswarmError(
            f"fly runs Algorithm 1 per vehicle: the Setup's controller must be a "
            f"FlatnessController, got {type(ctl).__name__}"
        )
    cpl = ctl.model.coupling
    if cpl is not None and not cpl.is_pairwise:
        raise FlatswarmError(
            f"fly: the controller's model '{cpl.name}' is a dense coupling; a vehicle needs a "
            "pairwise one (Coupling(pair=...)) to sum the effects of its own neighbours"
        )
    if setup.n > MAX_VEHICLES:
        raise FlatswarmError(
            f"setup field 'vehicles': one world flies at most {MAX_VEHICLES} vehicles, got "
            f"{setup.n}; use simulate for larger swarms"
        )
