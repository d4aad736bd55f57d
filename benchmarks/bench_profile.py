"""Where a vehicle-step goes: a profile of the compiled closed loop by part, its floating-point
operations and bytes, and the ratio to what this machine's cores can do.

Scenario: the swarm-scale crossing, approximate, truncated plant, ``--spacing 2 --column-spacing 2``
(N = 10^5 by default), the loop of :func:`flatswarm.simulate`
composed as it composes it (``bench_scale.py``'s sizes: C = min(100, ⌈√N⌉)).

- **Profile.** A ``jax.profiler`` trace (host tracer only) of the compiled loop. Each kernel of
  the trace is an instruction of the compiled module; the ``jax.named_scope`` the simulator, the
  controller and the lists put around their parts (``plant``, ``lists`` (the plant's, or the
  model's under ``controller``), ``controller/flat_map`` (Λ), ``controller/psi`` (Ψ),
  ``controller/comm``, ``checks``; the rest is the reductions) names its part. Control flow
  (while, conditional) is not counted itself: its body's kernels are. The trace costs time of
  its own, so the shares are of the traced kernels' time, and the per-part figures are those
  shares of the untraced loop's time.
- **Work.** XLA's cost analysis of one step with the plant's sum unblocked (the same arithmetic,
  no inner loop, which the analysis would count once); list rebuilds are counted at the rate the
  run rebuilt them.
- **Peak.** The machine's float64 rates, measured here (best of 7): a matrix product
  (n = 2048, compute bound), a fused kernel of 64 multiply-adds per element, and a large copy
  (256 MiB) for bytes.

Run: ``.venv/bin/python benchmarks/bench_profile.py [--vehicles N] [--steps S] [--quick]``
(quick: N = 4000, 20 steps, writes ``results/profile_quick.json``). Writes
``benchmarks/results/profile.json``.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import flatswarm  # noqa: F401  (x64)
from flatswarm.experiments._setups import crossing_setup
from flatswarm.model import _sums
from flatswarm.simulation._setup import tracked_axes
from flatswarm.simulation._simulator import Record, _compose

ROOT = Path(__file__).resolve().parent.parent
PARTS = (
    "plant_lists", "plant", "model_lists", "flat_map", "psi", "comm", "sensors", "checks",
)  # fmt: skip
INSTR = re.compile(r'^\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name="([^"]*)"')
CONTROL = re.compile(r"^(while|cond|conditional|call)(\.\d+)?$")


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()


def part_of(op_name: str) -> str:
    """The innermost of PARTS named in an instruction's op_name, else "reductions"; a list
    update ("lists") is the model's inside the controller, else the plant's."""
    segs = op_name.split("/")
    for seg in reversed(segs):
        if seg == "lists":
            return "model_lists" if "controller" in segs else "plant_lists"
        if seg in PARTS:
            return seg
    return "reductions"


def scopes(hlo: str) -> dict[str, str]:
    """Instruction name -> part, from the compiled module's text."""
    out: dict[str, str] = {}
    for line in hlo.splitlines():
        m = INSTR.match(line)
        if m:
            out[m.group(1)] = part_of(m.group(2))
    return out


def compose(n: int, steps: int, plant_reach: str = "truncated") -> tuple[Any, Any, Any]:
    st = crossing_setup(
        vehicles=n, columns=min(100, math.ceil(math.sqrt(n))), spacing=2.0, column_spacing=2.0,
        controller="approximate", duration=steps * 0.01, plant_reach=plant_reach,
    )  # fmt: skip
    N, r, m = st.plant.state_shape
    rec = Record(series=False).resolve(steps, N, r, m, 0)
    loop = _compose(
        st.plant, st.controller, st.reference, st.dt, st.controller.truth_orders, rec, {},
        tracked_axes(st.tracked, m),
    )  # fmt: skip
    carry = jax.jit(loop.init)(jnp.asarray(st.x0))
    return st, loop, carry


def loop_time(exe: Any, carry: Any, ks: np.ndarray, repeats: int) -> tuple[float, Any]:
    """Median seconds per run of ``exe`` from ``carry`` (the same steps each time)."""
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = exe(carry, ks)
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def profile(exe: Any, carry: Any, ks: np.ndarray, names: dict[str, str]) -> dict[str, float]:
    """Traced kernel time [s] by part, over one run of ``exe``."""
    with tempfile.TemporaryDirectory(prefix="bench-profile-") as tmp:
        opts = jax.profiler.ProfileOptions()
        opts.python_tracer_level = 0
        jax.profiler.start_trace(tmp, create_perfetto_trace=True, profiler_options=opts)
        jax.block_until_ready(exe(carry, ks))
        jax.profiler.stop_trace()
        f = sorted(Path(tmp).rglob("perfetto_trace.json.gz"))[-1]
        data = json.loads(gzip.open(f).read())
    events = data["traceEvents"] if isinstance(data, dict) else data
    by = collections.Counter()
    for e in events:
        name = str(e.get("name"))
        if e.get("ph") != "X" or name not in names or CONTROL.match(name):
            continue
        by[names[name]] += float(e.get("dur", 0.0)) * 1e-6
    return dict(by)


