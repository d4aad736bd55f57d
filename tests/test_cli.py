"""The command line: outputs, exit codes and messages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from flatswarm.cli import main


def test_demo_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--vehicles", "3"]) == 0
    out = capsys.readouterr().out
    assert "vehicle 2: information set of Ψ = [0, 1, 2]" in out


def test_simulate_json(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["simulate", "--vehicles", "4", "--controller", "nominal", "--duration", "1", "--json"]
    assert main(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    obj = json.loads(last)
    assert {"e_pos", "e_max", "mean_comm_set"} <= set(obj)
    assert obj["mean_comm_set"] == 0.0
    assert 0 < obj["e_pos"] < obj["e_max"]


def test_simulate_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_text('vehicles = 3\ncontroller = "exact"\nduration = 0.5\n')
    assert main(["simulate", "--scenario", str(f), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert obj["scenario"]["vehicles"] == 3 and obj["e_pos"] < 1e-4


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--vehicles", "0"], "'vehicles'"),
        (["--controller", "pid"], "--controller"),
        (["--rho", "-1"], "'rho'"),
        (["--speed", "inf"], "--speed"),
        (["--duration", "-2"], "'duration'"),
        (["--cutoff", "0.5", "nan"], "--cutoff"),
        (["--scenario", "/no/such/file.toml"], "does not exist"),
    ],
)
def test_bad_input(args: list[str], field: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["simulate", *args]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err


def test_equal_altitude_scenario_rejected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "flat.toml"
    f.write_text("vehicles = 3\naltitudes = [2.0, 1.0, 1.0]\n")
    assert main(["simulate", "--scenario", str(f)]) == 2
    err = capsys.readouterr().err
    assert "'altitudes': vehicles 1 and 2 fly at the same altitude" in err
    f.write_text("vehicles = [3\n")
    assert main(["simulate", "--scenario", str(f)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_runtime_singularity_exit_three(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "close.toml"
    f.write_text("vehicles = 2\naltitudes = [1.01, 1.0]\nrho = 1000.0\nduration = 3.0\n")
    assert main(["simulate", "--scenario", str(f), "--json"]) == 3
    cap = capsys.readouterr()
    obj = json.loads(cap.out.strip().splitlines()[-1])
    assert "error" in obj and "vehicle 1" in obj["error"]
    assert cap.err.startswith("flatswarm: run failed:") and "Traceback" not in cap.err


def test_subprocess_exit_two_no_traceback() -> None:
    for args in (["simulate", "--vehicles", "-3"], ["demo", "--vehicles", "zero"]):
        proc = subprocess.run(
            [sys.executable, "-m", "flatswarm", *args], capture_output=True, text=True, check=False
        )
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        assert proc.stderr.startswith("flatswarm: error:")
