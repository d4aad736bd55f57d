"""One scenario type for every vehicle: the same fields, TOML reader, checks and result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import flatswarm as fs
from flatswarm.experiments import VEHICLES, CrossingResult, Scenario

SYSTEMS = tuple(VEHICLES)
COMMON = (
    "vehicles = 6\ncolumns = 3\nspacing = 1.5\ncolumn_spacing = 0.8\nstagger = 0.02\n"
    "speed = 0.5\nduration = 2.0\ndt = 0.02\ncutoff = [0.7, 2.0]\nrho = 1.1\nlqr_q = 50.0\n"
    'ordering = "altitude"\nplant_reach = [3.0, 5.0]\n'
)


def _toml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("system", SYSTEMS)
def test_the_same_toml_fields_load_for_every_system(tmp_path: Path, system: str) -> None:
    sc = Scenario.from_toml(_toml(tmp_path, f'[scenario]\nsystem = "{system}"\n{COMMON}'))
    assert sc.system == system and sc.vehicle is VEHICLES[system]
    assert (sc.vehicles, sc.columns, sc.layers, sc.spacing, sc.column_spacing) == (
        6,
        3,
        2,
        1.5,
        0.8,
    )
    assert (sc.cutoff, sc.plant_reach, sc.ordering, sc.steps) == (
        (0.7, 2.0),
        (3.0, 5.0),
        "altitude",
        100,
    )
    # the same file at the top level, the system as an override
    assert Scenario.from_toml(_toml(tmp_path, COMMON), system=system) == sc
    d = sc.to_dict()
    assert d["system"] == system and Scenario(**d) == sc  # round trip


def test_defaults_are_the_vehicles() -> None:
    planar, q3 = Scenario(), Scenario(system="quadrotor3d")
    assert (planar.columns, planar.cutoff, planar.turn, planar.nodes) == (1, (0.5, 2.5), None, None)
    assert (q3.columns, q3.cutoff, q3.turn, q3.nodes) == (2, (1.0, 2.5), 90.0, 48)
    assert "turn" not in planar.to_dict() and "torque" not in q3.to_dict()


@pytest.mark.parametrize("system", SYSTEMS)
@pytest.mark.parametrize(
    ("line", "words"),
    [
        ("column_spacing = -1.0", "scenario field 'column_spacing' must be >= 0"),
        ("vehicles = 0", "scenario field 'vehicles' must be an integer"),
        ("dt = 0.03", r"scenario field 'dt' \(0.03\) must divide 'duration'"),
        ('controller = "best"', "scenario field 'controller' must be one of"),
        ("per_layer = 2", r"unknown field\(s\) per_layer \(now 'columns'\)"),
        ("lane_spacing = 2.0", r"unknown field\(s\) lane_spacing \(now 'column_spacing'\)"),
    ],
)
def test_a_bad_field_is_named_for_every_system(
    tmp_path: Path, system: str, line: str, words: str
) -> None:
    with pytest.raises(fs.FlatswarmError, match=words):
        Scenario.from_toml(_toml(tmp_path, f'[scenario]\nsystem = "{system}"\n{line}\n'))


def test_top_level_keys_beside_the_table_are_refused_alike(tmp_path: Path) -> None:
    """The 3D reader used to take top-level keys beside [scenario]; now both refuse them with one
    message."""
    msgs = set()
    for system in SYSTEMS:
        path = _toml(tmp_path, f'speed = 2.0\n[scenario]\nsystem = "{system}"\nvehicles = 2\n')
        with pytest.raises(fs.FlatswarmError, match="top-level key 'speed' beside a") as exc:
            Scenario.from_toml(path)
        msgs.add(str(exc.value))
    assert len(msgs) == 1


def test_fields_of_another_vehicle_and_unknown_systems_are_refused() -> None:
    for kw in (
        {"torque": True},
        {"measurement": "sensor"},
        {"capacity": 8},
        {"climbs": ((0, 0.1, 0.0, 1.0),)},
    ):
        with pytest.raises(fs.FlatswarmError, match="not available with system 'quadrotor3d'"):
            Scenario(system="quadrotor3d", **kw)  # type: ignore[arg-type]
    with pytest.raises(
        fs.FlatswarmError, match="scenario field 'turn' is not available with system 'planar'"
    ):
        Scenario(turn=45.0)
    with pytest.raises(fs.FlatswarmError, match="'system' must be one of planar, quadrotor3d"):
        Scenario(system="boat")
    assert Scenario(system="quadrotor3d", measurement="model", torque=False).torque is False


def _synthetic(sc: Scenario) -> CrossingResult:
    """A run of ``sc`` whose outputs sit 0.01 off the reference in every coordinate."""
    K, N, m = 10, sc.vehicles, sc.vehicle.outputs
    t = np.arange(1, K + 1) * 0.1
    y = np.linspace(0.0, 1.0, K * N * m).reshape(K, N, m)
    res = fs.SimulationResult(
        t=t, outputs=y + 0.01, references=y, inputs=np.zeros((K, N, m)), dt=0.1,
        channels={"downwash": -0.1 * np.ones((K, N)), "thrust": np.ones((K, N))},
        tracked=sc.vehicle.tracked,
    )  # fmt: skip
    return CrossingResult(sc, res)


def test_result_accessors_are_the_same_for_every_system() -> None:
    runs = {s: _synthetic(Scenario(system=s)) for s in SYSTEMS}
    keys = []
    for system, run in runs.items():
        d = run.scenario.vehicle.position
        assert run.positions.shape == run.references.shape == (10, 4, d)
        assert run.errors.shape == (10, 4) and run.e_pos_per_vehicle.shape == (4,)
        assert run.e_pos == pytest.approx(0.01 * np.sqrt(d), rel=1e-12)
        assert run.e_max == pytest.approx(0.01 * np.sqrt(d), rel=1e-12)
        assert run.thrust.shape == run.downwash.shape == (10, 4)
        summary = run.summary()
        assert summary["system"] == system and summary["scenario"] == run.scenario.to_dict()
        keys.append(set(summary) - {"yaw_error_max"})
    assert keys[0] == keys[1]
    assert runs["planar"].yaw_error_max is None
    assert runs["quadrotor3d"].yaw_error_max == pytest.approx(0.01, rel=1e-12)
