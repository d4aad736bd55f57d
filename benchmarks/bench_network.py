"""Benchmark of Network construction (all probes) and of the residual guard's cost.

Targets (control-core issue): the first validated ``Network`` of the paper's N = 4 network in a
fresh process in ≤ 5 s; the guard's cost reported as a ratio of the checked call with and
without it.

Run: ``.venv/bin/python benchmarks/bench_network.py [--quick]``. Medians of repeats, side by side
in one process; construction is timed in fresh subprocesses, where nothing is compiled yet.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

import jax
import jax.numpy as jnp

import flatswarm as fs
from _timing import median_seconds
from flatswarm.systems import downwash_coupling, planar_quadrotor

FRESH = """
import time
t0 = time.perf_counter()
import flatswarm as fs
from flatswarm.systems import downwash_coupling, planar_quadrotor
t1 = time.perf_counter()
fs.Network(planar_quadrotor(), n={n}, coupling=downwash_coupling(torque={torque}))
t2 = time.perf_counter()
fs.Network(planar_quadrotor(), n={n}, coupling=downwash_coupling(torque={torque}))
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def fresh_construction(n: int, torque: bool, repeat: int) -> tuple[float, float, float]:
    """Medians of (import, first Network, second Network) [s], each in a fresh process."""
    runs = []
    for _ in range(repeat):
        out = subprocess.run(
            [sys.executable, "-c", FRESH.format(n=n, torque=torque)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        runs.append([float(v) for v in out.stdout.split()])
    imp, first, second = (statistics.median(col) for col in zip(*runs, strict=True))
    return imp, first, second


def in_process_construction(n: int) -> None:
    """Construction in this (warm) process: the cost a second network pays."""
    import time

    t0 = time.perf_counter()
    fs.Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    print(f"  N={n:3d} in this process (warm): {time.perf_counter() - t0:5.2f} s")


def guard_cost(n: int, repeat: int, number: int = 20) -> None:
    cpl = downwash_coupling(torque=True)
    guarded = fs.Network(planar_quadrotor(), n=n, coupling=cpl)
    bare = fs.Network(planar_quadrotor(), n=n, coupling=cpl, validate=False, guard=False)
    X = cpl.sampler(jax.random.PRNGKey(0), n, {})  # type: ignore[misc]
    Z = guarded.state_to_flat(X)
    V = 0.1 * jnp.ones((n, 2))
    for net in (guarded, bare):  # compile outside the timing
        net.flat_to_state(Z, V)
        net.state_to_flat(X)
    rows = {
        "flat_to_state, guard on": lambda: guarded.flat_to_state(Z, V),
        "flat_to_state, guard off": lambda: bare.flat_to_state(Z, V),
        "state_to_flat, guard on": lambda: guarded.state_to_flat(X),
        "state_to_flat, guard off": lambda: bare.state_to_flat(X),
        "pure_flat_to_state (no checks)": lambda: jax.block_until_ready(
            guarded.pure_flat_to_state(Z, V)
        ),
    }
    times = {k: median_seconds(f, number=number, repeat=repeat) for k, f in rows.items()}
    print(f"== checked maps, N = {n} quadrotors, exact downwash with torque (median per call)")
    for k, t in times.items():
        print(f"  {k:32s} {t * 1e6:9.1f} µs")
    for m in ("flat_to_state", "state_to_flat"):
        on, off = times[f"{m}, guard on"], times[f"{m}, guard off"]
        print(f"  guard cost of {m}: ×{on / off:.2f} ({(on - off) * 1e6:.0f} µs per call)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="one repeat, small sizes")
    args = ap.parse_args(argv)
    if args.quick:  # a smoke test of both parts, without fresh processes
        print("== Network construction (quick: warm process only)")
        in_process_construction(4)
        guard_cost(4, 1, number=3)
        return
    print("== Network construction in a fresh process (median of repeats; target ≤ 5 s)")
    for n, torque in ((4, False), (4, True), (10, False)):
        imp, first, second = fresh_construction(n, torque, 3)
        print(f"  N={n:3d} torque={torque!s:5s}: import {imp:5.2f} s, "
              f"first Network {first:5.2f} s, second {second:5.2f} s")  # fmt: skip
    guard_cost(4, 7)


if __name__ == "__main__":
    main()
