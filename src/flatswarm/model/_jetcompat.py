"""Which JAX primitives survive Taylor-mode AD (``jax.experimental.jet``), and a probe that says so.

flatswarm differentiates user maps (f̄_k, h_k, Δ) with ``jet``. ``jet`` only knows the primitives in
``jax.experimental.jet.jet_rules``; any other one fails deep inside JAX with a bare
``KeyError: cond``, and a few rules that exist break on some inputs (``min`` with operands of
different shapes, every ``jax.custom_jvp`` function). :func:`probe` turns such a failure into one
line that names the map, the primitive and a replacement that ``tests/test_jetcompat.py`` checks
against nested ``jax.jvp``. Everything here was measured with JAX 0.10.2 on float64 inputs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import jet as _jet
from jax.extend import core as _core

from .._errors import StructureError

__all__ = ["KNOWN_PRIMITIVES", "WORKS", "find_unsupported", "probe"]

#: Primitives (named as in a jaxpr) measured to fail under ``jet``, mapped to a tested replacement.
KNOWN_PRIMITIVES: dict[str, str] = {
    "scan": "lax.scan and lax.fori_loop (which lowers to scan) have no jet rule: unroll the loop "
    "with a Python for over a static range",
    "while": "lax.while_loop has no jet rule once its carry or predicate depends on the input: use "
    "a Python for loop with a static trip count",
    "cond": "lax.cond/lax.switch have no jet rule, even with a constant predicate: evaluate both "
    "branches and pick with jnp.where(pred, a, b) (keep both branches finite)",
    "sort": "jnp.sort/argsort/median have no jet rule: sort by a constant permutation, "
    "x[jnp.argsort(jax.lax.stop_gradient(x))]",
    "argmax": "jnp.argmax has no jet rule: apply it to jax.lax.stop_gradient(x) (an index has no "
    "derivative)",
    "argmin": "jnp.argmin has no jet rule: apply it to jax.lax.stop_gradient(x) (an index has no "
    "derivative)",
    "min": "jnp.minimum/jnp.clip fail under jet when the operands' shapes differ (e.g. a scalar "
    "bound): use jnp.where(a < b, a, b), or broadcast first, jnp.minimum(a, jnp.full_like(a, b)); "
    "jnp.maximum is fine",
    "clamp": "lax.clamp fails under jet with scalar bounds: use jnp.where, or "
    "jnp.clip(x, jnp.full_like(x, lo), jnp.full_like(x, hi))",
    "scatter": ".at[].set has no jet rule: use a mask, jnp.where(jnp.arange(n) == i, v, x), or "
    "x.at[i].add(v - x[i])",
    "scatter-mul": ".at[].multiply/.divide have no jet rule: use "
    "jnp.where(jnp.arange(n) == i, x * c, x)",
    "scatter-min": ".at[].min has no jet rule: use "
    "jnp.where(jnp.arange(n) == i, jnp.where(v < x, v, x), x)",
    "scatter-max": ".at[].max has no jet rule: use "
    "jnp.where(jnp.arange(n) == i, jnp.maximum(x, v), x)",
    "reduce_prod": "jnp.prod has no jet rule: take the last entry of jnp.cumprod along the axis",
    "custom_jvp_call": "jax.custom_jvp functions break jet (UnexpectedTracerError), among them "
    "jax.nn.relu, jax.nn.softplus, jnp.logaddexp, jnp.sinc and jnp.linalg.det for n >= 4: write "
    "them out, e.g. relu = jnp.maximum(x, 0.0), softplus = jnp.maximum(x, 0.0) + "
    "jnp.log1p(jnp.exp(-jnp.abs(x))), sinc = jnp.sin(pi*x)/(pi*x) for x != 0, det = product of "
    "the pivots of a Gaussian elimination unrolled in Python",
    "custom_vjp_call": "jax.custom_vjp functions break jet (UnexpectedTracerError): call the plain "
    "function instead",
    "custom_linear_solve": "jnp.linalg.solve/inv have no jet rule: for n <= 3 use Cramer's rule "
    "with jnp.linalg.det, otherwise Gaussian elimination unrolled in Python",
    "lu": "LU factorisation (jax.scipy.linalg.lu_factor) has no jet rule: unroll Gaussian "
    "elimination in Python",
    "triangular_solve": "solve_triangular has no jet rule: unroll forward/back substitution in "
    "Python",
    "cholesky": "jnp.linalg.cholesky has no jet rule: unroll the Cholesky-Banachiewicz recurrence "
    "in Python (sqrt, products, divisions)",
    "eigh": "jnp.linalg.eigh has no jet rule: for 2x2 use the closed form "
    "(a + d)/2 ± sqrt(((a - d)/2)**2 + b**2)",
    "svd": "jnp.linalg.svd (and the matrix 2-norm) has no jet rule: singular values are the square "
    "roots of the eigenvalues of AᵀA, in closed form for 2x2",
    "qr": "jnp.linalg.qr has no jet rule: unroll Gram-Schmidt in Python",
    "asin": "jnp.arcsin has no jet rule: use jnp.arctan2(x, jnp.sqrt(1 - x**2))",
    "acos": "jnp.arccos has no jet rule: use jnp.arctan2(jnp.sqrt(1 - x**2), x)",
    "atan": "jnp.arctan has no jet rule: use jnp.arctan2(x, 1.0)",
    "tan": "jnp.tan has no jet rule: use jnp.sin(x) / jnp.cos(x)",
    "cbrt": "jnp.cbrt has no jet rule: use jnp.sign(x) * jnp.abs(x) ** (1 / 3) for x != 0",
    "remat2": "jax.checkpoint/jax.remat have no jet rule: leave them out of the map",
    "lgamma": "gammaln/lgamma have no jet rule and no tested replacement: keep them out of the map",
}

#: jax.numpy-level operations verified to give correct derivatives under ``jet`` (for the docs).
WORKS: tuple[str, ...] = (
    "+ - * / and ** with an integer or float exponent",
    "jnp.exp, jnp.log, jnp.log1p, jnp.expm1, jnp.sqrt",
    "jnp.sin, jnp.cos, jnp.tanh, jnp.sinh, jnp.arctan2, jnp.hypot",
    "jax.scipy.special.erf, jax.scipy.special.erfinv, jax.nn.sigmoid",
    "jax.scipy.special.logsumexp",
    "jnp.abs, jnp.sign, jnp.round, jnp.floor, jnp.mod",
    "jnp.maximum (also with a scalar), jnp.max, jnp.min",
    "jnp.minimum with operands of one shape",
    "jnp.clip with bounds of the input's shape",
    "jnp.where, lax.select_n, tril/triu masks",
    "jnp.isfinite, jnp.nan_to_num",
    "jax.lax.stop_gradient",
    "jnp.dot, @, jnp.einsum, jnp.outer, jnp.cross, jnp.trace",
    "jnp.linalg.norm of a vector",
    "jnp.linalg.det of a 2x2 or 3x3 matrix",
    "jnp.cumsum, jnp.cumprod, lax.cummax",
    "indexing, jnp.take, lax.dynamic_slice, lax.dynamic_update_slice",
    "x.at[].add, jax.ops.segment_sum",
    "jnp.concatenate, jnp.stack",
    "jax.vmap, jax.jit",
    "lax.cond under jax.vmap with a batched predicate (it becomes select_n)",
    "lax.while_loop whose operands do not depend on the input",
)

_JIT = frozenset({"jit", "pjit"})


def _inner(param: Any) -> _core.Jaxpr:
    """The open jaxpr of a ``Jaxpr`` or ``ClosedJaxpr`` parameter."""
    return param.jaxpr if isinstance(param, _core.ClosedJaxpr) else param


def _breaks(eqn: _core.JaxprEqn) -> bool:
    """Whether an existing jet rule fails on this equation (``min``/``clamp`` need one shape)."""
    if eqn.primitive.name in ("min", "clamp"):
        return len({tuple(getattr(a.aval, "shape", ())) for a in eqn.invars}) > 1
    return False


def _walk(jaxpr: _core.Jaxpr, tainted_in: Sequence[bool], found: list[str]) -> list[bool]:
    """Collect unsupported primitives; return which outputs carry a nonzero series.

    jet only applies a primitive's rule when some input carries a series ("tainted"); an equation
    on constants, or on the output of ``stop_gradient``, is evaluated as is. A ``jit`` rule passes
    zero series into its body and out of it as arrays, so both count as tainted. Comparisons and
    other zero-derivative rules also count as tainted: jax.numpy wraps them in jits, whose outputs
    carry series again (``lax.cond(x[0] > 0, ...)`` fails).
    """
    tainted = {v for v, t in zip(jaxpr.invars, tainted_in, strict=True) if t}

    def is_tainted(a: Any) -> bool:
        return not isinstance(a, _core.Literal) and a in tainted

    for eqn in jaxpr.eqns:
        t_in = [is_tainted(a) for a in eqn.invars]
        if not any(t_in):
            continue
        prim, name = eqn.primitive, eqn.primitive.name
        t_out: Sequence[bool] = [True] * len(eqn.outvars)
        if name in _JIT and "jaxpr" in eqn.params:
            inner = _inner(eqn.params["jaxpr"])
            _walk(inner, [True] * len(inner.invars), found)
        elif prim.call_primitive and "call_jaxpr" in eqn.params:
            t_out = _walk(_inner(eqn.params["call_jaxpr"]), t_in, found)
        elif prim not in _jet.jet_rules or _breaks(eqn):
            found.append(name)
        elif name == "stop_gradient":
            t_out = [False] * len(eqn.outvars)
        tainted.update(v for v, t in zip(eqn.outvars, t_out, strict=True) if t)
    return [is_tainted(v) for v in jaxpr.outvars]


def find_unsupported(fn: Callable[..., Any], *args: Any) -> list[str]:
    """Primitives of ``fn`` that ``jet`` cannot propagate when every input carries a series.

    Traces ``jax.make_jaxpr(fn)(*args)`` and walks it, sub-jaxprs of ``jit`` and call primitives
    included. A primitive is reported when it has no rule in ``jax.experimental.jet.jet_rules``
    (``cond``, ``custom_jvp_call``, ...) or when its rule is known to break on the operands' shapes
    (``min``, ``clamp``), and only when a series reaches it.

    Args:
        fn: The map, as passed to ``jet``.
        *args: Example arguments (arrays).

    Returns:
        Primitive names in order of first appearance, without repeats.
    """
    closed = jax.make_jaxpr(fn)(*args)
    found: list[str] = []
    _walk(closed.jaxpr, [True] * len(closed.jaxpr.invars), found)
    return list(dict.fromkeys(found))


def _series(a: jax.Array, terms: int) -> list[jax.Array]:
    """A deterministic, nonzero derivative series for ``a`` (zeros for integer inputs)."""
    if not jnp.issubdtype(a.dtype, jnp.inexact):
        return [jnp.zeros_like(a) for _ in range(terms)]
    return [jnp.full_like(a, 1.0 / (k + 1)) for k in range(terms)]


def _culprit(exc: BaseException | None, found: Sequence[str]) -> str | None:
    """The primitive to blame: the missing rule's key, else the first static finding."""
    if isinstance(exc, KeyError) and exc.args:
        key = exc.args[0]
        name = getattr(key, "name", None)
        if isinstance(name, str):
            return name
    for name in found:
        if name in KNOWN_PRIMITIVES:
            return name
    return found[0] if found else None


