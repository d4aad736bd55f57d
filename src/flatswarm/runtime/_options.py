"""Typed options of a flight (``flatswarm fly``)."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError

ON_MISSING = ("hold", "drop")
#: Lockstep: the most seconds the world waits for a tick's inputs (a vehicle waits half).
TICK_TIMEOUT_S = 2.0
#: The start-up handshake's bound: STARTUP_BASE_S + STARTUP_PER_VEHICLE_S·N seconds (a vehicle's
#: process costs about 2.5 CPU-seconds to start; they share the machine's cores).
STARTUP_BASE_S = 120.0
STARTUP_PER_VEHICLE_S = 3.0
#: Seconds vehicles get to report after the last tick before they are killed.
SHUTDOWN_GRACE_S = 10.0
MIN_RATE_HZ = 0.1
MAX_RATE_HZ = 10_000.0
MAX_DELAY_MS = 60_000.0


def default_cache_dir() -> str:
    """JAX's persistent compilation cache for the runtime: $XDG_CACHE_HOME/flatswarm/jax."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "flatswarm" / "jax")


def _num(
    name: str, v: Any, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False
) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FlatswarmError(f"argument --{name}: must be a finite number, got {v!r}")
    if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        raise FlatswarmError(
            f"argument --{name}: must be in {left}{lo:g}, {hi:g}{right}, got {v!r}"
        )
    return float(v)


@dataclass(frozen=True)
class FlightOptions:
    """How a flight runs; the scenario says what flies.

    Attributes:
        rate: None (default) for lockstep: the world advances when every input of the tick has
            arrived (or ``tick_timeout`` passed), so results are exact and machine-independent.
            A number [Hz] runs in real time: each tick has 1/rate seconds, and inputs that miss
            it are counted as missed deadlines (the world holds the vehicle's last input).
        loss: probability in [0, 1) that a vehicle drops a received (z, v) message, decided by a
            hash of (seed, receiver, sender, tick): seeded, and independent of arrival order.
        delay_ms: every (z, v) message is held this long by its receiver before it counts as
            arrived.
        kills: (vehicle, simulated time [s]) pairs: the launcher SIGKILLs that process then.
        on_missing: "hold" (use the neighbour's last (z, v)) or "drop" (leave it out of Ψ^i's
            model for the tick) when a member's message is missing.
        seed: seed of the loss.
        listen: the launcher's Zenoh endpoint (default: a free port on 127.0.0.1).
        router: the launcher as a Zenoh router and vehicles as clients; None: above
            ``ROUTER_ABOVE`` vehicles.
        tick_timeout: lockstep bound [s] per tick (see ``TICK_TIMEOUT_S``).
        startup_timeout: bound [s] on the start-up handshake; None: ``STARTUP_BASE_S`` +
            ``STARTUP_PER_VEHICLE_S``·N.
        run_id: the run's key segment (default: random).
        cache_dir: JAX persistent compilation cache (default ``default_cache_dir()``).
        capacity: the most neighbours (itself excluded) a vehicle's model reads; None (default):
            sized along the reference.
    """

    rate: float | None = None
    loss: float = 0.0
    delay_ms: float = 0.0
    kills: tuple[tuple[int, float], ...] = ()
    on_missing: str = "hold"
    seed: int = 0
    listen: str | None = None
    router: bool | None = None
    tick_timeout: float = TICK_TIMEOUT_S
    startup_timeout: float | None = None
    run_id: str | None = None
    cache_dir: str | None = None
    capacity: int | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.rate is not None:
            object.__setattr__(self, "rate", _num("rate", self.rate, MIN_RATE_HZ, MAX_RATE_HZ))
        _num("loss", self.loss, 0.0, 1.0, hi_open=True)
        object.__setattr__(self, "delay_ms", _num("delay", self.delay_ms, 0.0, MAX_DELAY_MS))
        _num("tick-timeout", self.tick_timeout, 0.0, 3600.0, True)
        if self.startup_timeout is not None:
            _num("startup-timeout", self.startup_timeout, 0.0, 3600.0, True)
        if self.on_missing not in ON_MISSING:
            raise FlatswarmError(
                f"argument --on-missing: must be one of {', '.join(ON_MISSING)}, "
                f"got {self.on_missing!r}"
            )
        c = self.capacity
        if c is not None and (isinstance(c, bool) or not isinstance(c, int) or c < 0):
            raise FlatswarmError(f"argument --capacity: must be an integer >= 0, got {c!r}")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**32:
            raise FlatswarmError(f"argument --seed: must be an integer in [0, 2^32), got {s!r}")

    def startup_bound(self, n: int) -> float:
        """The start-up handshake's bound [s] for n vehicles."""
        if self.startup_timeout is not None:
            return float(self.startup_timeout)
        return STARTUP_BASE_S + STARTUP_PER_VEHICLE_S * n

    @property
    def tick_bound(self) -> float:
        """The most seconds one tick takes: the tick timeout, or one period in real time."""
        return self.tick_timeout if self.rate is None else max(self.tick_timeout, 1.0 / self.rate)

    @property
    def lockstep(self) -> bool:
        return self.rate is None

    def check_kills(self, n: int, duration: float, dt: float | None = None) -> None:
        """Raise unless every kill names a vehicle of the roster and a tick of the run (the
        last tick starts at duration − dt)."""
        seen = set()
        last = duration - (dt or 0.0)
        for i, t in self.kills:
            if not 0 <= i < n:
                raise FlatswarmError(f"argument --kill: vehicle {i} is not in 0..{n - 1}")
            if not (math.isfinite(t) and 0 <= t <= last + 1e-9):
                raise FlatswarmError(
                    f"argument --kill: time {t!r} of vehicle {i} must be in [0, {last:g}] s "
                    "(the start of the last tick)"
                )
            if i in seen:
                raise FlatswarmError(f"argument --kill: vehicle {i} is killed twice")
            seen.add(i)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("extra")
        d["kills"] = [list(k) for k in self.kills]
        return d


def parse_kill(text: str) -> tuple[int, float]:
    """``I@T``: vehicle I at simulated time T [s]."""
    head, sep, tail = text.partition("@")
    try:
        if not sep or len(text) > 40:
            raise ValueError
        i, t = int(head), float(tail)
    except ValueError:
        raise FlatswarmError(
            f"argument --kill: expected VEHICLE@SECONDS such as 2@1.5, got {text[:40]!r}"
        ) from None
    return i, t