def work(st: Any, steps: int) -> dict[str, float]:
    """XLA's flops and bytes of one step, the plant's sum unblocked (per step)."""
    blocked = _sums.blocked_delta
    N, r, m = st.plant.state_shape
    rec = Record(series=False).resolve(1, N, r, m, 0)
    try:  # the same arithmetic without the row blocks' loop, which the analysis counts once
        _sums.blocked_delta = lambda cpl, X, nb, P=None, block=0: _sums.neighbour_sum(cpl, X, nb, P)
        loop = _compose(
            st.plant, st.controller, st.reference, st.dt, st.controller.truth_orders, rec, {},
            tracked_axes(st.tracked, m),
        )  # fmt: skip
        carry = jax.jit(loop.init)(jnp.asarray(st.x0))
        body = jax.jit(lambda c: loop.body(c, jnp.asarray(0))[0])
        cost = body.lower(carry).compile().cost_analysis()
    finally:
        _sums.blocked_delta = blocked
    cost = cost[0] if isinstance(cost, list) else cost
    return {
        "flops": float(cost.get("flops", np.nan)),
        "bytes": float(cost.get("bytes accessed", np.nan)),
    }


def peaks() -> dict[str, float]:
    """This machine's float64 flop rates (matrix product; a fused multiply-add chain) and its
    copy bandwidth [bytes/s], measured now (the best of 7: a peak)."""

    def best(f: Any, *a: Any) -> float:
        jax.block_until_ready(f(*a))
        ts = []
        for _ in range(7):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*a))
            ts.append(time.perf_counter() - t0)
        return min(ts)

    n = 2048
    A = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)))
    gemm = 2.0 * n**3 / best(jax.jit(lambda a: a @ a), A)
    v = jnp.linspace(0.0, 1.0, 1 << 20)
    links = 64

    def chain(x: Any) -> Any:  # one fused kernel: 64 multiply-adds per element, in registers
        for _ in range(links):
            x = x * 0.999999 + 1e-7
        return x

    fma = 2.0 * links * v.size / best(jax.jit(chain), v)
    big = jnp.zeros(1 << 25)
    copy = 2 * 8 * big.size / best(jax.jit(lambda x: x + 1.0), big)
    return {"gemm_flops": gemm, "fma_flops": fma, "copy_bytes": copy}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--quick", action="store_true", help="N = 4000, 20 steps")
    args = ap.parse_args()
    n, steps = (4000, 20) if args.quick else (args.vehicles, args.steps)
    print(f"== profile of a vehicle-step: approximate, truncated plant, N = {n}, {steps} steps ==")
    print(f"machine: {uptime()}")
    st, loop, carry = compose(n, steps)
    ks = np.arange(steps)
    exe = loop.run.lower(carry, ks).compile()
    names = scopes(exe.as_text())
    t_loop, (end, _) = loop_time(exe, carry, ks, 3)
    builds = {"plant": int(end[2].builds) - 1 if end[2] is not None else 0}
    if end[1].neighbours is not None:
        builds["model"] = int(end[1].neighbours.builds) - 1
    traced = profile(exe, carry, ks, names)
    total = sum(traced.values())
    per_step = t_loop / steps
    rows = []
    print(f"loop: {1e3 * per_step:.2f} ms per step, {1e6 * per_step / n:.3f} µs per vehicle-step; "
          f"list rebuilds in {steps} steps: {builds}")  # fmt: skip
    print(f"{'part':14s} {'share':>7s} {'ms/step':>9s} {'ns/vehicle-step':>16s}")
    for part in (*PARTS, "reductions"):
        share = traced.get(part, 0.0) / total if total else float("nan")
        rows.append({"part": part, "share": share, "ms_per_step": 1e3 * share * per_step})
        print(f"{part:14s} {100 * share:6.1f}% {1e3 * share * per_step:9.2f} "
              f"{1e9 * share * per_step / n:16.1f}")  # fmt: skip
    w = work(st, steps)
    pk = peaks()
    flops, nbytes = w["flops"] / n, w["bytes"] / n
    rate = w["flops"] / per_step
    bw = w["bytes"] / per_step
    print(f"work per vehicle-step (XLA cost analysis, lists not counted): {flops:.0f} flops, "
          f"{nbytes:.0f} bytes ({flops / nbytes:.2f} flops/byte)")  # fmt: skip
    print(f"achieved: {rate / 1e9:.2f} Gflop/s, {bw / 1e9:.2f} GB/s")
    print(
        f"peak (2 cores, float64): matrix product {pk['gemm_flops'] / 1e9:.1f} Gflop/s, FMA "
        f"chain {pk['fma_flops'] / 1e9:.1f} Gflop/s, copy {pk['copy_bytes'] / 1e9:.1f} GB/s"
    )
    print(f"ratio: {100 * rate / pk['gemm_flops']:.1f}% of the matrix product, "
          f"{100 * rate / pk['fma_flops']:.1f}% of the FMA chain, "
          f"{100 * bw / pk['copy_bytes']:.1f}% of the copy bandwidth")  # fmt: skip
    out = ROOT / "benchmarks" / "results" / ("profile_quick.json" if args.quick else "profile.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "n": n, "steps": steps, "machine": uptime(), "s_per_step": per_step,
        "us_per_vehicle_step": 1e6 * per_step / n, "builds": builds, "parts": rows,
        "flops_per_vehicle_step": flops, "bytes_per_vehicle_step": nbytes, "peaks": pk,
        "achieved_flops": rate, "achieved_bytes": bw,
    }, indent=1))  # fmt: skip
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    sys.exit(main())
