"""``fs.Setup``: one run description for every driver, its factories, its digest and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.cli import main
from flatswarm.experiments import Scenario, crossing_setup, scenario_setup, simulate
from flatswarm.simulation._setup import digest_mismatch

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = f"{ROOT / 'examples' / 'your_own_network.py'}:setup"


@pytest.fixture(scope="module")
def platoon() -> fs.Setup:
    return fs.load_setup(EXAMPLE, model="approximate", t1=1.0)


def test_simulate_a_setup_equals_the_spelled_out_run(platoon: fs.Setup) -> None:
    a = fs.simulate(platoon)
    st = platoon
    b = fs.simulate(st.plant, st.controller, st.x0, st.reference, t1=st.t1, dt=st.dt)
    assert a.e_pos == b.e_pos and a.e_pos > 1e-3  # the cut-off model leaves an error
    assert np.array_equal(a.e_pos_per_vehicle, b.e_pos_per_vehicle)
    with pytest.raises(fs.FlatswarmError, match="takes no controller"):
        fs.simulate(platoon, platoon.controller)
    with pytest.raises(fs.FlatswarmError, match="t1 and dt are the Setup's"):
        fs.simulate(platoon, t1=2.0)


def test_the_scenario_setup_is_the_scenario() -> None:
    sc = Scenario(vehicles=3, controller="exact", duration=0.5)
    st = scenario_setup(sc)
    assert st.source is not None and st.source.kwargs["vehicles"] == 3
    assert fs.simulate(st).e_pos == simulate(sc).e_pos
    # the source rebuilds it: the same digest from JSON-round-tripped arguments
    again = crossing_setup(**json.loads(json.dumps(dict(st.source.kwargs))))
    assert again.digest() == st.digest()
    assert fs.load_setup(st.source.factory, **dict(st.source.kwargs)).digest() == st.digest()


def test_digest_names_what_differs(platoon: fs.Setup) -> None:
    d = platoon.digest()
    assert set(d) == {"version", "shape", "x0", "plant", "controller", "reference", "source"}
    assert all(set(v) == {"hash", "numbers"} for v in d.values())
    assert json.loads(json.dumps(d)) == d  # it travels as JSON
    same = fs.load_setup(EXAMPLE, model="approximate", t1=1.0).digest()
    assert digest_mismatch(same, d) == []
    exact = fs.load_setup(EXAMPLE, model="exact", t1=1.0).digest()
    assert digest_mismatch(exact, d) == ["controller", "source"]
    longer = fs.load_setup(EXAMPLE, model="approximate", t1=2.0).digest()
    assert digest_mismatch(longer, d) == ["shape", "reference", "source"]
    moved = platoon.with_(x0=np.asarray(platoon.x0) + 1e-6).digest()
    assert digest_mismatch(moved, d) == ["x0"]
    # last bits that differ between processes do not count, nor does noise around zero
    noisy = np.asarray(platoon.x0) * (1 + 1e-15) + 1e-17
    assert digest_mismatch(platoon.with_(x0=noisy).digest(), d) == []
    heavier = fs.load_setup(EXAMPLE, model="approximate", t1=1.0)
    P = {"mass": heavier.plant.params["mass"] * (1 + 1e-7)}
    plant = fs.Network(heavier.plant.subsystem, n=5, coupling=heavier.plant.coupling, params=P)
    assert digest_mismatch(heavier.with_(plant=plant).digest(), d) == ["plant"]


@pytest.mark.parametrize(
    ("ref", "kwargs", "needle"),
    [
        ("nofile.py:setup", {}, "no such file"),
        ("examples/your_own_network.py", {}, "expected PATH.py:NAME"),
        ("examples/your_own_network.py:nothing", {}, "has no callable named 'nothing'"),
        ("examples/your_own_network.py:reference", {}, "refused its arguments"),
        ("examples/your_own_network.py:MODELS", {}, "has no callable"),
        ("flatswarm.nowhere:setup", {}, "cannot import module"),
        ("examples/your_own_network.py:setup", {"speed": 2}, "refused its arguments"),
        ("examples/your_own_network.py:setup", {"model": "psychic"}, "setup field 'model'"),
        ("flatswarm.experiments:scenario_of", {}, "must return a flatswarm Setup"),
    ],
)
def test_bad_factories_are_named(ref: str, kwargs: dict, needle: str) -> None:
    with pytest.raises(fs.FlatswarmError, match=needle):
        fs.load_setup(str(ROOT / ref) if ref.startswith("examples") else ref, **kwargs)


def test_set_values_are_toml_literals_else_strings() -> None:
    got = fs.parse_set(["n=4", "t=0.5", "on=true", "model=exact", "box=[1, 2]", 'name="a b"'])
    assert got == {"n": 4, "t": 0.5, "on": True, "model": "exact", "box": [1, 2], "name": "a b"}
    for bad, needle in (("novalue", "KEY=VALUE"), ("1x=2", "KEY=VALUE")):
        with pytest.raises(fs.FlatswarmError, match=needle):
            fs.parse_set([bad])
    with pytest.raises(fs.FlatswarmError, match="given twice"):
        fs.parse_set(["a=1", "a=2"])


def test_setup_checks_its_fields(platoon: fs.Setup) -> None:
    st = platoon
    with pytest.raises(fs.ShapeError, match=r"Setup.x0 must have shape"):
        fs.Setup(st.plant, st.controller, jnp.zeros((2, 2, 2)), st.reference, t1=1.0, dt=0.01)
    with pytest.raises(fs.FlatswarmError, match="must divide"):
        fs.Setup(st.plant, st.controller, st.x0, st.reference, t1=1.0, dt=0.3)
    with pytest.raises(fs.ShapeError, match=r"Setup\.plant must be a flatswarm Network"):
        fs.Setup("plant", st.controller, st.x0, st.reference, t1=1.0, dt=0.01)  # type: ignore[arg-type]
    with pytest.raises(fs.FlatswarmError, match="tracked"):
        st.with_(tracked=(5,))
    with pytest.raises(fs.NonFiniteError):
        st.with_(x0=np.full(np.shape(st.x0), np.nan))


def test_cli_simulate_and_compare_take_a_setup(capsys: pytest.CaptureFixture[str]) -> None:
    src = ["--setup", EXAMPLE, "--set", "model=exact", "--set", "t1=1.0", "--json"]
    assert main(["simulate", *src]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    direct = fs.simulate(fs.load_setup(EXAMPLE, model="exact", t1=1.0))
    assert sim["e_pos"] == pytest.approx(direct.e_pos, rel=1e-12)
    assert sim["setup"]["n"] == 5 and sim["steps"] == 100 and sim["mean_comm_set"] > 0
    assert main(["compare", *src, "--quiet"]) == 0
    cmp = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (row,) = cmp["rows"]
    assert row["model"] == "platoon, exact" and row["e_pos"] == pytest.approx(direct.e_pos)
    assert cmp["settings"]["nmpc"].startswith("left out")
    assert main(["simulate", "--setup", EXAMPLE, "--vehicles", "3"]) == 2
    err = capsys.readouterr().err
    assert "excludes the scenario options (--vehicles)" in err
