"""The command line: exit codes and messages."""

from __future__ import annotations

import subprocess
import sys

import pytest

from flatswarm.cli import main


def test_demo_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--vehicles", "3"]) == 0
    out = capsys.readouterr().out
    assert "vehicle 2: information set of Ψ = [0, 1, 2]" in out


def test_bad_input_exit_code_two_no_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "flatswarm", "demo", "--vehicles", "zero"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "--vehicles" in proc.stderr
    assert main(["demo", "--vehicles", "0"]) == 2
