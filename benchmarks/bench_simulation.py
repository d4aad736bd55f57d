"""Benchmark of the closed loop and of ``flatswarm reproduce`` (issue 3).

Targets: a full ``flatswarm reproduce`` in ≤ 60 s wall time on the 2-core machine, compilation
included; under 10 µs per vehicle-step in the vectorized simulator (the authors' earlier Python
flatness controller took 3.28 ms per vehicle-step).

Run: ``.venv/bin/python benchmarks/bench_simulation.py [--quick] [--skip-reproduce]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

import jax

import flatswarm as fs
from flatswarm.experiments import Scenario, controller, initial_state, plant_network, reference

AUTHORS_MS_PER_VEHICLE_STEP = 3.28


def per_vehicle_step(sc: Scenario, repeat: int) -> tuple[float, float]:
    """(compile + first run [s], median run time per vehicle-step [s]) of the jitted loop."""
    plant = plant_network(sc)
    ctrl, ref, x0 = controller(sc), reference(sc), initial_state(sc)
    rec = fs.Record(states=False, comm=False)
    run = jax.jit(lambda x0: fs.rollout(plant, ctrl, x0, ref, steps=sc.steps, dt=sc.dt, record=rec))
    t0 = time.perf_counter()
    jax.block_until_ready(run(x0))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(run(x0))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times) / (sc.steps * sc.vehicles)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    ap.add_argument("--skip-reproduce", action="store_true", help="do not time reproduce")
    args = ap.parse_args(argv)
    sizes = (4,) if args.quick else (4, 10, 32, 100)
    print("== closed loop, T = 5 s, τ = 0.01 s (500 steps); median of repeats")
    print(f"   authors' Python flatness controller: {AUTHORS_MS_PER_VEHICLE_STEP} ms/vehicle-step")
    for ctrl in ("nominal", "approximate", "exact"):
        for n in sizes:
            first, pvs = per_vehicle_step(
                Scenario(vehicles=n, controller=ctrl), 3 if args.quick else 5
            )
            print(
                f"  {ctrl:11s} N={n:3d}: {pvs * 1e6:7.2f} µs per vehicle-step"
                f"  (×{AUTHORS_MS_PER_VEHICLE_STEP * 1e-3 / pvs:7.0f} faster than 3.28 ms)"
                f"  compile+first run {first:5.2f} s"
            )
    if not args.skip_reproduce:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "flatswarm", "reproduce", "--out", out, "--no-progress"],
                check=True, capture_output=True,
            )  # fmt: skip
            wall = time.perf_counter() - t0
        print(f"== flatswarm reproduce (full, fresh process): {wall:.1f} s wall (target ≤ 60 s)")


if __name__ == "__main__":
    main()
