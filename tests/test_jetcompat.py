"""Taylor-mode AD compatibility: what fails under jet, what works, and what probe reports.

Every failing primitive of ``KNOWN_PRIMITIVES`` is shown to fail under raw ``jet`` and to be named
by ``probe``; every advised replacement and every ``WORKS`` entry is checked against nested
``jax.jvp`` (derivatives of t ↦ f(x + t s₁ + t²/2 s₂ + t³/6 s₃) at t = 0).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from jax.experimental.jet import jet

import flatswarm  # noqa: F401  (enables float64)
from flatswarm._errors import StructureError
from flatswarm.model._jetcompat import KNOWN_PRIMITIVES, WORKS, find_unsupported, probe

Fn = Callable[[jax.Array], Any]
Case = tuple[Fn, jax.Array]

X = jnp.array([0.3, -0.7, 1.2])  # no ties, away from the kinks of clip(±0.5), relu, abs, round
POS = X + 2.0
M = jnp.array([[2.0, 0.3, -0.1], [0.4, 1.5, 0.2], [-0.2, 0.1, 1.8]])  # LU needs no pivoting
M4 = jnp.eye(4) * 2.0 + 0.1 * jnp.arange(16.0).reshape(4, 4) / 4
A2 = jnp.array([[1.2, 0.3], [-0.4, 0.9]])
SYM = jnp.array([1.3, 0.4, -0.6])  # (a, b, d) of [[a, b], [b, d]]
LABEL = "f̄_2 of subsystem 'planar_quadrotor' (order k=2)"
MASK1 = jnp.arange(3) == 1


def _series(x: jax.Array) -> list[jax.Array]:
    base = (1.0 + jnp.arange(x.size, dtype=x.dtype).reshape(x.shape)) / x.size
    return [0.7 * base, 0.1 - 0.4 * base, 0.3 * base - 0.05]


def _jvp_terms(f: Fn, x: jax.Array) -> list[Any]:
    """f and its first three derivatives along the series, by three nested jax.jvp."""
    s = _series(x)

    def g(t: jax.Array) -> Any:
        return f(x + t * s[0] + t**2 / 2 * s[1] + t**3 / 6 * s[2])

    def d1(t: jax.Array) -> Any:
        return jax.jvp(g, (t,), (jnp.ones_like(t),))

    def d2(t: jax.Array) -> Any:
        return jax.jvp(d1, (t,), (jnp.ones_like(t),))

    (((g0, g1), (_, g2)), (_, (_, g3))) = jax.jvp(d2, (jnp.zeros(()),), (jnp.ones(()),))
    return [g0, g1, g2, g3]


def _jet_terms(f: Fn, x: jax.Array) -> list[Any]:
    primal, terms = jet(f, (x,), (_series(x),))
    return [primal, *terms]


# -- hand-unrolled replacements ------------------------------------------------------------------
def _cramer(A: jax.Array, b: jax.Array) -> jax.Array:
    cols = jnp.arange(A.shape[0])
    dets = [jnp.linalg.det(jnp.where(cols[None, :] == i, b[:, None], A)) for i in range(len(b))]
    return jnp.stack(dets) / jnp.linalg.det(A)


def _eliminate(A: jax.Array) -> tuple[list[list[Any]], list[jax.Array]]:
    """Gaussian elimination without pivoting, unrolled: multipliers L and rows of U."""
    n = A.shape[0]
    U = [A[i] for i in range(n)]
    L: list[list[Any]] = [[0.0] * n for _ in range(n)]
    for k in range(n):
        for i in range(k + 1, n):
            L[i][k] = U[i][k] / U[k][k]
            U[i] = U[i] - L[i][k] * U[k]
    return L, U


def _ge_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    n = A.shape[0]
    L, U = _eliminate(A)
    y: list[Any] = []
    for i in range(n):
        y.append(b[i] - sum(L[i][j] * y[j] for j in range(i)))
    return _back_substitute(jnp.stack(U), jnp.stack(y))


def _back_substitute(U: jax.Array, b: jax.Array) -> jax.Array:
    n = U.shape[0]
    x: list[Any] = [0.0] * n
    for i in reversed(range(n)):
        x[i] = (b[i] - sum(U[i, j] * x[j] for j in range(i + 1, n))) / U[i, i]
    return jnp.stack(x)


def _lu_packed(A: jax.Array) -> jax.Array:
    n = A.shape[0]
    L, U = _eliminate(A)
    return jnp.stack(
        [jnp.stack([L[i][j] if j < i else U[i][j] for j in range(n)]) for i in range(n)]
    )


def _det_ge(A: jax.Array) -> jax.Array:
    _, U = _eliminate(A)
    return functools.reduce(operator.mul, [U[k][k] for k in range(A.shape[0])])


def _cholesky(A: jax.Array) -> jax.Array:
    n = A.shape[0]
    L: list[list[Any]] = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))
            L[i][j] = jnp.sqrt(s) if i == j else s / L[j][j]
    return jnp.stack([jnp.stack([jnp.asarray(v, A.dtype) for v in row]) for row in L])


def _gram_schmidt_r(A: jax.Array) -> jax.Array:
    n = A.shape[1]
    qs: list[jax.Array] = []
    R: list[list[Any]] = [[0.0] * n for _ in range(n)]
    for j in range(n):
        v = A[:, j]
        for i, q in enumerate(qs):
            R[i][j] = q @ A[:, j]
            v = v - R[i][j] * q
        R[j][j] = jnp.linalg.norm(v)
        qs.append(v / R[j][j])
    return jnp.stack([jnp.stack([jnp.asarray(v, A.dtype) for v in row]) for row in R])


def _sym(p: jax.Array) -> jax.Array:
    return jnp.array([[p[0], p[1]], [p[1], p[2]]])


def _eig2(a: Any, b: Any, d: Any) -> jax.Array:
    m, r = (a + d) / 2, jnp.sqrt(((a - d) / 2) ** 2 + b**2)
    return jnp.stack([m - r, m + r])


def _sv2(A: jax.Array) -> jax.Array:
    B = A.T @ A
    return jnp.sqrt(_eig2(B[0, 0], B[0, 1], B[1, 1]))[::-1]


def _loop(x: jax.Array) -> jax.Array:
    c = x
    for _ in range(3):
        c = c * x + 1.0
    return c


def _scan_body(c: jax.Array, xi: jax.Array) -> tuple[jax.Array, jax.Array]:
    return c * xi + 1.0, c


def _py_scan(x: jax.Array) -> jax.Array:
    c = jnp.ones(())
    for i in range(x.shape[0]):
        c, _ = _scan_body(c, x[i])
    return c


@jax.custom_jvp
def _custom_sin(x: jax.Array) -> jax.Array:
    return jnp.sin(x)


_custom_sin.defjvp(lambda p, t: (jnp.sin(p[0]), jnp.cos(p[0]) * t[0]))


@jax.custom_vjp
def _custom_vjp_sin(x: jax.Array) -> jax.Array:
    return jnp.sin(x)


_custom_vjp_sin.defvjp(lambda x: (jnp.sin(x), x), lambda x, g: (jnp.cos(x) * g,))


def _sinc(x: jax.Array) -> jax.Array:
    safe = jnp.where(x == 0, 1.0, jnp.pi * x)
    return jnp.where(x == 0, 1.0, jnp.sin(safe) / safe)


def _where_clamp(x: jax.Array) -> jax.Array:
    return jnp.where(x < -0.5, -0.5, jnp.where(x > 0.5, 0.5, x))


# -- measured failures ---------------------------------------------------------------------------
FAILING: dict[str, list[Case]] = {
    "scan": [
        (lambda x: lax.scan(_scan_body, jnp.ones(()), x)[0], X),
        (lambda x: lax.fori_loop(0, 3, lambda i, c: c * x + 1.0, x), X),
    ],
    "while": [
        (
            lambda x: lax.while_loop(
                lambda c: c[0] < 3, lambda c: (c[0] + 1, c[1] * x + 1.0), (0, x)
            )[1],
            X,
        )
    ],
    "cond": [
        (lambda x: lax.cond(x[0] > 0, jnp.sin, jnp.cos, x), X),
        (lambda x: lax.cond(True, jnp.sin, jnp.cos, x), X),
        (jax.jit(lambda x: lax.cond(x[0] > 0, jnp.sin, jnp.cos, x)), X),
        (lambda x: x * lax.cond(x[0] > 0, lambda: 1.0, lambda: 2.0), X),
        (lambda x: lax.switch(1, [jnp.sin, jnp.cos], x), X),
    ],
    "sort": [(jnp.sort, X), (lambda x: x[jnp.argsort(x)], X), (jnp.median, X)],
    "argmax": [(lambda x: x[jnp.argmax(x)], X)],
    "argmin": [(lambda x: x[jnp.argmin(x)], X)],
    "min": [
        (lambda x: jnp.minimum(x, 0.5), X),
        (lambda x: jnp.clip(x, -0.5, 0.5), X),
        (lambda x: jnp.clip(x, jnp.array(-0.5), jnp.array(0.5)), X),
        (lambda x: jnp.minimum(x[:, None], x[None, :]), X),
    ],
    "clamp": [(lambda x: lax.clamp(-0.5, x, 0.5), X)],
    "scatter": [(lambda x: x.at[1].set(x[0] ** 2), X)],
    "scatter-mul": [(lambda x: x.at[1].multiply(x[0]), X), (lambda x: x.at[1].divide(x[0]), X)],
    "scatter-min": [(lambda x: x.at[2].min(x[0]), X)],
    "scatter-max": [(lambda x: x.at[1].max(x[0]), X)],
    "reduce_prod": [(jnp.prod, X), (lambda A: jnp.prod(A, axis=0), M)],
    "custom_jvp_call": [
        (_custom_sin, X),
        (jax.nn.relu, X),
        (jax.nn.softplus, X),
        (lambda x: jnp.logaddexp(x, x[::-1]), X),
        (jnp.sinc, X),
        (jnp.linalg.det, M4),
    ],
    "custom_vjp_call": [(_custom_vjp_sin, X)],
    "custom_linear_solve": [
        (lambda x: jnp.linalg.solve(M + jnp.diag(x), x), X),
        (jnp.linalg.inv, M),
    ],
    "lu": [(lambda A: jax.scipy.linalg.lu_factor(A)[0], M)],
    "triangular_solve": [
        (lambda A: jax.scipy.linalg.solve_triangular(jnp.triu(A), jnp.ones(3)), M)
    ],
    "cholesky": [(lambda A: jnp.linalg.cholesky(A @ A.T), M)],
    "eigh": [(lambda p: jnp.linalg.eigh(_sym(p))[0], SYM)],
    "svd": [
        (lambda A: jnp.linalg.svd(A, compute_uv=False), A2),
        (lambda A: jnp.linalg.norm(A, 2), A2),
    ],
    "qr": [(lambda A: jnp.linalg.qr(A)[1], M)],
    "asin": [(lambda x: jnp.arcsin(x / 2), X)],
    "acos": [(lambda x: jnp.arccos(x / 2), X)],
    "atan": [(jnp.arctan, X)],
    "tan": [(jnp.tan, X)],
    "cbrt": [(jnp.cbrt, X)],
    "remat2": [(jax.checkpoint(lambda x: jnp.sin(x) * x), X)],
    "lgamma": [(lambda x: jax.scipy.special.gammaln(x + 2.0), X)],
}

# -- advised replacements: (original, replacement, input); jet(replacement) == jvp(original) -----
REPLACEMENTS: dict[str, list[tuple[Fn, Fn, jax.Array]]] = {
    "scan": [
        (FAILING["scan"][0][0], _py_scan, X),
        (FAILING["scan"][1][0], _loop, X),
    ],
    "while": [(FAILING["while"][0][0], _loop, X)],
    "cond": [
        (FAILING["cond"][0][0], lambda x: jnp.where(x[0] > 0, jnp.sin(x), jnp.cos(x)), X),
        (FAILING["cond"][3][0], lambda x: x * jnp.where(x[0] > 0, 1.0, 2.0), X),
    ],
    "sort": [(jnp.sort, lambda x: x[jnp.argsort(lax.stop_gradient(x))], X)],
    "argmax": [(FAILING["argmax"][0][0], lambda x: x[jnp.argmax(lax.stop_gradient(x))], X)],
    "argmin": [(FAILING["argmin"][0][0], lambda x: x[jnp.argmin(lax.stop_gradient(x))], X)],
    "min": [
        (FAILING["min"][0][0], lambda x: jnp.where(x < 0.5, x, 0.5), X),
        (FAILING["min"][0][0], lambda x: jnp.minimum(x, jnp.full_like(x, 0.5)), X),
        (
            FAILING["min"][1][0],
            lambda x: jnp.clip(x, jnp.full_like(x, -0.5), jnp.full_like(x, 0.5)),
            X,
        ),
        (
            FAILING["min"][3][0],
            lambda x: jnp.where(x[:, None] < x[None, :], x[:, None], x[None, :]),
            X,
        ),
    ],
    "clamp": [
        (
            FAILING["clamp"][0][0],
            lambda x: jnp.clip(x, jnp.full_like(x, -0.5), jnp.full_like(x, 0.5)),
            X,
        ),
        (FAILING["clamp"][0][0], _where_clamp, X),
    ],
    "scatter": [
        (FAILING["scatter"][0][0], lambda x: jnp.where(MASK1, x[0] ** 2, x), X),
        (FAILING["scatter"][0][0], lambda x: x.at[1].add(x[0] ** 2 - x[1]), X),
    ],
    "scatter-mul": [
        (FAILING["scatter-mul"][0][0], lambda x: jnp.where(MASK1, x * x[0], x), X),
        (FAILING["scatter-mul"][1][0], lambda x: jnp.where(MASK1, x / x[0], x), X),
    ],
    "scatter-min": [
        (
            FAILING["scatter-min"][0][0],
            lambda x: jnp.where(jnp.arange(3) == 2, jnp.where(x[0] < x, x[0], x), x),
            X,
        )
    ],
    "scatter-max": [
        (FAILING["scatter-max"][0][0], lambda x: jnp.where(MASK1, jnp.maximum(x, x[0]), x), X)
    ],
    "reduce_prod": [
        (jnp.prod, lambda x: jnp.cumprod(x)[-1], X),
        (FAILING["reduce_prod"][1][0], lambda A: jnp.cumprod(A, axis=0)[-1], M),
    ],
    "custom_jvp_call": [
        (_custom_sin, jnp.sin, X),
        (jax.nn.relu, lambda x: jnp.maximum(x, 0.0), X),
        (jax.nn.softplus, lambda x: jnp.maximum(x, 0.0) + jnp.log1p(jnp.exp(-jnp.abs(x))), X),
        (
            FAILING["custom_jvp_call"][3][0],
            lambda x: jnp.maximum(x, x[::-1]) + jnp.log1p(jnp.exp(-jnp.abs(x - x[::-1]))),
            X,
        ),
        (jnp.sinc, _sinc, X),
        (jnp.linalg.det, _det_ge, M4),
    ],
    "custom_vjp_call": [(jnp.sin, jnp.sin, X)],  # jvp rejects custom_vjp: compare to sin
    "custom_linear_solve": [
        (FAILING["custom_linear_solve"][0][0], lambda x: _cramer(M + jnp.diag(x), x), X),
        (FAILING["custom_linear_solve"][0][0], lambda x: _ge_solve(M + jnp.diag(x), x), X),
        (jnp.linalg.inv, lambda A: jnp.stack([_cramer(A, e) for e in jnp.eye(2)], axis=1), A2),
    ],
    "lu": [(FAILING["lu"][0][0], _lu_packed, M)],
    "triangular_solve": [
        (FAILING["triangular_solve"][0][0], lambda A: _back_substitute(jnp.triu(A), jnp.ones(3)), M)
    ],
    "cholesky": [(FAILING["cholesky"][0][0], lambda A: _cholesky(A @ A.T), M)],
    "eigh": [(FAILING["eigh"][0][0], lambda p: _eig2(p[0], p[1], p[2]), SYM)],
    "svd": [(FAILING["svd"][0][0], _sv2, A2)],
    "qr": [
        (
            lambda A: jnp.linalg.qr(A)[1] * jnp.sign(jnp.diag(jnp.linalg.qr(A)[1]))[:, None],
            _gram_schmidt_r,
            M,
        )
    ],
    "asin": [(FAILING["asin"][0][0], lambda x: jnp.arctan2(x / 2, jnp.sqrt(1 - (x / 2) ** 2)), X)],
    "acos": [(FAILING["acos"][0][0], lambda x: jnp.arctan2(jnp.sqrt(1 - (x / 2) ** 2), x / 2), X)],
    "atan": [(jnp.arctan, lambda x: jnp.arctan2(x, 1.0), X)],
    "tan": [(jnp.tan, lambda x: jnp.sin(x) / jnp.cos(x), X)],
    "cbrt": [(jnp.cbrt, lambda x: jnp.sign(x) * jnp.abs(x) ** (1 / 3), X)],
    "remat2": [(FAILING["remat2"][0][0], lambda x: jnp.sin(x) * x, X)],
    "lgamma": [],  # no tested replacement; the advice says so
}

# -- WORKS: every entry with at least one case ---------------------------------------------------
WORKS_CASES: dict[str, list[Case]] = {
    "+ - * / and ** with an integer or float exponent": [
        (lambda x: (x * x - 2.0 * x + 1.0) / (x + 2.0), X),
        (lambda x: x**3, X),
        (lambda x: jnp.power(x, 3), X),
        (lambda x: jnp.power(x + 2.0, 1.5), X),
        (lambda x: (x + 2.0) ** x, X),
    ],
    "jnp.exp, jnp.log, jnp.log1p, jnp.expm1, jnp.sqrt": [
        (
            lambda x: (
                jnp.exp(x)
                + jnp.log(x + 2.0)
                + jnp.log1p(x + 1.0)
                + jnp.expm1(x)
                + jnp.sqrt(x + 2.0)
            ),
            X,
        )
    ],
    "jnp.sin, jnp.cos, jnp.tanh, jnp.sinh, jnp.arctan2, jnp.hypot": [
        (lambda x: jnp.sin(x) * jnp.cos(x) + jnp.tanh(x) + jnp.sinh(x), X),
        (lambda x: jnp.arctan2(x, x[::-1] + 2.0) + jnp.hypot(x, x[::-1]), X),
    ],
    "jax.scipy.special.erf, jax.scipy.special.erfinv, jax.nn.sigmoid": [
        (
            lambda x: (
                jax.scipy.special.erf(x) + jax.scipy.special.erfinv(x / 2) + jax.nn.sigmoid(x)
            ),
            X,
        )
    ],
    "jax.scipy.special.logsumexp": [(jax.scipy.special.logsumexp, X)],
    "jnp.abs, jnp.sign, jnp.round, jnp.floor, jnp.mod": [
        (jnp.abs, X),
        (lambda x: jnp.sign(x) * x**2 + jnp.round(x) + jnp.floor(x) + jnp.mod(x, 1.0), X),
    ],
    "jnp.maximum (also with a scalar), jnp.max, jnp.min": [
        (lambda x: jnp.maximum(x, 0.5) + jnp.maximum(x, x[::-1]), X),
        (lambda x: jnp.maximum(x[:, None], x[None, :]), X),
        (lambda x: jnp.max(x) * jnp.min(x), X),
    ],
    "jnp.minimum with operands of one shape": [(lambda x: jnp.minimum(x, x[::-1]), X)],
    "jnp.clip with bounds of the input's shape": [
        (lambda x: jnp.clip(x, jnp.full(3, -0.5), jnp.full(3, 0.5)), X)
    ],
    "jnp.where, lax.select_n, tril/triu masks": [
        (lambda x: jnp.where(x > 0, x**2, jnp.sin(x)), X),
        (lambda x: lax.select_n(x > 0, x, x**2) + lax.select_n(x[0] > 0, x, -x), X),
        (lambda A: jnp.where(jnp.tril(jnp.ones((3, 3), bool)), A**2, 0.0) + jnp.triu(A, 1), M),
    ],
    "jnp.isfinite, jnp.nan_to_num": [
        (lambda x: jnp.where(jnp.isfinite(x), x**2, 0.0) + jnp.nan_to_num(jnp.log(x + 2.0)), X)
    ],
    "jax.lax.stop_gradient": [(lambda x: lax.stop_gradient(x) * x, X)],
    "jnp.dot, @, jnp.einsum, jnp.outer, jnp.cross, jnp.trace": [
        (lambda x: jnp.dot(x, x) + M @ x + jnp.cross(x, x[::-1]), X),
        (lambda A: jnp.einsum("ij,jk->ik", A, A) + jnp.outer(A[0], A[1]) + jnp.trace(A @ A), M),
    ],
    "jnp.linalg.norm of a vector": [(jnp.linalg.norm, X)],
    "jnp.linalg.det of a 2x2 or 3x3 matrix": [(jnp.linalg.det, M), (jnp.linalg.det, A2)],
    "jnp.cumsum, jnp.cumprod, lax.cummax": [
        (lambda x: jnp.cumsum(x) + jnp.cumprod(x) + lax.cummax(x), X)
    ],
    "indexing, jnp.take, lax.dynamic_slice, lax.dynamic_update_slice": [
        (lambda x: x[jnp.array([2, 0, 1])] + x[::-1] * x[1], X),
        (lambda x: jnp.take(x, jnp.array([1, 2])) + lax.dynamic_slice(x, (1,), (2,)), X),
        (lambda x: lax.dynamic_update_slice(x, x[:1] ** 2, (1,)), X),
    ],
    "x.at[].add, jax.ops.segment_sum": [
        (lambda x: x.at[1].add(x[0] ** 2), X),
        (lambda x: jax.ops.segment_sum(x, jnp.array([0, 1, 0]), 2), X),
    ],
    "jnp.concatenate, jnp.stack": [
        (lambda x: jnp.concatenate([x, x**2]) + jnp.stack([x, x]).sum(0)[0], X)
    ],
    "jax.vmap, jax.jit": [
        (jax.vmap(lambda r: jnp.sin(r) * r), X),
        (jax.jit(lambda x: jnp.sin(x) * x), X),
    ],
    "lax.cond under jax.vmap with a batched predicate (it becomes select_n)": [
        (jax.vmap(lambda r: lax.cond(r > 0, jnp.sin, jnp.cos, r)), X)
    ],
    "lax.while_loop whose operands do not depend on the input": [
        (lambda x: x * lax.while_loop(lambda c: c < 3.0, lambda c: c + 1.0, 0.0), X)
    ],
}


def _ids(d: dict[str, Any]) -> list[tuple[str, int]]:
    return [(k, i) for k, v in d.items() for i in range(len(v))]


# XLA's CPU compiler dominates this file's runtime: the expensive LLVM passes and the fusion
# emitters off make it about four times faster.
_FAST_COMPILE: dict[str, Any] = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}


def assert_derivatives(f: Fn, x: jax.Array, reference: Fn | None = None) -> None:
    """jet of ``f`` gives ``reference`` (default ``f``) and its nested-jvp derivatives, to 1e-10."""
    ref = f if reference is None else reference

    def both(x: jax.Array) -> Any:
        return _jet_terms(f, x), _jvp_terms(ref, x)

    got, want = jax.device_get(jax.jit(both).lower(x).compile(_FAST_COMPILE)(x))
    for g, w in zip(got, want, strict=True):
        scale = max(1.0, float(np.max(np.abs(w))))
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-10 * scale)


def test_tables_cover_every_entry() -> None:
    assert set(FAILING) == set(KNOWN_PRIMITIVES) == set(REPLACEMENTS)
    assert set(WORKS_CASES) == set(WORKS)
    for prim, advice in KNOWN_PRIMITIVES.items():
        assert REPLACEMENTS[prim] or "no tested replacement" in advice, prim


@pytest.mark.parametrize(("prim", "i"), _ids(FAILING), ids=lambda v: str(v))
def test_known_primitive_fails_and_probe_names_it(prim: str, i: int) -> None:
    fn, x = FAILING[prim][i]
    with pytest.raises(Exception):  # noqa: B017 - KeyError, TypeError or UnexpectedTracerError
        jet(fn, (x,), (_series(x),))
    assert prim in find_unsupported(fn, x)
    with pytest.raises(StructureError) as info:
        probe(fn, (x,), label=LABEL)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{LABEL} cannot be propagated by Taylor-mode AD (jax.experimental.jet)")
    assert f"primitive '{prim}' ({KNOWN_PRIMITIVES[prim]})" in msg
    assert "original error: " in msg


@pytest.mark.parametrize(("prim", "i"), _ids(REPLACEMENTS), ids=lambda v: str(v))
def test_advised_replacement_matches_original(prim: str, i: int) -> None:
    original, replacement, x = REPLACEMENTS[prim][i]
    probe(replacement, (x,), label=LABEL)  # also runs find_unsupported
    assert_derivatives(replacement, x, reference=original)


@pytest.mark.parametrize(("entry", "i"), _ids(WORKS_CASES), ids=lambda v: str(v)[:24])
def test_works_entry(entry: str, i: int) -> None:
    fn, x = WORKS_CASES[entry][i]
    probe(fn, (x,), label=LABEL)
    assert find_unsupported(fn, x) == []
    assert_derivatives(fn, x)


def test_unsupported_primitive_on_constants_is_not_reported() -> None:
    def fn(x: jax.Array) -> jax.Array:
        return x * jnp.sort(jnp.array([3.0, 1.0, 2.0])) + jnp.arcsin(jnp.array(0.5))

    assert find_unsupported(fn, X) == []
    probe(fn, (X,), label=LABEL)


def test_probe_several_arguments_and_order() -> None:
    probe(lambda x, y: jnp.sin(x) * y, (X, POS), label=LABEL, terms=5)
    with pytest.raises(
        StructureError, match=r"Δ_2 of coupling 'x' \(order k=2\).*primitive 'scan'"
    ):
        probe(
            lambda x, y: lax.scan(_scan_body, y[0], x)[0],
            (X, POS),
            label="Δ_2 of coupling 'x' (order k=2)",
        )


def test_probe_unidentified_failure() -> None:
    with pytest.raises(StructureError, match=r"could not be identified .*found: none.*TypeError"):
        probe(lambda x: x + jnp.ones(4), (X,), label="h_3 of subsystem 'q'")


def test_probe_message_is_capped() -> None:
    def fn(x: jax.Array) -> jax.Array:
        raise RuntimeError("line one\n" + "x" * 1000)

    with pytest.raises(StructureError) as info:
        probe(fn, (X,), label=LABEL)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.endswith("original error: RuntimeError: line one " + "x" * 191)


def test_static_finding_is_reported_even_where_jet_traces() -> None:
    # A lax-level comparison keeps a zero series, so jet traces this cond; jnp's `>` would not.
    # find_unsupported cannot tell the two apart in a jaxpr and reports the cond either way.
    def fn(x: jax.Array) -> jax.Array:
        return x * lax.cond(lax.gt(x[0], 0.0), lambda: 1.0, lambda: 2.0)

    jet(fn, (X,), (_series(X),))
    with pytest.raises(StructureError, match=r"primitive .cond. .*error: none \(jet traced"):
        probe(fn, (X,), label=LABEL)
