"""The one parameter convention: every user map takes its parameters as the last positional
argument, always (as diffrax passes ``args`` and python-control ``params``).

A subsystem or coupling without parameters gets the empty pytree ``{}``. Maps are never inspected
to decide how to call them; their signature is only checked, once, at construction, so that a map
written for another convention is named there rather than at trace time.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from .._errors import ShapeError

#: What a map with no parameters receives.
NO_PARAMS: dict[str, Any] = {}


def params_or_empty(p: Any) -> Any:
    """The pytree a user map receives: ``p``, or ``{}`` when there are none."""
    return NO_PARAMS if p is None else p


def check_signature(fn: Callable[..., Any], n_args: int, what: str, form: str) -> None:
    """Raise one :class:`ShapeError` naming ``what`` if ``fn`` cannot take ``n_args`` positionals.

    Args:
        fn: the user's map.
        n_args: positional arguments it is called with, the parameters last.
        what: the map's name in the message, e.g. ``"quad: dynamics[1] (f̄_2)"``.
        form: the expected call, e.g. ``"f_2(x_1, x_2, x_3, p)"``.
    """
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # a builtin or C callable: nothing to read, it is traced later
        return
    try:
        sig.bind(*range(n_args))
    except TypeError:
        raise ShapeError(
            f"{what} must take {n_args} positional arguments, {form} (the parameters come last, "
            f"always; {{}} when there are none), but its signature is {sig}"
        ) from None
