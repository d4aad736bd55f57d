"""Theorem 2: the joint flat map inverts the state map, and matches the true coupled dynamics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import flatswarm as fs
from conftest import rel_err, stacked_state
from flatswarm.systems import downwash_coupling, integrator_chain, random_network

RANDOM_CASES = [
    (1, 1, 1, "lower"),
    (3, 1, 2, "strong"),
    (2, 2, 3, "lower"),
    pytest.param(4, 3, 2, "lower", marks=pytest.mark.slow),
    pytest.param(6, 4, 2, "lower", marks=pytest.mark.slow),
    pytest.param(2, 5, 2, "lower", marks=pytest.mark.slow),
    (2, 4, 2, "strong"),
    pytest.param(3, 5, 3, "lower", marks=pytest.mark.slow),
    pytest.param(5, 3, 1, "strong", marks=pytest.mark.slow),
    pytest.param(6, 5, 3, "lower", marks=pytest.mark.slow),
    pytest.param(6, 5, 2, "strong", marks=pytest.mark.slow),
]


def test_float64_enabled() -> None:
    assert jnp.zeros(1).dtype == jnp.float64


@pytest.mark.parametrize(("n", "r", "m", "structure"), RANDOM_CASES)
def test_roundtrip_random(n: int, r: int, m: int, structure: str) -> None:
    net = random_network(10 * n + r, n=n, relative_degree=r, block_dim=m, structure=structure)
    X = jax.random.normal(jax.random.PRNGKey(n * r * m), net.state_shape)
    V = jax.random.normal(jax.random.PRNGKey(7), (n, m))
    Z = net.state_to_flat(X)
    X2, U = net.flat_to_state(Z, V)
    assert rel_err(X2, X) < 1e-9
    # and the other way: (X, U) -> (Z, V) -> (X, U)
    Z2, V2 = net.state_input_to_flat(X2, U)
    assert rel_err(Z2, Z) < 1e-9
    assert rel_err(V2, V) < 1e-9


@pytest.mark.parametrize("mode", ["exact", "approximate"])
@pytest.mark.parametrize("torque", [False, True])
def test_roundtrip_quadrotors(quad: fs.PureFeedbackSystem, mode: str, torque: bool) -> None:
    net = fs.Network(quad, n=5, coupling=downwash_coupling(mode=mode, torque=torque))  # type: ignore[arg-type]
    X = stacked_state(5, seed=3)
    V = jax.random.normal(jax.random.PRNGKey(1), (5, 2))
    X2, _ = net.flat_to_state(net.state_to_flat(X), V)
    assert rel_err(X2, X) < 1e-9


def test_uncoupled_chain_is_identity() -> None:
    net = fs.Network(integrator_chain(3, 2), n=4)
    Z = jax.random.normal(jax.random.PRNGKey(0), (4, 3, 2))
    V = jax.random.normal(jax.random.PRNGKey(1), (4, 2))
    X, U = net.flat_to_state(Z, V)
    np.testing.assert_array_equal(np.asarray(X), np.asarray(Z))
    np.testing.assert_array_equal(np.asarray(U), np.asarray(V))


def _trajectory_check(net: fs.Network, X0: jnp.ndarray, u_of_t, t_end: float) -> None:
    """Integrate the coupled plant with SciPy (DOP853), then check Λ and Ψ along it."""
    shape = net.state_shape
    f = net.pure_vector_field

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(f(jnp.asarray(x.reshape(shape)), u_of_t(t))).ravel()

    ts = np.linspace(0.1 * t_end, t_end, 4)
    sol = solve_ivp(rhs, (0.0, t_end), np.asarray(X0).ravel(), method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=True)  # fmt: skip
    assert sol.success
    h = 1e-4
    for t in ts:
        X = jnp.asarray(sol.sol(t).reshape(shape))
        U = u_of_t(t)
        Z, V = net.state_input_to_flat(X, U)
        # Λ gives the true time derivatives of y along the integrated flow (central differences).
        Zp = net.state_to_flat(jnp.asarray(sol.sol(t + h).reshape(shape)))
        Zm = net.state_to_flat(jnp.asarray(sol.sol(t - h).reshape(shape)))
        dZ = (Zp - Zm) / (2 * h)
        assert rel_err(dZ[:, :-1], Z[:, 1:]) < 1e-5
        assert rel_err(dZ[:, -1], V) < 1e-5
        # Ψ recovers the input that was applied.
        _, U_rec = net.flat_to_state(Z, V)
        assert rel_err(U_rec, U) < 1e-6


def test_trajectory_random_network() -> None:
    net = random_network(5, n=4, relative_degree=3, block_dim=2, structure="lower")
    X0 = 0.5 * jax.random.normal(jax.random.PRNGKey(2), net.state_shape)
    w = jax.random.normal(jax.random.PRNGKey(3), (4, 2))
    _trajectory_check(net, X0, lambda t: 0.3 * jnp.sin(2.0 * t + w), t_end=1.0)


@pytest.mark.parametrize("torque", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_trajectory_quadrotors(quad: fs.PureFeedbackSystem, torque: bool) -> None:
    net = fs.Network(quad, n=4, coupling=downwash_coupling(torque=torque))
    X0 = stacked_state(4, seed=1).at[:, 1:].set(0.0)
    X0 = X0.at[:, 2, 0].set(9.81).at[:, 0, 0].set(jnp.array([0.05, -0.05, 0.1, 0.0]))
    phase = jnp.arange(4.0)[:, None]

    def u(t: float) -> jnp.ndarray:
        return jnp.concatenate([0.5 * jnp.sin(3.0 * t + phase), 0.01 * jnp.cos(2.0 * t + phase)], 1)

    _trajectory_check(net, X0, u, t_end=0.8)
