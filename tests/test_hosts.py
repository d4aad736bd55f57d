"""A swarm over two "hosts" on this machine: ``flatswarm world``, a second ``flatswarm router``,
and every vehicle started as its own ``flatswarm vehicle`` command, two on each router.

The lockstep flight must equal ``simulate`` to 1e-9 for the paper's three controllers and for a
user's factory; a vehicle built from another Setup is refused and the flight ends with exit 3.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import flatswarm as fs
from flatswarm.experiments import Scenario, simulate
from flatswarm.runtime._transport import free_endpoint

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = str(ROOT / "examples" / "your_own_network.py")
CMD = [sys.executable, "-m", "flatswarm"]
#: Bound on one flight, start-up included [s].
FLIGHT_S = 300


def _two_hosts(source: list[str], n: int, out: Path, vehicles: list[list[str]] | None = None,
               ) -> tuple[subprocess.CompletedProcess[str], list[int], list[str]]:  # fmt: skip
    """World on endpoint A (a router), a router on B joined to A, vehicles 0..n/2-1 on A and the
    rest on B, each its own command; returns the world's outcome, the vehicles' exit codes and
    their output."""
    a, b = free_endpoint(), free_endpoint()
    world = subprocess.Popen(
        [*CMD, "world", *source, "--listen", a, "--json", "--quiet", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    router = subprocess.Popen([*CMD, "router", "--listen", b, "--connect", a],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    cars = []
    for i in range(n):
        args = vehicles[i] if vehicles is not None else source
        cars.append(subprocess.Popen(
            [*CMD, "vehicle", *args, "--id", str(i), "--connect", a if i < n // 2 else b],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        ))  # fmt: skip
    try:
        w_out, w_err = world.communicate(timeout=FLIGHT_S)
        codes, logs = [], []
        for c in cars:
            o, _ = c.communicate(timeout=60)
            codes.append(c.returncode)
            logs.append(o)
    finally:
        for p in (world, router, *cars):
            if p.poll() is None:
                p.kill()
                p.wait()
    done = subprocess.CompletedProcess(world.args, world.returncode, w_out, w_err)
    return done, codes, logs


def _states(out: Path) -> np.ndarray:
    return np.load(out / "trajectories.npz")["states"]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["exact", "approximate", "nominal"])
def test_two_hosts_equal_simulate(controller: str, tmp_path: Path) -> None:
    sc = Scenario(vehicles=4, controller=controller, duration=1.0)
    src = ["--vehicles", "4", "--controller", controller, "--duration", "1"]
    world, codes, logs = _two_hosts(src, 4, tmp_path)
    assert world.returncode == 0, world.stderr
    assert codes == [0, 0, 0, 0], logs
    obj = json.loads(world.stdout.strip().splitlines()[-1])
    assert obj["lockstep_complete"] is True and obj["missing_reports"] == []
    ref = simulate(sc, record=True)
    assert np.max(np.abs(_states(tmp_path) - ref.states)) <= 1e-9
    assert obj["e_pos"] == pytest.approx(ref.e_pos, rel=1e-9)


@pytest.mark.slow
def test_two_hosts_fly_a_user_factory(tmp_path: Path) -> None:
    src = ["--setup", f"{EXAMPLE}:setup", "--set", "model=approximate", "--set", "t1=1.0"]
    world, codes, logs = _two_hosts(src, 5, tmp_path)  # the platoon has 5 vehicles
    assert world.returncode == 0, world.stderr
    assert codes == [0] * 5, logs
    ref = fs.simulate(fs.load_setup(f"{EXAMPLE}:setup", model="approximate", t1=1.0))
    obj = json.loads(world.stdout.strip().splitlines()[-1])
    assert obj["vehicles"] == 5 and obj["setup"]["source"]["kwargs"]["model"] == "approximate"
    assert obj["e_pos"] == pytest.approx(ref.e_pos, rel=1e-9)
    assert obj["lockstep_complete"] is True
    assert np.max(np.abs(_states(tmp_path) - np.asarray(ref.states))) <= 1e-9


def test_a_vehicle_with_another_setup_is_refused(tmp_path: Path) -> None:
    """The world flies model=exact; a vehicle built with model=approximate refuses, naming the
    parts that differ, and the world ends with exit 3 instead of flying."""
    a = free_endpoint()
    base = ["--setup", f"{EXAMPLE}:setup", "--set", "t1=0.5"]
    start = time.monotonic()
    world = subprocess.Popen(
        [*CMD, "world", *base, "--set", "model=exact", "--listen", a, "--json", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    car = subprocess.run(
        [*CMD, "vehicle", *base, "--set", "model=approximate", "--id", "0", "--connect", a],
        capture_output=True, text=True, timeout=FLIGHT_S,
    )  # fmt: skip
    try:
        w_out, w_err = world.communicate(timeout=120)
    finally:
        if world.poll() is None:
            world.kill()
            world.wait()
    assert car.returncode == 3, (car.stdout, car.stderr)
    line = car.stderr.strip().splitlines()[-1]
    assert "refused" in line and "controller" in line and "source" in line, line
    assert world.returncode == 3, w_err
    assert "vehicle 0 refused the flight" in w_err and "Traceback" not in w_err
    assert json.loads(w_out.strip().splitlines()[-1])["error"].startswith("vehicle 0 refused")
    assert time.monotonic() - start < 120
