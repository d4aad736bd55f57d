"""The test bed: scenario checks, the flat LQR, distributed evaluation of Ψ, and the loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import flatswarm as fs
from flatswarm.control import brunovsky, flat_lqr_gain
from flatswarm.experiments import Scenario, reference, simulate
from flatswarm.systems import downwash_coupling, planar_quadrotor


def test_lqr_gain_matches_care() -> None:
    K = flat_lqr_gain(4, 2)
    A, B = brunovsky(4, 2)
    P = scipy.linalg.solve_continuous_are(A, B, 100 * np.eye(8), np.eye(2))
    np.testing.assert_allclose(K, B.T @ P, rtol=1e-8, atol=1e-10)
    assert np.linalg.eigvals(A - B @ K).real.max() < 0
    # Decoupled per axis: x-gains never touch y.
    assert np.all(K[0, 1::2] == 0) and np.all(K[1, 0::2] == 0)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"vehicles": 0}, r"'vehicles' must be an integer >= 1"),
        ({"controller": "pid"}, r"'controller' must be one of exact, approximate, nominal"),
        ({"measurement": "gps"}, r"'measurement' must be one of model, sensor"),
        ({"speed": float("nan")}, r"'speed' must be finite"),
        ({"rho": -1.0}, r"'rho' must be >= 0"),
        ({"duration": 0.0}, r"'duration' must be > 0"),
        ({"cutoff": (0.5,)}, r"'cutoff' must be two numbers"),
        ({"cutoff": (0.5, -1.0)}, r"'cutoff' must be > 0"),
        ({"spacing": 0.0}, r"'spacing': vehicles 0 and 1 fly at the same altitude"),
        ({"altitudes": (3.0, 2.0, 2.0, 1.0)}, r"'altitudes': vehicles 1 and 2 fly at the same"),
        ({"altitudes": (3.0, 4.0, 2.0, 1.0)}, r"vehicle 1 is above vehicle 0"),
        ({"altitudes": (3.0, 2.0)}, r"'altitudes' needs 4 values"),
    ],
)
def test_scenario_rejects(changes: dict[str, object], match: str) -> None:
    with pytest.raises(fs.FlatswarmError, match=match):
        Scenario(**changes)  # type: ignore[arg-type]


def test_scenario_toml(tmp_path) -> None:
    good = tmp_path / "s.toml"
    good.write_text('vehicles = 6\ncontroller = "approximate"\ncutoff = [1.0, 2.0]\n')
    sc = Scenario.from_toml(good)
    assert (sc.vehicles, sc.controller, sc.cutoff) == (6, "approximate", (1.0, 2.0))
    assert Scenario.from_toml(good, vehicles=3).vehicles == 3
    bad = tmp_path / "bad.toml"
    bad.write_text("vehicles = 4\nwings = 2\n")
    with pytest.raises(fs.FlatswarmError, match=r"unknown field\(s\) wings"):
        Scenario.from_toml(bad)
    for text, match in (("altitudes = 5\n", "'altitudes' must be a list"),
                        ("scenario = 5\n", "'scenario' must be a table")):  # fmt: skip
        wrong = tmp_path / "wrong.toml"
        wrong.write_text(text)
        with pytest.raises(fs.FlatswarmError, match=match):
            Scenario.from_toml(wrong)
    broken = tmp_path / "broken.toml"
    broken.write_text("vehicles = = 4\n")
    with pytest.raises(fs.FlatswarmError, match=r"is not valid TOML"):
        Scenario.from_toml(broken)


def _crossing_state(n: int) -> jnp.ndarray:
    """Vehicles on the reference at the crossing t = T/2, trimmed by the exact flat map."""
    sc = Scenario(vehicles=n)
    Z, V = reference(sc)(jnp.asarray(2.4))
    net = fs.Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    return net.flat_to_state(Z, V)[0]


@pytest.mark.parametrize("mode", ["exact", pytest.param("approximate", marks=pytest.mark.slow)])
def test_psi_uses_only_the_information_set(mode: str) -> None:
    n = 6
    model = downwash_coupling(mode=mode, cutoff=(0.5, 2.5))  # type: ignore[arg-type]
    net = fs.Network(planar_quadrotor(), n=n, coupling=model)
    ctrl = fs.FlatnessController(net)
    agent = ctrl.jitted_agent_input()
    X = _crossing_state(n)
    Z = net.state_to_flat(X)
    V = 0.3 * jax.random.normal(jax.random.PRNGKey(0), (n, 2))
    U = np.asarray(net.flat_to_state(Z, V)[1])
    sizes = []
    for i in range(n):
        S = net.information_set(i, 5, X)
        sizes.append(len(S))
        # Vehicle i alone, from the data of its information set only, gets the same input.
        u_loc = np.asarray(agent(ctrl.view(i, S, Z, V, capacity=n)))
        np.testing.assert_allclose(u_loc, U[i], rtol=1e-12, atol=1e-12)
        # Perturbing any vehicle outside the set leaves u^i unchanged to the last bit.
        for j in sorted(set(range(n)) - set(S)):
            Zp = Z.at[j].add(0.05).at[j, 0, 0].add(0.1)
            Vp = V.at[j].add(1.0)
            Up = np.asarray(net.pure_flat_to_state(Zp, Vp)[1])
            assert np.array_equal(Up[i], U[i]), (i, j)
        # ...while perturbing a member does change it (unless it is i's own data only).
        for j in S:
            if j != i:
                Up = np.asarray(net.pure_flat_to_state(Z.at[j, 0, 0].add(0.02), V)[1])
                assert not np.array_equal(Up[i], U[i]), (i, j)
    assert max(sizes) > 1  # the crossing couples vehicles, or the test proves nothing
    if mode == "approximate":
        assert min(sizes) < n


def test_simulation_is_deterministic_and_reports_comm_sets() -> None:
    sc = Scenario(vehicles=4, controller="approximate", duration=1.0)
    a = simulate(sc)
    b = simulate(sc)  # a fresh trace and compile must give the same bits
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.comm.shape == (100, 4)
    # Vehicle 0 is the highest: nobody above it, so it never needs anyone.
    assert a.comm[:, 0].max() == 0
    # Vehicles 2 and 3 sit 2 m below their group mates, inside δ̄y = 2.5: one neighbour each.
    assert np.all(a.comm[:, 2:] >= 1)
    ex = simulate(sc.with_(controller="exact"))
    np.testing.assert_array_equal(ex.comm[0], [0, 1, 2, 3])  # every vehicle above
    nom = simulate(sc.with_(controller="nominal"))
    assert nom.comm.max() == 0


def test_result_saves_and_plots(tmp_path) -> None:
    import json

    from PIL import Image

    res = simulate(Scenario(vehicles=2, controller="nominal", duration=0.5))
    data = json.loads(res.save(tmp_path / "run.json").read_text())
    assert data["e_pos"] == res.e_pos
    assert len(data["series"]["outputs"]) == 50
    assert np.array_equal(np.asarray(data["series"]["states"]), res.states)  # save keeps states
    assert data["scenario"]["vehicles"] == 2
    with Image.open(res.plot(tmp_path / "run.png")) as im:
        assert im.format == "PNG" and im.size[0] > 500


def test_figure_of_many_agents_draws_a_sample() -> None:
    """Above MAX_DRAWN agents a figure draws that many, evenly spaced, and says so: a short run
    of 10⁶ vehicles keeps its series, and drawing them all took tens of minutes."""
    from flatswarm.simulation._result import MAX_DRAWN, SimulationResult, drawn

    assert drawn(5).tolist() == [0, 1, 2, 3, 4]
    idx = drawn(1000)
    assert idx.size == MAX_DRAWN and idx[0] == 0 and idx[-1] == 999
    K, N = 3, 200
    y = np.zeros((K, N, 2))
    res = SimulationResult(t=0.01 * np.arange(1, K + 1), outputs=y, references=y, inputs=y,
                           dt=0.01, error_sum=np.zeros(N), error_max=0.0, n=N)  # fmt: skip
    fig = res.figure()
    assert len(fig.axes[1].get_lines()) == MAX_DRAWN  # one error line per drawn agent
    assert fig._suptitle.get_text() == f"{MAX_DRAWN} of {N} agents drawn, evenly spaced by index"


def test_singular_runs_are_flagged() -> None:
    """The loop's first failures (step, agent) per check are named, earliest first."""
    from flatswarm.simulation._finish import _NEVER, CHECKS, _check_run

    plant = fs.Network(planar_quadrotor(), n=2, coupling=downwash_coupling(), validate=False)
    ctrl = fs.FlatnessController(plant)
    ts = 0.01 * np.arange(1, 4)

    def fails(**at: tuple[int, int]) -> dict[str, np.ndarray]:
        f = np.full((len(CHECKS), 2), _NEVER, np.int32)
        for name, (k, i) in at.items():
            f[CHECKS.index(name)] = (k, i)
        return {"acc:fail": f}

    _check_run(plant, ctrl, fails(), ts)  # fine
    with pytest.raises(fs.SingularityError, match=r"i=1 left the domain of downwash.*t=0.02 s"):
        _check_run(plant, ctrl, fails(domain=(1, 1)), ts)
    with pytest.raises(fs.SingularityError, match=r"i=1 left its region at t=0.02 s: thrust T > 0"):
        _check_run(plant, ctrl, fails(region=(1, 1)), ts)
    with pytest.raises(fs.NonFiniteError, match=r"i=1 is non-finite at t=0.02 s"):
        _check_run(plant, ctrl, fails(finite=(1, 1)), ts)
    with pytest.raises(
        fs.SingularityError, match=r"model downwash\(exact\) lost its acyclic order"
    ):
        _check_run(plant, ctrl, fails(order=(2, 0)), ts)
    # The domain is named first when it breaks at the same step as the divergence it causes.
    with pytest.raises(fs.SingularityError, match=r"i=0 left the domain"):
        _check_run(plant, ctrl, fails(finite=(1, 1), domain=(1, 0)), ts)


def test_thrust_through_zero_is_flagged() -> None:
    """A real run whose thrust crosses zero raises, naming the vehicle, instead of returning."""
    sc = Scenario(vehicles=2, altitudes=(1.01, 1.0), rho=1000.0, duration=3.0)
    with pytest.raises(fs.FlatswarmError, match=r"i=1"):
        simulate(sc)
