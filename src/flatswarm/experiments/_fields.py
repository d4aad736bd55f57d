"""The scenario's field checks and message text: ranges, quoting, numbers.

Every value quoted in a message is escaped and capped (:func:`quote`), so a message is always one
short line; every number has a finite range (``_RANGES``).
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

from .._errors import FlatswarmError

#: Longest quoted value in a message [characters], ellipsis included.
QUOTE_LIMIT = 80
#: Bounds of the LQR weights q, r: outside them ``control.lqr`` fails or loses all precision.
LQR_WEIGHT_RANGE = (1e-8, 1e8)
#: Densest medium [kg/m³] (denser than any liquid at room conditions; water is 1000).
MAX_RHO = 2e4
# (low, high, low end open): every number has a finite range.
_RANGES: dict[str, tuple[float, float, bool]] = {
    "cutoff": (0.0, 1e3, True),  # m
    "speed": (0.0, 100.0, False),  # m/s
    "duration": (0.0, math.inf, True),  # s; bounded through the step count
    "dt": (1e-6, 1.0, False),  # s
    "rho": (0.0, MAX_RHO, False),  # kg/m³
    "spacing": (0.0, 1e3, False),  # m
    "column_spacing": (0.0, 1e3, False),  # m
    "stagger": (0.0, 1e3, False),  # m
    "plant_reach": (0.0, 1e4, True),  # m
    "altitudes": (-1e4, 1e4, False),  # m
    "observer_bandwidth": (0.0, 1e6, True),  # rad/s; also ≤ 1/dt with the sensor measurement
    "disturbance_observer": (0.0, 1e6, True),  # rad/s; also ≤ 1/dt
    "lqr_q": (*LQR_WEIGHT_RANGE, False),
    "lqr_r": (*LQR_WEIGHT_RANGE, False),
    "turn": (-360.0, 360.0, False),  # deg
}

_REPR = reprlib.Repr()
_REPR.maxstring = QUOTE_LIMIT
_REPR.maxother = QUOTE_LIMIT
_REPR.maxlong = 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxlevel = 3


def quote(value: Any, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)`` escaped onto one line and capped at ``limit`` characters ("..." marks a cut).

    Never raises: an int too long for ``str`` or an object whose ``repr`` fails is named by type.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        s = f"<int of {value.bit_length()} bits>"
    else:
        try:
            s = _REPR.repr(value)
        except Exception:
            s = f"<{type(value).__name__}>"
    s = "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)
    if len(s) <= limit:
        return s
    half = max(0, limit - 3) // 2
    return s[:half] + "..." + s[len(s) - half :]


def clip(text: str, limit: int = 300) -> str:
    """Free text (an OS or parser message) escaped onto one line and capped at ``limit``."""
    text = text[: 2 * limit]
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _range_text(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{']' if math.isfinite(hi) else ')'}"


def _number(name: str, v: Any) -> float:
    """``v`` as a finite float inside the field's range, else a :class:`FlatswarmError`."""
    lo, hi, lo_open = _RANGES[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FlatswarmError(f"scenario field '{name}' must be a number, got {quote(v)}")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf if v > 0 else -math.inf
    if not math.isfinite(x):
        raise FlatswarmError(f"scenario field '{name}' must be finite, got {quote(v)}")
    allowed = f"(allowed: {_range_text(lo, hi, lo_open)})"
    if lo_open and x <= lo:
        raise FlatswarmError(f"scenario field '{name}' must be > {lo:g} {allowed}, got {quote(v)}")
    if not lo_open and x < lo:
        raise FlatswarmError(f"scenario field '{name}' must be >= {lo:g} {allowed}, got {quote(v)}")
    if x > hi:
        raise FlatswarmError(f"scenario field '{name}' must be <= {hi:g} {allowed}, got {quote(v)}")
    return x


def _count(k: int) -> str:
    return str(k) if k < 10**9 else f"{k:.3g}"


def _gib(nbytes: float) -> str:
    return f"{nbytes / 2**30:.3g} GiB"
