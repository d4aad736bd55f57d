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


def slice_params(P: Any, i: Any) -> Any:
    """Subsystem i's slice (or the slices at an index array) of parameters with a leading N
    axis; None stays None (a subsystem's own defaults then apply)."""
    if P is None:
        return None
    import jax

    return jax.tree_util.tree_map(lambda a: a[i], P)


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


def trace_shape(
    fn: Callable[..., Any],
    args: tuple[Any, ...],
    *,
    what: str,
    want: tuple[int, ...],
    fails: Callable[[str], str],
    wrong: Callable[[str], str],
    params: Any,
    network: bool = False,
) -> None:
    """Trace a user map abstractly (no compile) and raise one :class:`ShapeError` naming it.

    Args:
        fn: the map, called as ``fn(*args)`` under ``jax.eval_shape``.
        args: its arguments (``jax.ShapeDtypeStruct``s or arrays).
        what: the map in the message, e.g. ``"spring: pair(x_j, x_i, p_j, p_i)"``.
        want: the shape it must return.
        fails: the message when tracing raises, given ``"<Error>: <text>"``.
        wrong: the message when it returns another shape, given that shape.
        params: the parameters it was given (their keys are listed when one is missing).
        network: the parameters are the network's (the message then says how to pass them).
    """
    import jax

    try:
        out = jax.eval_shape(fn, *args)
    except KeyError as exc:
        p = params_or_empty(params)
        keys = sorted(p) if isinstance(p, dict) else type(p).__name__
        key = exc.args[0]
        if network:
            msg = (
                f"{what} reads params[{key!r}], which the network's parameters do not have "
                f"(keys: {keys}); pass Network(params=...) with one value per subsystem"
            )
        else:
            msg = f"{what} reads params[{key!r}], which the parameters do not have (keys: {keys})"
        raise ShapeError(msg) from None
    except (TypeError, ValueError, IndexError) as exc:
        text = " ".join(str(exc).split())[:200]
        raise ShapeError(fails(f"{type(exc).__name__}: {text}")) from None
    if getattr(out, "shape", None) != want:
        raise ShapeError(wrong(str(getattr(out, "shape", type(out).__name__))))
