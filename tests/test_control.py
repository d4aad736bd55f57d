"""Controllers and measurements as objects: gains, the observer, and the per-agent step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from conftest import stacked_state
from flatswarm.control import AccelerometerObserver, LQRWeights, Observation, flat_lqr_gain
from flatswarm.systems import downwash_coupling, planar_quadrotor, random_network


def test_gain_options() -> None:
    net = fs.Network(planar_quadrotor(), n=2)
    np.testing.assert_array_equal(fs.FlatnessController(net).K, flat_lqr_gain(4, 2))
    soft = fs.FlatnessController(net, gain=LQRWeights(q=10.0)).K
    assert np.abs(soft).max() < np.abs(flat_lqr_gain(4, 2)).max()
    K = 2.0 * flat_lqr_gain(4, 2)
    np.testing.assert_array_equal(fs.FlatnessController(net, gain=K).K, K)
    with pytest.raises(fs.FlatswarmError, match=r"gain must have shape \(m, r·m\) = \(2, 8\)"):
        fs.FlatnessController(net, gain=np.eye(2))
    with pytest.raises(fs.FlatswarmError, match=r"does not stabilize"):
        fs.FlatnessController(net, gain=-K)
    with pytest.raises(fs.FlatswarmError, match=r"LQR weight q must lie in \[1e-08, 1e\+08\]"):
        LQRWeights(q=1e-300)


def test_observer_gains_are_binomial() -> None:
    obs = AccelerometerObserver(bandwidth=5.0)
    assert obs.gains(2) == (10.0, 25.0)
    assert obs.gains(3) == (15.0, 75.0, 125.0)
    with pytest.raises(fs.FlatswarmError, match=r"bandwidth must be a positive number"):
        AccelerometerObserver(bandwidth=-1.0)
    with pytest.raises(fs.FlatswarmError, match=r"explicit Euler needs bandwidth·dt <= 1"):
        obs.check(4, 1.0)


@pytest.mark.parametrize("measured", [2, 3])
def test_observer_tracks_a_known_signal(measured: int) -> None:
    """y = sin t on a chain r = 4: the estimates of the unmeasured derivatives converge."""
    r, dt, w = 4, 1e-3, 20.0
    obs = AccelerometerObserver(bandwidth=w, measured=measured)
    derivs = [jnp.sin, jnp.cos, lambda t: -jnp.sin(t), lambda t: -jnp.cos(t), jnp.sin]

    def truth(t: float) -> jax.Array:
        return jnp.stack([derivs[q](t) for q in range(measured)])[None, :, None]  # (1, q, 1)

    X = jnp.zeros((1, r, 1))
    state = obs.init(Observation(X, truth(0.0)), lambda X: X, dt)
    for k in range(2000):
        t = k * dt
        o = Observation(X, truth(t))
        V = jnp.asarray([[derivs[4](t)]])
        state = obs.update(state, o, V, dt)
    t = 2000 * dt
    Z = obs.flat_state(state, Observation(X, truth(t)), lambda X: X)
    want = jnp.stack([derivs[q](t) for q in range(r)])
    assert Z.shape == (1, r, 1)
    np.testing.assert_allclose(np.asarray(Z[0, :measured, 0]), np.asarray(want[:measured]))
    # Euler at dt = 1 ms leaves an error of order dt·(derivative); far below the signal's size.
    err = np.abs(np.asarray(Z[0, measured:, 0] - want[measured:])).max()
    assert err < 0.05, err


def _formation(n: int, seed: int) -> jax.Array:
    """Random formation, index 0 highest, some vehicles horizontally close (they interact)."""
    key = jax.random.PRNGKey(seed)
    X = stacked_state(n, seed)
    x = 0.4 * jax.random.normal(key, (n,))
    return X.at[:, 0, 0].set(x)


@pytest.mark.parametrize(
    ("mode", "torque"),
    [
        ("exact", False),
        ("exact", True),
        ("approximate", False),
        ("nominal", False),
        pytest.param("approximate", True, marks=pytest.mark.slow),
        pytest.param("nominal", True, marks=pytest.mark.slow),
    ],
)
def test_agent_input_equals_network_rows(mode: str, torque: bool) -> None:
    n = 6
    cpl = (
        None
        if mode == "nominal"
        else downwash_coupling(mode=mode, cutoff=(0.6, 1.5), torque=torque)
    )  # type: ignore[arg-type]
    net = fs.Network(planar_quadrotor(), n=n, coupling=cpl)
    ctrl = fs.FlatnessController(net)
    agent = ctrl.jitted_agent_input()
    sizes = set()
    for seed in range(2):
        X = _formation(n, seed)
        Z = net.state_to_flat(X)
        V = 0.2 * jax.random.normal(jax.random.PRNGKey(seed + 10), (n, 2))
        U = np.asarray(net.flat_to_state(Z, V)[1])
        for i in range(n):
            S = net.information_set(i, 5, X)
            sizes.add(len(S))
            u = np.asarray(agent(ctrl.view(i, S, Z, V, capacity=n)))
            np.testing.assert_allclose(u, U[i], rtol=1e-10, atol=1e-10)
    if mode == "approximate":
        assert len(sizes) > 1  # memberships changed, and the capacity stayed
    assert agent._cache_size() == 1  # type: ignore[attr-defined]  # one compile for all of them


def test_agent_flat_state_equals_network_rows() -> None:
    n = 5
    net = fs.Network(planar_quadrotor(), n=n, coupling=downwash_coupling(torque=True))
    ctrl = fs.FlatnessController(net)
    X = _formation(n, 3)
    Z = np.asarray(net.state_to_flat(X))
    anc = net.ancestors(X)
    fn = jax.jit(ctrl.agent_flat_state)
    for i in range(n):
        view = ctrl.view(i, anc[i], X, jnp.zeros((n, 2)), capacity=n)
        np.testing.assert_allclose(np.asarray(fn(view)), Z[i], rtol=1e-10, atol=1e-10)


def test_agent_step_needs_a_pairwise_model() -> None:
    net = random_network(0, n=3, relative_degree=2, block_dim=1)
    ctrl = fs.FlatnessController(net)
    view = ctrl.view(0, [0], jnp.zeros((3, 2, 1)), jnp.zeros((3, 1)), capacity=3)
    with pytest.raises(fs.StructureError, match=r"per-agent evaluation needs a pairwise coupling"):
        ctrl.agent_input(view)
    with pytest.raises(fs.FlatswarmError, match=r"capacity is 1; use a capacity of at least 2"):
        ctrl.view(1, [0, 1], jnp.zeros((3, 2, 1)), jnp.zeros((3, 1)), capacity=1)


def test_controller_step_is_algorithm_one() -> None:
    """step() = Ψ(Z, v_ref − K(Z − Z_ref)) with Z = Λ_model(X), for a whole network."""
    n = 3
    net = fs.Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    ctrl = fs.FlatnessController(net)
    X = _formation(n, 1)
    Zr = net.state_to_flat(X) + 0.01
    Vr = 0.1 * jnp.ones((n, 2))
    obs = Observation(X)
    U, _, info = ctrl.step(ctrl.init(obs, 0.01), jnp.asarray(0.0), obs, (Zr, Vr))
    Z = net.state_to_flat(X)
    V = Vr - (Z - Zr).reshape(n, -1) @ ctrl.K.T
    np.testing.assert_allclose(np.asarray(info["V"]), np.asarray(V), atol=1e-12)
    np.testing.assert_allclose(np.asarray(U), np.asarray(net.flat_to_state(Z, V)[1]), atol=1e-10)
    # the in-loop communication sets are the information sets S^i_{r+1} minus the agent itself
    S = net.information_sets(X)[-1]
    np.testing.assert_array_equal(np.asarray(info["comm"]), S.sum(axis=1) - 1)
    assert int(np.asarray(info["comm"]).max()) == n - 1


def test_model_based_measurement_through_another_model() -> None:
    """A Nominal controller that measures through the exact model sees the downwash."""
    n = 3
    exact = fs.Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    nominal = fs.Network(planar_quadrotor(), n=n)
    X = _formation(n, 2)
    obs = Observation(X)
    own = fs.FlatnessController(nominal)
    seen = fs.FlatnessController(nominal, measurement=fs.ModelBased(exact))
    ref = (exact.state_to_flat(X), jnp.zeros((n, 2)))
    _, _, a = own.step(own.init(obs, 0.01), jnp.asarray(0.0), obs, ref)
    _, _, b = seen.step(seen.init(obs, 0.01), jnp.asarray(0.0), obs, ref)
    np.testing.assert_allclose(np.asarray(b["Z"]), np.asarray(ref[0]), atol=1e-12)
    assert np.abs(np.asarray(a["Z"]) - np.asarray(ref[0])).max() > 1e-4  # blind to downwash
    # A coupling alone is bound to the controller's own subsystems: the same measurement.
    by_cpl = fs.FlatnessController(nominal, measurement=fs.ModelBased(downwash_coupling()))
    _, _, c = by_cpl.step(by_cpl.init(obs, 0.01), jnp.asarray(0.0), obs, ref)
    np.testing.assert_array_equal(np.asarray(c["Z"]), np.asarray(b["Z"]))
    with pytest.raises(fs.FlatswarmError, match=r"takes a Network, a Coupling or None"):
        fs.ModelBased("exact")  # type: ignore[arg-type]


def test_api_mistakes_get_one_clear_error() -> None:
    """Mistakes a new user made on a fresh clone, each now a one-line FlatswarmError."""
    quad = planar_quadrotor()
    with pytest.raises(fs.ShapeError, match=r"f̄_2\) reads params\['mass'\], which the param"):
        fs.Network(quad, n=2, params={"inertia": np.ones(2), "L": np.ones(2)})
    net4 = fs.Network(quad, n=4)
    net3 = fs.Network(quad, n=3)
    ctrl = fs.FlatnessController(net3)
    Z = jnp.zeros((3, 4, 2))

    def ref(t: jax.Array) -> tuple[jax.Array, jax.Array]:
        return jnp.zeros((4, 4, 2)), jnp.zeros((4, 2))

    res = fs.simulate(net3, ctrl, jnp.zeros((3, 4, 2)).at[:, 2, 0].set(9.81),
                      lambda t: (Z, jnp.zeros((3, 2))), t1=0.02, dt=0.01, record=False)  # fmt: skip
    assert res.states is None and res.comm is None and res.outputs.shape == (2, 3, 2)
    with pytest.raises(fs.FlatswarmError, match=r"record must be a Record, True or False"):
        fs.simulate(net3, ctrl, jnp.zeros((3, 4, 2)), ref, t1=0.02, dt=0.01, record="all")  # type: ignore[arg-type]
    with pytest.raises(fs.ShapeError, match=r"controller's model has state shape .* \(3, 4, 2\)"):
        fs.simulate(net4, ctrl, jnp.zeros((4, 4, 2)), ref, t1=0.1, dt=0.01)
    with pytest.raises(
        fs.ShapeError, match=r"must return \(Z_ref .* got \(\(3, 4, 2\), \(3, 2\)\)"
    ):
        fs.simulate(net4, fs.FlatnessController(net4), jnp.zeros((4, 4, 2)),
                    lambda t: (Z, jnp.zeros((3, 2))), t1=0.1, dt=0.01)  # fmt: skip
    with pytest.raises(fs.ShapeError, match=r"members of agent 1 must be indices in 0..2, got 7"):
        ctrl.view(1, [0, 1, 7], Z, jnp.zeros((3, 2)), capacity=3)
    with pytest.raises(fs.ShapeError, match=r"agent i must be an index in 0..2, got 9"):
        ctrl.view(9, [0], Z, jnp.zeros((3, 2)), capacity=3)
    with pytest.raises(fs.ShapeError, match=r"Z must have shape \(N, r, m\) = \(3, 4, 2\)"):
        ctrl.view(1, [0, 1], jnp.zeros((3, 3)), jnp.zeros((3, 2)), capacity=3)
    flat = fs.Coupling(pair=lambda xj, xi, pj, pi: jnp.zeros(8), structure="strong", name="flat")
    with pytest.raises(
        fs.ShapeError, match=r"flat: pair\(x_j, x_i, p_j, p_i\) must return shape \(r, m\)"
    ):
        fs.Network(quad, n=2, coupling=flat)


@pytest.mark.parametrize(
    ("r", "m", "q", "rr"), [(4, 2, 100.0, 1.0), (2, 1, 1e-3, 1e3), (3, 3, 1e4, 0.5)]
)
def test_flat_lqr_gain_is_python_controls(r: int, m: int, q: float, rr: float) -> None:
    """The SciPy Riccati gain is control.lqr's, bit for bit (python-control stays out of a
    vehicle's process, which never draws)."""
    import control

    from flatswarm.control import brunovsky

    A, B = brunovsky(r, m)
    K, _, _ = control.lqr(A, B, q * np.eye(r * m), rr * np.eye(m))
    np.testing.assert_array_equal(flat_lqr_gain(r, m, LQRWeights(q, rr)), np.asarray(K))
