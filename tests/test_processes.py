"""Simulation across processes on jax.distributed: ``simulate --processes P`` against one
process, the launcher's errors and failures, and the cluster options."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from flatswarm.cli import main
from flatswarm.simulation._processes import Processes, join

SMALL = ["--vehicles", "8", "--duration", "0.3"]


def _cli(args: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one device a process
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        [sys.executable, "-m", "flatswarm", *args], capture_output=True, text=True,
        check=False, timeout=300, env=env, **kw,
    )  # fmt: skip


def _last_json(stdout: str) -> dict[str, object]:
    lines = stdout.strip().splitlines()
    data = json.loads(lines[-1])
    assert isinstance(data, dict)
    return data


@pytest.mark.slow  # two runs of two processes each, compile included: ~1 min
@pytest.mark.parametrize("controller", ["approximate", "exact"])
def test_two_processes_equal_one(
    controller: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["simulate", *SMALL, "--controller", controller, "--json"]
    assert main(args) == 0
    one = _last_json(capsys.readouterr().out)
    out = tmp_path / "out"
    proc = _cli([*args, "--processes", "2", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1  # process 0's --json only, one object on the last line
    two = _last_json(proc.stdout)
    a, b = np.asarray(one["e_pos_per_vehicle"]), np.asarray(two["e_pos_per_vehicle"])
    assert a.shape == b.shape == (8,)
    assert float(np.max(np.abs(a - b))) <= 1e-12
    assert abs(float(one["e_pos"]) - float(two["e_pos"])) <= 1e-12  # type: ignore[arg-type]
    assert two["steps"] == 30
    saved = json.loads((out / "result.json").read_text())  # written by process 0
    assert np.max(np.abs(np.asarray(saved["e_pos_per_vehicle"]) - a)) <= 1e-12


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--processes", "0"], "--processes: must be in [1, 64], got 0"),
        (["--processes", "3"], "8 vehicles do not split into 3 equal slabs"),
        (
            [
                "--processes",
                "2",
                "--coordinator",
                "localhost:1234",
                "--num-processes",
                "3",
                "--process-id",
                "0",
            ],
            "--processes: excludes --coordinator",
        ),
        (
            ["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"],
            "coordinator must be HOST:PORT, got 'localhost'",
        ),
        (
            ["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "2"],
            "process_id must be an integer in [0, 2), got 2",
        ),
        (["--num-processes", "2"], "give coordinator, num_processes and process_id together"),
        (["--coordinator", "auto", "--process-id", "1"], "the cluster gives the process count"),
    ],
)
def test_bad_input_is_exit_two_in_one_line(
    extra: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", *SMALL, *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_bad_input_subprocess_exit_two() -> None:
    proc = _cli(["simulate", *SMALL, "--processes", "3", "--json"])
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "do not split into 3" in proc.stderr


FAILING = """
import jax
from flatswarm.experiments._setups import crossing_setup

def setup():
    if jax.process_index() == 1:
        raise ValueError("member one refuses")
    return crossing_setup(vehicles=8, duration=0.3)
"""


def test_a_failing_member_fails_the_run_in_one_line(tmp_path: Path) -> None:
    factory = tmp_path / "failing.py"
    factory.write_text(FAILING)
    proc = _cli(["simulate", "--setup", f"{factory}:setup", "--processes", "2", "--json"])
    assert proc.returncode == 4, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "process 1 of 2 failed (exit 4)" in proc.stderr
    assert "ValueError: member one refuses" in proc.stderr


def test_processes_options_checked() -> None:
    assert Processes().auto and not Processes("h:1", 2, 1).auto
    for bad in [("h:0", 2, 0), ("h:1", 0, 0), ("h:1", 2, -1), ("h:1", True, 0)]:
        with pytest.raises(Exception, match="processes: "):
            Processes(*bad)
    with pytest.raises(Exception, match="timeout_s must be"):
        Processes(timeout_s=0)


def test_join_after_computing_is_refused() -> None:
    # This process has computed: joining is refused in one named error (not XLA's abort).
    jax.numpy.zeros(1).block_until_ready()
    with pytest.raises(Exception, match="join the cluster before any JAX computation"):
        join(Processes("127.0.0.1:1", 2, 0, timeout_s=1))


CHUNKED = """
import json
import numpy as np
from flatswarm.experiments._setups import crossing_setup
from flatswarm.simulation._simulator import simulate
st = crossing_setup(vehicles=8, duration=0.3, controller="approximate")
a = simulate(st, shard=False)
b = simulate(st, shard=True, progress=lambda done, total: None)  # 20 chunks, one layout
print(json.dumps(float(np.max(np.abs(a.e_pos_per_vehicle - b.e_pos_per_vehicle)))))
"""


@pytest.mark.slow  # a subprocess with 4 host devices: ~40 s
def test_sharded_chunks_keep_their_layout() -> None:
    # The carry a chunk returns is laid out otherwise than init's; the next chunk takes it.
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    out = subprocess.run([sys.executable, "-c", CHUNKED], env=env, capture_output=True,
                         text=True, timeout=300, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) <= 1e-12