def probe(fn: Callable[..., Any], args: Sequence[Any], *, label: str, terms: int = 3) -> None:
    """Push a derivative series through ``fn`` with ``jet`` and fail clearly if it cannot be done.

    ``jet`` is only traced (``jax.make_jaxpr``): its failures are structural and happen while
    tracing, so nothing is compiled or run. Finiteness of the result is left to the caller: only
    structural failures are reported.

    Args:
        fn: The map, called as ``fn(*args)``.
        args: Example arguments (floating arrays); each gets a series of ``terms`` terms.
        label: Names the map in the message, e.g. "f̄_2 of subsystem 'planar_quadrotor' (order k=2)".
        terms: Length of the derivative series.

    Raises:
        StructureError: One line naming ``label``, the primitive, a replacement and the original
            error, if ``jet`` raises or :func:`find_unsupported` reports something.
    """
    primals = tuple(jnp.asarray(a) for a in args)
    series = tuple(_series(a, terms) for a in primals)
    error: Exception | None = None
    try:  # jet fails while tracing, so tracing is enough: nothing is compiled or run
        jax.make_jaxpr(lambda *p: _jet.jet(fn, p, series))(*primals)
    except Exception as exc:
        error = exc
    try:
        found = find_unsupported(fn, *primals)
    except Exception:
        found = []
    if error is None and not found:
        return
    prim = _culprit(error, found)
    if prim is None:
        what = (
            "the primitive could not be identified (primitives without a working jet rule found: "
            f"{', '.join(found) or 'none'})"
        )
    else:
        advice = KNOWN_PRIMITIVES.get(
            prim,
            "it has no rule in jax.experimental.jet.jet_rules: rewrite it with elementary "
            "jax.numpy operations",
        )
        what = f"primitive '{prim}' ({advice})"
    if error is None:
        original = "none (jet traced here; the primitive was found in the jaxpr)"
    else:
        original = f"{type(error).__name__}: {' '.join(str(error).split())[:200]}"
    raise StructureError(
        f"{label} cannot be propagated by Taylor-mode AD (jax.experimental.jet): {what}; "
        f"original error: {original}"
    ) from None
