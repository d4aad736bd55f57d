"""Which entries of a function's output are zero whatever its input: read off its jaxpr.

A pairwise coupling returns an (r, m) block per pair, most of it zero (downwash acts on one order,
along one axis). Summing only the entries that can be nonzero lets XLA fuse one value per pair
instead of r·m, which is what the plant's sums cost at scale. The reading is conservative: an
entry counts as zero only when every primitive on its way is known to keep it zero (constants,
broadcasts, stacks, slices, selects, sums and products of zeros), and anything else may be
nonzero.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.extend import core

__all__ = ["maybe_nonzero"]

_SAME = {"neg", "convert_element_type", "copy", "copy_p", "reduce_precision", "real", "sign"}
# Zero only where both operands are: a product with a zero is not zero when the other is inf or
# NaN, and no NaN may pass silently.
_ANY = {"add", "sub", "add_any", "max", "min", "mul", "div"}


def _read(env: dict[Any, np.ndarray], v: Any) -> np.ndarray:
    if isinstance(v, core.Literal):
        return np.asarray(np.asarray(v.val) != 0)
    return env[v]


def _eval(jaxpr: Any, ins: list[np.ndarray]) -> list[np.ndarray]:
    env: dict[Any, np.ndarray] = {}
    for v, m in zip(jaxpr.invars, ins, strict=True):
        env[v] = m
    for c in jaxpr.constvars:
        env[c] = np.ones(c.aval.shape, bool)
    for eq in jaxpr.eqns:
        args = [_read(env, v) for v in eq.invars]
        outs = _rule(eq, args)
        for v, m in zip(eq.outvars, outs, strict=True):
            env[v] = np.broadcast_to(m, v.aval.shape) if hasattr(v.aval, "shape") else m
    return [_read(env, v) for v in jaxpr.outvars]


def _rule(eq: Any, a: list[np.ndarray]) -> list[np.ndarray]:
    name, p = eq.primitive.name, eq.params
    shapes = [getattr(v.aval, "shape", ()) for v in eq.outvars]
    full = [np.ones(s, bool) for s in shapes]
    try:
        if name in ("pjit", "jit", "closed_call", "core_call"):
            inner = p.get("jaxpr") or p.get("call_jaxpr")
            inner = getattr(inner, "jaxpr", inner)
            return _eval(inner, a)
        if name in _SAME:
            return [a[0]]
        if name in _ANY:
            return [np.broadcast_to(a[0], shapes[0]) | np.broadcast_to(a[1], shapes[0])]
        if name == "integer_pow" and p["y"] > 0:
            return [a[0]]
        if name == "select_n":
            cases = [np.broadcast_to(c, shapes[0]) for c in a[1:]]
            return [np.logical_or.reduce(cases)]
        if name == "broadcast_in_dim":
            src = a[0].reshape([a[0].shape[p["broadcast_dimensions"].index(d)]
                                if d in p["broadcast_dimensions"] else 1
                                for d in range(len(shapes[0]))])  # fmt: skip
            return [np.broadcast_to(src, shapes[0])]
        if name in ("reshape", "squeeze", "expand_dims"):
            return [a[0].reshape(shapes[0])]
        if name == "stack":
            return [np.stack([np.broadcast_to(x, a[0].shape) for x in a], axis=p["axis"])]
        if name == "concatenate":
            return [np.concatenate(a, axis=p["dimension"])]
        if name == "transpose":
            return [np.transpose(a[0], p["permutation"])]
        if name == "slice":
            idx = tuple(slice(s, e, st) for s, e, st in zip(
                p["start_indices"], p["limit_indices"], p["strides"] or [1] * a[0].ndim,
                strict=True))  # fmt: skip
            return [a[0][idx]]
    except (KeyError, ValueError, IndexError, TypeError, AttributeError):
        pass  # an unexpected form: may be nonzero
    return full


def maybe_nonzero(fn: Callable[..., Any], *args: Any) -> np.ndarray:
    """Bool mask of ``fn(*args)``'s output (one array): False where it is zero for every input.

    ``args`` may be arrays or ``jax.ShapeDtypeStruct`` trees; only their shapes matter."""
    closed = jax.make_jaxpr(fn)(*args)
    leaves = [np.ones(getattr(v.aval, "shape", ()), bool) for v in closed.jaxpr.invars]
    (out,) = _eval(closed.jaxpr, leaves)
    return np.asarray(out, bool)
