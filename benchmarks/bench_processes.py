"""Simulation across processes: one process against P on jax.distributed (gloo), this host.

Scenario: approximate control, the swarm-scale formation (``--columns C --spacing 2
--column-spacing 2 --stagger 0.0015``), a short run (default 60 steps), the plant's reach
"truncated" (the numbers quoted were measured on it before "auto" became the far field), no
series kept (the reductions only). Each configuration runs in fresh processes of
this script: P = 1 alone, P = 2 as two members of a localhost cluster (``simulate`` then splits
the vehicles in two slabs, and XLA's collectives carry the gathers between them).

The split of a step into compute and collectives is read from a ``jax.profiler`` trace of each
member (host tracer only, no Python tracer), started after the first chunk of the loop (so that
compile is outside it) and stopped at the end: the collectives' share is the summed duration of
the XLA collective thunks (all-gather, all-reduce, collective-permute, all-to-all,
reduce-scatter) over the traced wall time. A collective's time includes waiting for the other
member to arrive, so it is an upper bound on the transport, and the rest is compute.

Prints one row per configuration and writes ``benchmarks/results/processes.json``
(``processes_n{N}.json`` for another N than 10^5): ms per
step, µs per vehicle-step, compile, the collectives' share (per member), e_pos and the largest
per-vehicle |Δ e_pos| against P = 1, and the machine's load (``uptime``) before and after.

Run: ``.venv/bin/python benchmarks/bench_processes.py [--vehicles N] [--steps K]`` (default
N = 10^5, C = 100; on 2 shared cores a P = 2 run is slower than one process: two processes
split two cores and add the collectives).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
COLLECTIVE = re.compile(r"(all-gather|all-reduce|collective-permute|all-to-all|reduce-scatter)")


def member(args: argparse.Namespace) -> None:
    """One process: join (P > 1), run, trace the loop after its first chunk, print a JSON line."""
    if args.processes > 1:
        from flatswarm.simulation._processes import Processes, join

        join(Processes(f"127.0.0.1:{args.port}", args.processes, args.pid))
    import jax
    import numpy as np

    from flatswarm.experiments._setups import crossing_setup
    from flatswarm.simulation._simulator import Record, simulate

    t0 = time.perf_counter()
    setup = crossing_setup(
        vehicles=args.vehicles, columns=args.columns, spacing=2.0, column_spacing=2.0,
        stagger=0.0015, controller="approximate", duration=args.steps * 0.01,
        plant_reach="truncated",
    )  # fmt: skip
    build_s = time.perf_counter() - t0
    print(f"{build_s:.1f} s: built", file=sys.stderr)
    trace_dir = Path(args.trace)
    traced: dict[str, float] = {}

    def progress(done: int, total: int) -> None:
        print(f"{time.perf_counter() - t0:.1f} s: {done}/{total} steps", file=sys.stderr)
        if not traced:  # after the first chunk: both lengths compiled if the chunks divide
            opts = jax.profiler.ProfileOptions()
            opts.python_tracer_level = 0
            jax.profiler.start_trace(
                str(trace_dir), create_perfetto_trace=True, profiler_options=opts
            )
            traced.update(t0=time.perf_counter(), step0=done)

    res = simulate(setup, record=Record(series=False), progress=progress)
    traced_wall = time.perf_counter() - traced["t0"]  # the trace's export is not counted
    jax.profiler.stop_trace()
    coll, count = collectives(trace_dir)
    print(json.dumps({
        "pid": args.pid, "build_s": build_s, "timing": res.timing, "e_pos": res.e_pos,
        "e_pos_per_vehicle": np.asarray(res.e_pos_per_vehicle).tolist(),
        "traced_steps": args.steps - traced["step0"], "traced_s": traced_wall,
        "collective_s": coll, "collectives": count,
    }))  # fmt: skip


def collectives(trace_dir: Path) -> tuple[float, int]:
    """Summed duration [s] and count of the collective thunks in the trace under trace_dir."""
    files = sorted(trace_dir.rglob("perfetto_trace.json.gz"))
    if not files:
        return math.nan, 0
    data = json.loads(gzip.open(files[-1]).read())
    events = data["traceEvents"] if isinstance(data, dict) else data
    picked = [e for e in events if e.get("ph") == "X" and COLLECTIVE.match(str(e.get("name")))]
    return sum(float(e.get("dur", 0.0)) for e in picked) * 1e-6, len(picked)


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()


def launch(n: int, columns: int, steps: int, p: int, timeout: float) -> list[dict[str, Any]]:
    """P members in fresh processes; their JSON lines, process 0 first."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    with tempfile.TemporaryDirectory(prefix="bench-processes-") as tmp:
        procs = []
        for i in range(p):
            cmd = [sys.executable, __file__, "--member", "--pid", str(i), "--processes", str(p),
                   "--port", str(port), "--vehicles", str(n), "--columns", str(columns),
                   "--steps", str(steps), "--trace", f"{tmp}/trace{i}"]  # fmt: skip
            # files, not pipes: a member blocked on a full pipe would hold the others in
            # jax.distributed's shutdown
            with open(f"{tmp}/out{i}", "w") as out, open(f"{tmp}/err{i}", "w") as err:
                procs.append(subprocess.Popen(cmd, stdout=out, stderr=err, env=env))
        try:
            for pr in procs:
                pr.wait(timeout=timeout)
            outs = [Path(f"{tmp}/out{i}").read_text() for i in range(p)]
        except subprocess.TimeoutExpired:
            for pr in procs:
                pr.kill()
                pr.wait()
            raise SystemExit(f"P = {p}: no result within {timeout:g} s") from None
        if any(pr.returncode for pr in procs):
            tail = Path(f"{tmp}/err0").read_text().strip().splitlines()[-5:]
            codes = [pr.returncode for pr in procs]
            raise SystemExit(f"P = {p}: a member failed ({codes}): {tail}")
    return [json.loads(o.strip().splitlines()[-1]) for o in outs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=100_000)
    ap.add_argument("--columns", type=int, default=100)
    ap.add_argument("--steps", type=int, default=60, help="a multiple of 20 (the chunks)")
    ap.add_argument("--timeout", type=float, default=600.0, help="per configuration [s]")
    ap.add_argument("--quick", action="store_true", help="N = 1000, 10 columns, 20 steps")
    ap.add_argument("--member", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--pid", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--trace", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.member:
        member(args)
        return
    import numpy as np

    n, c, k = (1000, 10, 20) if args.quick else (args.vehicles, args.columns, args.steps)
    print(f"== processes: approximate, N = {n}, C = {c}, {k} steps; {uptime()} ==")
    load_before = uptime()
    rows, base = [], None
    for p in (1, 2):
        t0 = time.perf_counter()
        members = launch(n, c, k, p, args.timeout)
        wall = time.perf_counter() - t0
        first = members[0]
        per = np.asarray(first["e_pos_per_vehicle"])
        base = per if base is None else base
        traced = first["traced_steps"]
        row = {
            "processes": p, "n": n, "columns": c, "steps": k, "wall_s": wall,
            "compile_s": first["timing"]["compile_s"], "run_s": first["timing"]["run_s"],
            "ms_per_step": 1e3 * first["timing"]["run_s"] / k,
            "us_per_vehicle_step": 1e6 * first["timing"]["run_s"] / (n * k),
            "traced_steps": traced,
            "traced_ms_per_step": 1e3 * first["traced_s"] / traced,
            "collective_ms_per_step": [1e3 * m["collective_s"] / traced for m in members],
            "collective_share": [m["collective_s"] / m["traced_s"] for m in members],
            "collectives_per_step": [m["collectives"] / traced for m in members],
            "e_pos": first["e_pos"],
            "max_abs_diff_e_pos_vs_p1": float(np.max(np.abs(per - base))),
        }  # fmt: skip
        rows.append(row)
        print(json.dumps(row))
    out = {"runs": rows, "load_before": load_before, "load_after": uptime()}
    # quick never overwrites; another N than the default keeps its own file
    name = "processes_quick.json" if args.quick else "processes.json"
    if not args.quick and n != 100_000:
        name = f"processes_n{n}.json"
    path = ROOT / "benchmarks" / "results" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
