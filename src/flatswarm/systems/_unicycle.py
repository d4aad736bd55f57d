"""Unicycle with its speed dynamically extended: x_1 = p, x_2 = (v, θ), u = (a, ω); r = 2, m = 2.

Regular wherever v ≠ 0: D_{x_2} f̄_1 has determinant v.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from .._types import Array
from ..model._subsystem import PureFeedbackSystem


def _f1(x1: Array, x2: Array, p: Any) -> Array:
    v, th = x2[0], x2[1]
    return jnp.stack([v * jnp.cos(th), v * jnp.sin(th)])


def _f2(x1: Array, x2: Array, u: Array, p: Any) -> Array:
    return u


def _h1(x1: Array, w: Array, p: Any) -> Array:
    return jnp.stack([jnp.linalg.norm(w), jnp.arctan2(w[1], w[0])])


def _h2(x1: Array, x2: Array, w: Array, p: Any) -> Array:
    return w


def _sampler(key: Array, p: Any) -> tuple[Array, Array]:
    # v > 0 and |θ| < π: where h_1 (speed as a norm, heading by atan2) inverts f̄_1.
    x = jax.random.normal(key, (2, 2), dtype=jnp.float64)
    x = x.at[1].set(jnp.array([0.5 + jnp.abs(x[1, 0]), jnp.tanh(x[1, 1]) * 3.0]))
    return x, jax.random.normal(jax.random.split(key)[0], (2,), dtype=jnp.float64)


def unicycle() -> PureFeedbackSystem:
    """The dynamically extended unicycle (flat output: position)."""
    return PureFeedbackSystem(
        relative_degree=2,
        block_dim=2,
        dynamics=(_f1, _f2),
        inverses=(_h1, _h2),
        name="unicycle",
        sampler=_sampler,
    )
