"""Shared fixtures. Importing flatswarm enables float64; tests check that it did."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.systems import downwash_coupling, planar_quadrotor

# As diffrax's tests do: an implicit broadcast between arrays of different rank is a bug here.
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def quad() -> fs.PureFeedbackSystem:
    return planar_quadrotor()


def stacked_state(n: int, seed: int = 0) -> jnp.ndarray:
    """A generic quadrotor formation: index 0 highest, 0.6 m apart, near hover."""
    return downwash_coupling().sampler(jax.random.PRNGKey(seed), n, {})  # type: ignore[misc]


def rel_err(a: object, b: object) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))
