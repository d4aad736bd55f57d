"""Heterogeneous subsystems: per-subsystem parameters through every map, and model mismatch."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import erf

import flatswarm as fs
from conftest import stacked_state
from flatswarm.systems import (
    downwash_coupling,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)

MASS = np.array([1.0, 1.3, 0.8, 1.1])
INERTIA = np.array([0.1, 0.12, 0.07, 0.09])
SIZE = np.array([0.3, 0.4, 0.25, 0.35])


def _oracle_field(X: jax.Array, U: jax.Array) -> jax.Array:
    """Planar quadrotors of different mass, inertia and size under exact downwash, written out.

    F_D on i from j above: −C3 √π L_j² T_j / (2 √(2 C2) δy) ·
    [erf(a(δx + L_i/2)) − erf(a(δx − L_i/2))], a = √(2 C2)/δy.
    The upper vehicle's size sets its wind, the lower one's the span of the drag.
    """
    p = load_quadrotor_params()
    g, C2, C3 = p.gravity, p.C2, p.C3
    n = X.shape[0]
    rows = []
    for i in range(n):
        T, th = X[i, 2, 0], X[i, 2, 1]
        F = 0.0
        for j in range(n):
            d = X[j, 0] - X[i, 0]
            a = jnp.sqrt(2 * C2) / d[1]
            Fj = -C3 * jnp.sqrt(jnp.pi) * SIZE[j] ** 2 * X[j, 2, 0] / (2 * jnp.sqrt(2 * C2) * d[1])
            Fj = Fj * (erf(a * (d[0] + SIZE[i] / 2)) - erf(a * (d[0] - SIZE[i] / 2)))
            F = F + (jnp.where(d[1] > 0, Fj, 0.0) if j != i else 0.0)
        acc = jnp.stack([-T * jnp.sin(th) / MASS[i], T * jnp.cos(th) / MASS[i] - g + F / MASS[i]])
        rows.append(jnp.stack([X[i, 1], acc, X[i, 3], jnp.stack([U[i, 0], U[i, 1] / INERTIA[i]])]))
    return jnp.stack(rows)


def _lie_flat(X: jax.Array, U: jax.Array, r: int) -> list[jax.Array]:
    """y, ẏ, …, y^(r) by nested forward-mode Lie derivatives along the oracle field."""
    fs_ = [lambda X: X[:, 0]]
    for _ in range(r):
        prev = fs_[-1]
        fs_.append(lambda X, prev=prev: jax.jvp(prev, (X,), (_oracle_field(X, U),))[1])
    return [f(X) for f in fs_]


@pytest.fixture(scope="module")
def hetero() -> fs.Network:
    params = vehicle_params(n=4, mass=MASS, inertia=INERTIA, L=SIZE)
    return fs.Network(planar_quadrotor(), n=4, coupling=downwash_coupling(), params=params)


def test_heterogeneous_flat_map_against_lie_oracle(hetero: fs.Network) -> None:
    X = stacked_state(4, seed=3).at[:, 0, 0].set(jnp.array([0.1, -0.1, 0.05, 0.0]))
    U = jnp.array([[0.3, -0.02], [0.1, 0.01], [-0.2, 0.03], [0.05, 0.0]])
    Z, V = hetero.state_input_to_flat(X, U)
    want = _lie_flat(X, U, 4)
    for q in range(4):
        np.testing.assert_allclose(np.asarray(Z[:, q]), np.asarray(want[q]), rtol=1e-10,
                                   atol=1e-10)  # fmt: skip
    np.testing.assert_allclose(np.asarray(V), np.asarray(want[4]), rtol=1e-9, atol=1e-9)
    X2, U2 = hetero.flat_to_state(Z, V)
    np.testing.assert_allclose(np.asarray(X2), np.asarray(X), atol=1e-11)
    np.testing.assert_allclose(np.asarray(U2), np.asarray(U), atol=1e-9)


def test_heterogeneous_differs_from_homogeneous(hetero: fs.Network) -> None:
    homo = fs.Network(planar_quadrotor(), n=4, coupling=downwash_coupling())
    X = stacked_state(4, seed=3)
    Zh = np.asarray(hetero.state_to_flat(X))
    Zo = np.asarray(homo.state_to_flat(X))
    # Acceleration of the heavier vehicle 1 is smaller under the same thrust.
    assert not np.allclose(Zh[:, 2], Zo[:, 2])
    np.testing.assert_allclose(Zh[:, :2], Zo[:, :2])  # positions and velocities are states


def test_params_checked() -> None:
    sub = planar_quadrotor()
    with pytest.raises(fs.ShapeError, match=r"params\['mass'\] must have a leading axis of length"):
        fs.Network(sub, n=3, params={"mass": np.ones(2), "inertia": np.ones(3), "L": np.ones(3)})
    with pytest.raises(fs.NonFiniteError, match=r"params\['inertia'\] is non-finite at subsys"):
        fs.Network(
            sub,
            n=2,
            params={"mass": np.ones(2), "inertia": np.array([1.0, np.nan]), "L": np.ones(2)},
        )
    with pytest.raises(fs.FlatswarmError, match=r"per-vehicle parameter mass must be positive"):
        vehicle_params(n=2, mass=[1.0, -1.0])


def test_model_mismatch_needs_no_code() -> None:
    """The plant's vehicles are 10 % heavier than the controller's model: Exact degrades."""
    from flatswarm.experiments import Scenario, initial_state, reference

    sc = Scenario(vehicles=3, duration=1.0)
    p = load_quadrotor_params()
    model = fs.Network(planar_quadrotor(p), n=3, coupling=downwash_coupling(p))
    heavy = vehicle_params(p, 3, mass=1.1 * np.ones(3))
    plant = fs.Network(planar_quadrotor(p), n=3, coupling=downwash_coupling(p), params=heavy)
    ctrl = fs.FlatnessController(model)
    ref = reference(sc)
    matched = fs.simulate(model, ctrl, initial_state(sc, model), ref, t1=1.0, dt=0.01)
    mismatched = fs.simulate(plant, ctrl, initial_state(sc, plant), ref, t1=1.0, dt=0.01)
    assert matched.e_pos < 1e-4
    assert mismatched.e_pos > 10 * matched.e_pos


def _spring(xj: jax.Array, xi: jax.Array, pj: dict, pi: dict) -> jax.Array:
    """j pulls i's velocity towards its position, over i's own mass: reads p_i["mass"]."""
    pull = jnp.tanh(xj[0] - xi[0]) / pi["mass"]
    return jnp.stack([jnp.zeros_like(pull), pull])


def test_params_without_subsystem_defaults_reach_the_coupling() -> None:
    """``Network(params=...)`` is accepted when the subsystem has no defaults: the coupling's
    maps get the slices last, and the subsystem's maps get them too (and may ignore them)."""
    from flatswarm.systems import integrator_chain

    chain = integrator_chain(2)
    plain = fs.Network(chain, n=2, params={"mass": np.ones(2)})
    np.testing.assert_array_equal(np.asarray(plain.params["mass"]), [1.0, 1.0])
    cpl = fs.Coupling(pair=_spring, structure="strong", name="spring")
    mass = np.array([1.0, 4.0])
    net = fs.Network(chain, n=2, coupling=cpl, params={"mass": mass})
    X = jnp.array([[[1.0], [0.0]], [[0.0], [0.0]]])
    D = np.asarray(cpl.eval(X, net.params))
    np.testing.assert_allclose(D[:, 1, 0], [np.tanh(-1.0) / 1.0, np.tanh(1.0) / 4.0])
    np.testing.assert_allclose(D[:, 0], 0.0)


def test_coupling_reading_params_without_any_fails_at_construction() -> None:
    """Without params the coupling gets ``{}``; reading p["mass"] from it is named at once."""
    from flatswarm.systems import integrator_chain

    cpl = fs.Coupling(pair=_spring, structure="strong", name="spring")
    with pytest.raises(
        fs.ShapeError,
        match=r"spring: pair\(x_j, x_i, p_j, p_i\) reads params\['mass'\], which the network's "
        r"parameters do not have \(keys: \[\]\); pass Network\(params=\.\.\.\)",
    ):
        fs.Network(integrator_chain(2), n=2, coupling=cpl)
