"""The flat-space disturbance observer: gains, checks, the estimate, and what it buys."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.cli import main
from flatswarm.control import (
    DisturbanceObserver,
    DisturbanceState,
    FlatnessController,
    ModelBased,
    Observation,
)
from flatswarm.experiments import Scenario, crossing_setup, observed_setup, scenario_setup
from flatswarm.systems import planar_quadrotor

#: The paper's N = 4 crossing without an observer (model measurement), as the repository gives.
PAPER = {"exact": 8.2363443662275e-06, "approximate": 0.024023779108426957,
         "nominal": 0.057708588809484235}  # fmt: skip


def test_gains_place_every_pole_at_exp_minus_bandwidth_dt() -> None:
    for r, q, order in ((4, 2, 1), (4, 3, 1), (4, 2, 2), (2, 1, 3)):
        do = DisturbanceObserver(30.0, order=order)
        g = do.design(r, q, 0.01)
        n = do.size(r, q)
        assert g.Phi.shape == (n, n) and g.Gamma.shape == (n,) and g.M.shape == (n,)
        C = np.zeros(n)
        C[0] = 1.0
        L = np.asarray(g.Phi) @ np.asarray(g.M)
        poly = np.poly(np.asarray(g.Phi) - np.outer(L, C))  # characteristic polynomial
        want = np.poly(np.full(n, math.exp(-0.3)))
        np.testing.assert_allclose(poly, want, atol=1e-9)


def test_bad_settings_raise_one_clear_error() -> None:
    with pytest.raises(fs.FlatswarmError, match=r"bandwidth must be a positive number"):
        DisturbanceObserver(0.0)
    with pytest.raises(fs.FlatswarmError, match=r"order must be an integer in 1..4"):
        DisturbanceObserver(10.0, order=0)
    with pytest.raises(fs.FlatswarmError, match=r"'measured' must be an integer >= 1"):
        DisturbanceObserver(10.0, measured=0)
    with pytest.raises(fs.FlatswarmError, match=r"'warmup' must be a number of seconds"):
        DisturbanceObserver(10.0, warmup=-1.0)
    with pytest.raises(fs.FlatswarmError, match=r"'start' must be one of steady, measurement"):
        DisturbanceObserver(10.0, start="cold")
    with pytest.raises(fs.FlatswarmError, match=r"needs bandwidth·dt <= 1 \(at most 100 rad/s\)"):
        DisturbanceObserver(150.0).design(4, 2, 0.01)
    with pytest.raises(fs.FlatswarmError, match=r"measures 5 flat derivatives, but .* r = 4"):
        DisturbanceObserver(10.0, measured=5).design(4, 5, 0.01)
    net = fs.Network(planar_quadrotor(), n=2)
    with pytest.raises(fs.ShapeError, match=r"disturbance must be a DisturbanceObserver"):
        FlatnessController(net, disturbance=30.0)  # type: ignore[arg-type]
    with pytest.raises(fs.FlatswarmError, match=r"scenario field 'disturbance_observer'"):
        Scenario(disturbance_observer=-1.0)
    with pytest.raises(fs.FlatswarmError, match=r"'disturbance_observer' \(200.0\) must be <= 1"):
        Scenario(disturbance_observer=200.0)


def test_estimates_a_constant_disturbance_on_an_exact_chain() -> None:
    """A sampled chain y⁽⁴⁾ = v + d (v = 0): ξ → (ẏ, ÿ, y⃛, d) to round-off."""
    do = DisturbanceObserver(40.0)
    dt, d = 0.01, 0.7
    g = do.design(4, 2, dt)
    # the true extended chain (y, ẏ, ÿ, y⃛, d) sampled exactly at dt
    from scipy.linalg import expm

    A = np.eye(5, k=1)
    F = expm(A * dt)
    x = np.array([0.0, 0.1, 0.0, 0.0, d])
    xi = np.asarray(do.agent_init(jnp.zeros((4, 1)), 2))
    for _ in range(300):
        z = x[:4, None]
        _, dh, xf = do.agent_correct(jnp.asarray(xi), jnp.asarray(0.0), jnp.asarray(z), 2, g)
        xi = np.asarray(do.agent_predict(xf, jnp.zeros(1), g))
        x = F @ x
    np.testing.assert_allclose(float(dh[0]), d, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(xf)[:3, 0], z[1:, 0], rtol=1e-8, atol=1e-10)


def test_start_and_warmup() -> None:
    z = jnp.arange(8.0).reshape(4, 2)
    steady = DisturbanceObserver(10.0).agent_init(z, 2)
    np.testing.assert_array_equal(np.asarray(steady), [[2, 3], [0, 0], [0, 0], [0, 0]])
    own = DisturbanceObserver(10.0, start="measurement").agent_init(z, 2)
    np.testing.assert_array_equal(np.asarray(own), [[2, 3], [4, 5], [6, 7], [0, 0]])
    # half-way through a warm-up: half the estimate's correction of z, half of d̂
    do = DisturbanceObserver(10.0, warmup=0.2)
    g = do.design(4, 2, 0.01)
    xi = jnp.asarray([[2.0, 3.0], [1.0, 1.0], [1.0, 1.0], [4.0, 4.0]])
    z_fb, d_hat, _ = do.agent_correct(xi, jnp.asarray(0.1), z, 2, g)
    np.testing.assert_allclose(np.asarray(z_fb[2:]), [[2.5, 3.0], [3.5, 4.0]])
    np.testing.assert_allclose(np.asarray(d_hat), [2.0, 2.0])


def test_state_travels_in_the_controller_state() -> None:
    net = fs.Network(planar_quadrotor(), n=3)
    ctl = FlatnessController(net, measurement=ModelBased(), disturbance=DisturbanceObserver(30.0))
    assert ctl.disturbance_measured == 2  # y and ẏ under the model measurement
    X = jnp.zeros((3, 4, 2)).at[:, 2, 0].set(9.81 * 0.5)
    st = ctl.init(Observation(X), 0.01)
    assert isinstance(st.disturbance, DisturbanceState)
    assert st.disturbance.xi.shape == (3, 4, 2) and st.disturbance.age.shape == (3,)
    ref = (jnp.zeros((3, 4, 2)), jnp.zeros((3, 2)))
    U, st2, info = jax.jit(ctl.step)(st, jnp.asarray(0.0), Observation(X), ref)
    assert U.shape == (3, 2) and np.all(np.isfinite(np.asarray(U)))
    np.testing.assert_allclose(np.asarray(st2.disturbance.age), 0.01)
    assert FlatnessController(net).init(Observation(X), 0.01).disturbance is None
    # one agent's step is the network's row
    z = info["Z"][1]
    v, (xi, _) = ctl.agent_disturbed_input(
        (st.disturbance.xi[1], st.disturbance.age[1]), z, ref[0][1], ref[1][1], st.disturbance.gains
    )
    np.testing.assert_allclose(np.asarray(v), np.asarray(info["V"][1]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(xi), np.asarray(st2.disturbance.xi[1]), atol=1e-12)
    with pytest.raises(fs.FlatswarmError, match=r"too high for dt = 0.1 s"):
        ctl.init(Observation(X), 0.1)


def test_scenario_field_and_setup_factory() -> None:
    sc = Scenario(disturbance_observer=40.0)
    assert sc.to_dict()["disturbance_observer"] == 40.0
    assert "disturbance_observer" not in Scenario().to_dict()  # runs without: unchanged dicts
    setup = scenario_setup(sc)
    assert isinstance(setup.controller.disturbance, DisturbanceObserver)
    assert setup.source is not None
    assert setup.source.load().controller.disturbance == DisturbanceObserver(40.0)
    wrapped = observed_setup("flatswarm.experiments:crossing_setup", 40.0, {"vehicles": 2})
    assert wrapped.controller.disturbance == DisturbanceObserver(40.0)
    assert wrapped.source is not None and wrapped.n == 2
    rebuilt = wrapped.source.load()  # what a vehicle's process rebuilds
    assert rebuilt.controller.disturbance == DisturbanceObserver(40.0) and rebuilt.n == 2
    assert rebuilt.source == wrapped.source


def test_cli_simulate_with_observer_scenario_and_setup(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["simulate", "--vehicles", "2", "--duration", "0.5", "--json"]
    assert main([*args, "--disturbance-observer", "40"]) == 0
    with_obs = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["simulate", "--setup", "flatswarm.experiments:crossing_setup", "--set",
                 "vehicles=2", "--set", "duration=0.5", "--disturbance-observer", "40",
                 "--json"]) == 0  # fmt: skip
    via_setup = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert via_setup["e_pos"] == pytest.approx(with_obs["e_pos"], rel=1e-12)
    assert main([*args, "--disturbance-observer", "500"]) == 2
    assert "disturbance_observer" in capsys.readouterr().err


# -- slow: the acceptance numbers -------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    ("controller", "bound"),
    [("approximate", 1e-3), ("nominal", 3e-3), ("exact", 2 * PAPER["exact"])],
)
def test_n4_model_measurement_with_observer_meets_the_issue(controller: str, bound: float) -> None:
    s = crossing_setup(controller=controller)
    base = fs.simulate(s).e_pos
    assert base == pytest.approx(PAPER[controller], rel=0, abs=1e-9)  # unchanged without it
    obs = replace(s.controller, disturbance=DisturbanceObserver(DEFAULT_BW))
    assert fs.simulate(replace(s, controller=obs)).e_pos <= bound


#: The bandwidth the docs recommend (docs/beyond.md).
DEFAULT_BW = 40.0


@pytest.mark.slow
@pytest.mark.parametrize("measurement", ["model", "sensor"])
def test_fly_with_observer_matches_simulate(measurement: str) -> None:
    from flatswarm.experiments import simulate
    from flatswarm.runtime import fly

    sc = Scenario(vehicles=3, controller="approximate", measurement=measurement, duration=1.0,
                  disturbance_observer=DEFAULT_BW)  # fmt: skip
    res = fly(scenario_setup(sc))
    ref = simulate(sc, record=True)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert res.e_pos == pytest.approx(ref.e_pos, rel=1e-9)


@pytest.mark.slow
def test_robustness_mass_row_with_observer() -> None:
    from flatswarm.experiments import run_robustness

    res = run_robustness(Scenario(disturbance_observer=DEFAULT_BW), axes=("mismatch",))
    rows = [r for r in res["mismatch"] if r["measurement"] == "model" and r["mismatch"] == "mass"]
    assert len(rows) == 3
    for row in rows:
        assert row["seeds"] == 64 and row["failures"] == 0
        assert row["e_pos_median"] <= 1e-2
