"""Fixed-step simulation: RK4 on the plant, control held constant over each step (ZOH).

A pure ``lax.scan`` over time; everything per agent inside is vmapped by the caller's maps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

from ._types import Array, JointInput, JointState

Field = Callable[[JointState, JointInput], JointState]
#: policy(k, X, carry) -> (U, new carry, record): k is the step index.
Policy = Callable[[Array, JointState, Any], tuple[JointInput, Any, Any]]


def rk4_step(field: Field, X: JointState, U: JointInput, dt: float) -> JointState:
    """One classical Runge–Kutta step with U held constant."""
    k1 = field(X, U)
    k2 = field(X + 0.5 * dt * k1, U)
    k3 = field(X + 0.5 * dt * k2, U)
    k4 = field(X + dt * k3, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(
    field: Field, policy: Policy, X0: JointState, carry0: Any, steps: int, dt: float
) -> tuple[JointState, Any]:
    """Simulate ``steps`` steps. Returns (states after each step (steps, ...), policy records)."""

    def body(state: tuple[JointState, Any], k: Array) -> tuple[tuple[JointState, Any], Any]:
        X, carry = state
        U, carry, record = policy(k, X, carry)
        Xn = rk4_step(field, X, U, dt)
        return (Xn, carry), (Xn, record)

    _, (Xs, records) = jax.lax.scan(body, (X0, carry0), jax.numpy.arange(steps))
    return Xs, records
