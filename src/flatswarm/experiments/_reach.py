"""The plant's downwash reach: "all" pairs, "auto", or a truncated (R_x, R_y)."""

from __future__ import annotations

from typing import Any

from .._errors import FlatswarmError
from ._fields import _number, quote
from ._vehicles import PLANAR

#: Largest N whose plant sums downwash over all pairs by default (``plant_reach = "auto"``).
ALL_PAIRS_MAX = 256
#: Reach (R_x, R_y) [m] of the truncated plant downwash when ``plant_reach = "auto"`` and
#: N > ``ALL_PAIRS_MAX``: full force within (2.25, 4.25) m, tapered to zero at the reach; at most
#: 0.0093 N dropped per pair at hover (downwash_tail_bound). In the 2 m grid it keeps the next
#: columns and two layers above: the near field, not the 1/δy² far field (README).
DEFAULT_REACH = PLANAR.default_reach


def plant_reach_field(reach: Any, names: str) -> str | tuple[float, float]:
    """A scenario's ``plant_reach`` checked: "auto", "all", or two numbers (``names``, e.g.
    "[R_x, R_y]") above half a vehicle plus the taper (0.65 m) and the taper (0.5 m)."""
    if isinstance(reach, str) and reach in ("auto", "all"):
        return reach
    if isinstance(reach, (tuple, list)) and len(reach) == 2:
        a, b = (_number("plant_reach", v) for v in reach)
        if a <= 0.65 or b <= 0.5:
            raise FlatswarmError(
                f"scenario field 'plant_reach': {names} must exceed [0.65, 0.5] m (half a "
                f"vehicle plus the 0.5 m taper), got {quote(reach)}"
            )
        return (a, b)
    raise FlatswarmError(
        f'scenario field \'plant_reach\' must be "auto", "all" or two numbers {names}, '
        f"got {quote(reach)}"
    )


def resolve_reach(
    plant_reach: str | tuple[float, float], n: int, default: tuple[float, float]
) -> tuple[float, float] | None:
    """A checked ``plant_reach`` as a reach, or None for all pairs ("all", and "auto" up to
    ``ALL_PAIRS_MAX`` vehicles; "auto" above: ``default``)."""
    if plant_reach == "all" or (plant_reach == "auto" and n <= ALL_PAIRS_MAX):
        return None
    if plant_reach == "auto":
        return default
    assert isinstance(plant_reach, tuple)
    return (float(plant_reach[0]), float(plant_reach[1]))
