"""Faults (noisy sensors, lost messages), traced plant parameters and the robustness Monte Carlo.

Light: N = 2 or 3 over 0.5 s; the study itself runs one axis and one controller here, the whole
quick study at N = 4 (and its golden σ = 0 numbers) only under ``slow``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flatswarm import FlatswarmError, Network, simulate
from flatswarm.control import (
    AccelerometerObserver,
    AgentView,
    FlatnessController,
    LossyLinks,
    ModelBased,
    NoisySensor,
    Observation,
)
from flatswarm.experiments import Scenario, controller, initial_state, plant_network, reference
from flatswarm.experiments._robustness import format_robustness, plot_robustness, run_robustness
from flatswarm.model._flatmap import build_flat_outputs
from flatswarm.systems import QuadrotorParams, downwash_coupling, planar_quadrotor

SC = Scenario(vehicles=3, duration=0.5, controller="exact")
TINY = Scenario(vehicles=2, duration=0.5)
KEY = jax.random.PRNGKey(7)
#: The paper's sensor-measurement e_pos at N = 4 (simulate, default scenario).
GOLDEN_SENSOR = {
    "nominal": 0.0021989987034073525,
    "approximate": 0.009949111702692016,
    "exact": 1.8709515884790453e-05,
}


@pytest.fixture(scope="module")
def loop() -> dict[str, Any]:
    plant = plant_network(SC)
    return {"plant": plant, "x0": initial_state(SC, plant), "ref": reference(SC)}


def _run(loop: dict[str, Any], ctrl: Any) -> Any:
    return simulate(loop["plant"], ctrl, loop["x0"], loop["ref"], t1=SC.duration, dt=SC.dt,
                    record=True)  # fmt: skip


# -- message loss ----------------------------------------------------------------------------
def test_zero_loss_reproduces_the_fault_free_run(loop: dict[str, Any]) -> None:
    base = controller(SC)
    lossy = _run(loop, LossyLinks(base, 0.0, KEY))
    per_agent = _run(loop, replace(base, per_agent=True))
    assert np.array_equal(lossy.states, per_agent.states)
    assert np.array_equal(lossy.inputs, per_agent.inputs)
    whole = _run(loop, base)
    np.testing.assert_allclose(lossy.states, whole.states, rtol=1e-12, atol=1e-12)
    assert lossy.messages is not None and lossy.messages.sum() > 0  # comm passed through


def test_lost_messages_use_the_held_values(loop: dict[str, Any]) -> None:
    """At a loss close to 1 nothing arrives after step 0: u^i reads the others' step-0 (z, v)."""
    base = controller(SC)
    x0 = loop["x0"]
    x1 = x0.at[:, 0].add(jnp.array([[0.01, -0.02], [0.03, 0.01], [-0.02, 0.02]]))
    x1 = x1.at[:, 1].add(0.05)
    ref, dt = loop["ref"], SC.dt
    lossy = LossyLinks(base, 1.0 - 1e-9, KEY)
    step = jax.jit(lossy.step)
    c = lossy.init(Observation(x0), dt)
    U0, c, info0 = step(c, 0.0, Observation(x0), ref(0.0))
    U1, c, info1 = step(c, dt, Observation(x1), ref(dt))

    @jax.jit
    def expected(x0: jax.Array, x1: jax.Array) -> tuple[jax.Array, ...]:
        Z0, Z1 = base.flat_map(x0), base.flat_map(x1)
        V0, V1 = base.virtual_inputs(Z0, ref(0.0)), base.virtual_inputs(Z1, ref(dt))
        ids, mask = base.members(x1)
        own = ids == jnp.arange(SC.vehicles)[:, None]
        z = jnp.where(own[..., None, None], Z1[ids], Z0[ids])
        v = jnp.where(own[..., None], V1[ids], V0[ids])
        held = jax.vmap(base.agent_input)(AgentView(jnp.arange(SC.vehicles), ids, mask, z, v))
        fresh0, fresh1 = base.agent_inputs(x0, Z0, V0), base.agent_inputs(x1, Z1, V1)
        return held, fresh0, fresh1, jnp.sum(mask & ~own)

    held, fresh0, fresh1, others = expected(x0, x1)
    np.testing.assert_allclose(U0, fresh0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(U1, held, rtol=1e-12, atol=1e-12)
    assert not np.allclose(U1[1:], fresh1[1:], rtol=1e-9, atol=0)  # the held data mattered
    np.testing.assert_array_equal(U1[0], fresh1[0])  # the top vehicle has no ancestors
    assert int(info0["lost"]) == 0  # step 0 always delivers
    assert int(info1["lost"]) == int(others) > 0
    assert "comm" in info1 and "valid" in info1


# -- sensor noise ----------------------------------------------------------------------------
SENSOR = SC.with_(controller="nominal", measurement="sensor")


def _sensor(loop: dict[str, Any]) -> tuple[FlatnessController, Any]:
    base = controller(SENSOR)
    plant = loop["plant"]
    truth = build_flat_outputs(plant.subsystem, plant.coupling, 3)
    return base, jax.jit(lambda X: Observation(X, truth(X, plant.params, None)))


@pytest.fixture(scope="module")
def clean_sensor(loop: dict[str, Any]) -> Any:
    """The fault-free sensor run of ``SENSOR`` (its e_pos is ``experiments.simulate``'s)."""
    return _run(loop, controller(SENSOR))


def test_zero_noise_is_the_clean_sensor(loop: dict[str, Any]) -> None:
    base, observe = _sensor(loop)
    quiet = replace(base, measurement=NoisySensor(base.meas, (0.0, 0.0, 0.0), KEY))
    ref, dt = loop["ref"], SC.dt
    # One control step at a time, on the same observations: bit for bit.
    ca, cb = base.init(observe(loop["x0"]), dt), quiet.init(observe(loop["x0"]), dt)
    sa, sb = jax.jit(base.step), jax.jit(quiet.step)
    X = loop["x0"]
    for k in range(3):
        obs = observe(X.at[:, 0].add(0.01 * k))
        Ua, ca, _ = sa(ca, k * dt, obs, ref(k * dt))
        Ub, cb, _ = sb(cb, k * dt, obs, ref(k * dt))
        assert np.array_equal(Ua, Ub)
        assert np.array_equal(ca.measurement.xi, cb.measurement.inner.xi)
    # A whole compiled loop differs from the clean one by the rounding of a differently fused
    # program only: its e_pos is checked in the Monte Carlo test (σ = 0 row).


def test_one_noisy_reading_per_step(loop: dict[str, Any]) -> None:
    """flat_state and update of one step see the same reading; the next step draws anew."""
    base, observe = _sensor(loop)
    sensor = NoisySensor(base.meas, (1e-3, 2e-3, 3e-3), KEY)
    obs = observe(loop["x0"])
    state = sensor.init(obs, base.flat_map, SC.dt)
    Z = sensor.flat_state(state, obs, base.flat_map)
    reading = sensor.noisy(obs, state.step)
    assert reading.truth is not None and obs.truth is not None
    np.testing.assert_array_equal(Z[:, :3], reading.truth)
    assert not np.array_equal(reading.truth, obs.truth)
    V = base.virtual_inputs(Z, loop["ref"](0.0))
    nxt = sensor.update(state, obs, V, SC.dt)
    want = base.meas.update(state.inner, reading, V, SC.dt)
    np.testing.assert_array_equal(nxt.inner.xi, want.xi)
    assert int(nxt.step) == 1
    later = sensor.noisy(obs, nxt.step).truth
    assert later is not None and not np.array_equal(later, reading.truth)


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("loss", [1.0, -0.1, 1.5, float("nan"), "0.1", True])
def test_bad_loss_refused(loss: Any) -> None:
    with pytest.raises(FlatswarmError, match="'loss'"):
        LossyLinks(controller(TINY), loss, KEY)


@pytest.mark.parametrize("sigma", [(-1e-3, 0.0, 0.0), (float("nan"),) * 3, (), 0.1])
def test_bad_sigma_refused(sigma: Any) -> None:
    obs = AccelerometerObserver(measured=3)
    with pytest.raises(FlatswarmError, match="'sigma'"):
        NoisySensor(obs, sigma, KEY)


def test_noise_needs_a_measuring_sensor() -> None:
    with pytest.raises(FlatswarmError, match="AccelerometerObserver"):
        NoisySensor(ModelBased(), (1e-3,) * 3, KEY)
    with pytest.raises(FlatswarmError, match="measures only 2"):
        NoisySensor(AccelerometerObserver(measured=2), (1e-3,) * 3, KEY)


def test_lossy_links_refuse_too_many_agents() -> None:
    model = Network(planar_quadrotor(), n=1025, validate=False)
    with pytest.raises(FlatswarmError, match="1024"):
        LossyLinks(FlatnessController(model), 0.1, KEY)


def test_study_arguments_checked() -> None:
    with pytest.raises(FlatswarmError, match="'seeds'"):
        run_robustness(TINY, seeds=0)
    with pytest.raises(FlatswarmError, match="'axes'"):
        run_robustness(TINY, axes=("wind",))
    with pytest.raises(FlatswarmError, match="'controllers'"):
        run_robustness(TINY, controllers=("mpc",))


def test_quadrotor_params_take_traced_values() -> None:
    c3 = jax.vmap(lambda cd: QuadrotorParams(CD=cd).C3)(jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(c3, [0.5, 1.0])
    # The downwash takes traced C_D and ρ (through C3): the mismatch study's plant.
    xj = jnp.array([[0.1, 1.0], [0.0, 0.0], [9.81, 0.0], [0.0, 0.0]])
    xi = jnp.zeros((4, 2))
    pv = {"mass": 1.0, "inertia": 0.1, "L": 0.3}

    def force(cd: Any, rho: Any) -> jax.Array:
        cpl = downwash_coupling(QuadrotorParams(CD=cd, rho=rho))
        assert cpl.pair is not None
        return cpl.pair(xj, xi, pv, pv)

    traced = jax.vmap(force)(jnp.array([1.0, 1.4]), jnp.array([0.8, 1.2]))
    np.testing.assert_allclose(traced[1], force(1.4, 1.2), rtol=1e-14)
    assert float(traced[1, 1, 1]) < float(traced[0, 1, 1]) < 0  # more drag, more downwash
    half = QuadrotorParams(rho=jnp.asarray(0.5))  # type: ignore[arg-type]
    assert half.rho == 0.5  # a concrete scalar is checked like a float
    with pytest.raises(FlatswarmError, match="rho"):
        QuadrotorParams(rho=jnp.asarray(-1.0))  # type: ignore[arg-type]


# -- the Monte Carlo -------------------------------------------------------------------------
def test_monte_carlo_reproducible_and_noise_hurts(clean_sensor: Any) -> None:
    kw: dict[str, Any] = {
        "quick": True,
        "seeds": 4,
        "axes": ("noise",),
        "controllers": ("nominal",),
    }
    a = run_robustness(SENSOR, **kw)
    b = run_robustness(SENSOR, **kw)
    assert a["noise"] == b["noise"]  # bit for bit: every float compared exactly
    assert a["mismatch"] == [] and a["loss"] == []
    rows = a["noise"]
    assert {tuple(sorted(r)) for r in rows} == {
        ("controller", "e_pos_median", "e_pos_q1", "e_pos_q3", "failure_example", "failures",
         "measurement", "seeds", "sigma")
    }  # fmt: skip
    assert all(r["failures"] == 0 and r["seeds"] == 4 for r in rows)
    by = {r["sigma"]: r for r in rows}
    assert by[0.0]["e_pos_median"] == pytest.approx(clean_sensor.e_pos, rel=1e-12)
    assert by[0.0]["e_pos_q1"] == by[0.0]["e_pos_q3"]  # σ = 0: every seed the same run
    assert by[1e-2]["e_pos_median"] > by[1e-3]["e_pos_median"] > by[0.0]["e_pos_median"]
    assert by[1e-2]["e_pos_q3"] > by[1e-2]["e_pos_q1"]  # the seeds differ
    text = format_robustness(a)
    assert "noise: e_pos [m]" in text and "nominal" in text


@pytest.mark.slow
def test_quick_study_structure(tmp_path: Path) -> None:
    res = run_robustness(TINY, quick=True, seeds=4)
    assert set(res) == {"settings", "noise", "mismatch", "loss"}
    for axis, key in (("noise", "sigma"), ("mismatch", "mismatch"), ("loss", "loss")):
        assert {r["controller"] for r in res[axis]} == {"nominal", "approximate", "exact"}
        assert all(key in r for r in res[axis])
    rows = {(r["controller"], r["measurement"], r["mismatch"]): r for r in res["mismatch"]}
    lost = {(r["controller"], r["loss"]): r for r in res["loss"]}
    noise = {(r["controller"], r["sigma"]): r for r in res["noise"]}
    for kind in ("nominal", "approximate", "exact"):
        # the nominal plant under each measurement, built two ways
        for me, other in (("model", lost[kind, 0.0]), ("sensor", noise[kind, 0.0])):
            assert rows[kind, me, "none"]["e_pos_median"] == pytest.approx(
                other["e_pos_median"], rel=1e-9
            )
        assert rows[kind, "sensor", "all"]["e_pos_q3"] > rows[kind, "sensor", "all"]["e_pos_q1"]
    assert lost["nominal", 0.3] == {**lost["nominal", 0.0], "loss": 0.3}  # it sends nothing
    paths = plot_robustness(res, tmp_path)
    assert [p.name for p in paths] == [
        "robustness_noise.png", "robustness_mismatch.png", "robustness_loss.png"
    ]  # fmt: skip
    assert all(p.stat().st_size > 0 for p in paths)


@pytest.mark.slow
def test_zero_noise_gives_the_golden_sensor_numbers() -> None:
    res = run_robustness(Scenario(), quick=True, axes=("noise",))
    for r in res["noise"]:
        if r["sigma"] == 0.0:
            assert r["e_pos_median"] == pytest.approx(GOLDEN_SENSOR[r["controller"]], rel=1e-9)
            assert r["failures"] == 0 and r["seeds"] >= 64


# -- a Setup: the study on a user's factory ------------------------------------------------
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "your_own_network.py"


@pytest.fixture(scope="module")
def platoon() -> Any:
    import flatswarm as fs

    return fs.load_setup(f"{EXAMPLE}:setup", t1=0.3)


@pytest.fixture(scope="module")
def platoon_study(platoon: Any) -> dict[str, Any]:
    return run_robustness(setup=platoon, quick=True, seeds=3, sigmas=[0.0, 1e-2],
                          losses=[0.0, 0.3])  # fmt: skip


def _only(rows: list[dict[str, Any]], key: str, value: Any) -> dict[str, Any]:
    (row,) = [r for r in rows if r[key] == value]
    return row


def test_setup_mismatch_rows(platoon: Any) -> None:
    """Light: the mismatch axis alone. The unperturbed plant is simulate's run on every seed;
    drawn masses change it, the controller keeping its model's."""
    res = run_robustness(setup=platoon, seeds=2, axes=("mismatch",))
    nominal = simulate(platoon).e_pos
    clean = _only(res["mismatch"], "mismatch", "none")
    assert clean["e_pos_q1"] == clean["e_pos_q3"] == pytest.approx(nominal, rel=1e-12, abs=0)
    mass = _only(res["mismatch"], "mismatch", "mass")
    assert abs(mass["e_pos_median"] / nominal - 1) > 0.1 and mass["failures"] == 0
    assert res["noise"] == res["loss"] == [] and res["settings"]["measurement"] == {
        "mismatch": ["setup"]
    }


@pytest.mark.slow
def test_setup_study_clean_rows_are_the_nominal_run(
    platoon: Any, platoon_study: dict[str, Any]
) -> None:
    """σ = 0, loss = 0 and the unperturbed plant are simulate's runs, on every seed."""
    from flatswarm.experiments._robustness import noise_controller

    res = platoon_study
    nominal = simulate(platoon).e_pos
    clean = _only(res["mismatch"], "mismatch", "none")
    assert clean["e_pos_q1"] == clean["e_pos_q3"] == pytest.approx(nominal, rel=1e-12, abs=0)
    no_loss = _only(res["loss"], "loss", 0.0)  # LossyLinks runs the per-agent Ψ
    assert no_loss["e_pos_q1"] == no_loss["e_pos_q3"] == pytest.approx(nominal, rel=1e-9)
    # The platoon measures by its model: the noise rows run a sensor of all r derivatives.
    ctl, label = noise_controller(platoon)
    assert label == "sensor" and isinstance(ctl.meas, AccelerometerObserver)
    sensor = simulate(platoon.with_(controller=ctl)).e_pos
    quiet = _only(res["noise"], "sigma", 0.0)
    assert quiet["measurement"] == "sensor"
    assert quiet["e_pos_q1"] == quiet["e_pos_q3"] == pytest.approx(sensor, rel=1e-12, abs=0)
    assert all(r["failures"] == 0 for a in ("noise", "mismatch", "loss") for r in res[a])


@pytest.mark.slow
def test_setup_study_faults_change_the_run(platoon: Any, platoon_study: dict[str, Any]) -> None:
    res = platoon_study
    nominal = simulate(platoon).e_pos
    mass = _only(res["mismatch"], "mismatch", "mass")  # the platoon's only named parameter
    assert abs(mass["e_pos_median"] / nominal - 1) > 0.1 and mass["e_pos_q1"] < mass["e_pos_q3"]
    noisy = _only(res["noise"], "sigma", 1e-2)
    assert noisy["e_pos_median"] > 1.1 * nominal
    s = res["settings"]
    assert s["controllers"] == [platoon.name] and "scenario" not in s
    assert s["grids"]["mismatch"] == ["none", "mass"] and "mass" in s["mismatch_note"]
    assert s["mismatch_x0"].startswith("the perturbed plant's flat map")
    assert platoon.name in format_robustness(res)
    import json

    json.loads(json.dumps(res, allow_nan=False))


def test_mismatch_plan_names_and_fallback() -> None:
    from types import SimpleNamespace

    from flatswarm.experiments._robustness import ALL_FLOAT, MISMATCH_OTHER, mismatch_plan

    quad = SimpleNamespace(params={"mass": jnp.ones(3), "inertia": jnp.ones(3)})
    cases, ranges, _ = mismatch_plan(quad)  # type: ignore[arg-type]
    assert list(cases) == ["none", "mass"] and cases["mass"] == (False, True)
    assert ranges == (0.0, 0.1)
    # No such names: every float leaf, the row label says so; integer leaves are left alone.
    other = SimpleNamespace(params={"k": jnp.ones(3), "idx": jnp.arange(3)})
    cases, ranges, note = mismatch_plan(other)  # type: ignore[arg-type]
    assert list(cases) == ["none", ALL_FLOAT] and cases[ALL_FLOAT] == (False, True)
    assert ranges == (0.0, MISMATCH_OTHER) and "every float leaf" in note
    with pytest.raises(FlatswarmError, match=r"params\['mass'\] must be a float"):
        mismatch_plan(SimpleNamespace(params={"mass": jnp.arange(3)}))  # type: ignore[arg-type]
    with pytest.raises(FlatswarmError, match="params is empty"):
        mismatch_plan(SimpleNamespace(params=None))  # type: ignore[arg-type]


def test_setup_study_refuses_a_bad_setup(platoon: Any) -> None:
    lossy = platoon.with_(controller=LossyLinks(platoon.controller, 0.1, KEY))
    with pytest.raises(
        FlatswarmError, match=r"Setup\.controller must be a FlatnessController"
    ) as e:
        run_robustness(setup=lossy, seeds=1)
    assert "LossyLinks" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(FlatswarmError, match="not both"):
        run_robustness(TINY, setup=platoon, seeds=1)
    with pytest.raises(FlatswarmError, match="'controllers'"):
        run_robustness(setup=platoon, seeds=1, controllers=("exact",))


def test_setup_study_without_mismatch_reads_no_parameters(platoon: Any) -> None:
    """Loss alone on a Setup: its parameters are not read, nor a mismatch grid made."""
    res = run_robustness(setup=platoon, seeds=1, axes=("loss",), losses=[0.0])
    assert res["mismatch"] == [] and res["settings"]["mismatch_x0"] is None
    assert res["loss"][0]["e_pos_median"] == pytest.approx(simulate(platoon).e_pos, rel=1e-9)
