"""Swarm-scale benchmark: µs per vehicle-step of the closed loop against N, each run from the CLI
in a fresh process (compile and peak RSS included), for nominal, approximate and exact.

Scenario: 500 steps (T = 5 s, τ = 0.01 s), ``--spacing 2 --column-spacing 2``, columns
C = min(100, ceil(√N)) (and C = 32 for the exact N = 1024 target), plant reach "truncated"
(``--plant-reach``: the default "auto" adds the far field above 256 vehicles, against which
the exact model, which knows the near field only, is no longer exact; docs/swarm_scale.md).

Prints, per controller and N: compile time, the compiled loop's run time, wall time of the whole
command, µs per vehicle-step (loop alone, and all-in), the log-log slope of the all-in time
between consecutive sizes, and the peak RSS of the process. Writes ``docs/figures/scale.png``
(log-log, with a slope-1 guide) and ``benchmarks/results/scale.json``.

Acceptance (swarm-scale issue): approximate N = 10^5 all-in ≤ 120 s (2.4 µs per vehicle-step)
with a slope ≤ 1.1 from 10^3 to 10^5; exact N = 1024 (C = 32) ≤ 60 s with e_pos ≤ 1e-4.

Run: ``.venv/bin/python benchmarks/bench_scale.py [--quick]`` (quick: N ≤ 10^3, 100 steps, no
figure). One run per point: a 10^5 run takes two minutes, so points are not repeated; rerun
on a quiet machine before quoting.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
FULL = {
    "nominal": [100, 1000, 10_000, 100_000],
    "approximate": [100, 1000, 10_000, 100_000],
    "exact": [100, 1024],
}
QUICK = {"approximate": [100, 400], "exact": [100]}


def columns(controller: str, n: int) -> int:
    if controller == "exact" and n == 1024:
        return 32
    return min(100, math.ceil(math.sqrt(n)))


def launch(cmd: list[str]) -> tuple[dict[str, Any], float, float]:
    """One ``flatswarm simulate --json`` command in a fresh process: its JSON summary, wall
    time [s] and peak RSS [GiB]."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    return json.loads(out.strip().splitlines()[-1]), wall, usage.ru_maxrss / 2**20


def run(controller: str, n: int, duration: float, reach: str = "truncated") -> dict[str, Any]:
    """One planar point: its summary, wall time and peak RSS."""
    cmd = [
        sys.executable, "-m", "flatswarm", "simulate", "--vehicles", str(n),
        "--columns", str(columns(controller, n)), "--spacing", "2", "--column-spacing", "2",
        "--controller", controller, "--duration", str(duration), "--plant-reach", reach, "--json",
    ]  # fmt: skip
    res, wall, rss = launch(cmd)
    steps = res["steps"]
    return {
        "controller": controller, "n": n, "columns": columns(controller, n), "steps": steps,
        "plant_reach": reach,
        "e_pos": res["e_pos"], "compile_s": res["wall_s"]["compile"], "run_s": res["wall_s"]["run"],
        "wall_s": wall, "us_run": res["us_per_vehicle_step"],
        "us_all_in": 1e6 * wall / (n * steps), "peak_rss_gib": rss,
        "mean_comm_set": res["mean_comm_set"], "bytes_per_vehicle_step":
        res["bytes_per_vehicle_step"],
    }  # fmt: skip


def figure(rows: list[dict[str, float]], path: Path) -> None:
    """Compiled loop's run time (solid) and the whole command (dashed) against N, log-log."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    for ctrl, color in (("nominal", "C0"), ("approximate", "C1"), ("exact", "C2")):
        pts = [r for r in rows if r["controller"] == ctrl]
        if pts:
            ns = [r["n"] for r in pts]
            ax.loglog(ns, [r["run_s"] for r in pts], "o-", color=color, label=f"{ctrl}: loop")
            ax.loglog(ns, [r["wall_s"] for r in pts], "o--", color=color, alpha=0.5,
                      label=f"{ctrl}: all-in")  # fmt: skip
    ns = sorted({r["n"] for r in rows})
    top = [r for r in rows if r["n"] == ns[-1]]
    ref = min(r["run_s"] for r in top)
    ax.loglog(ns, [ref * n / ns[-1] for n in ns], ":", color="grey", label="slope 1")
    ax.set_xlabel("vehicles N")
    ax.set_ylabel("seconds for 500 steps")
    ax.set_title("flatswarm closed loop, 2 CPU cores (all-in: compile and start-up too)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, 100 steps, no figure")
    ap.add_argument(
        "--figure-only", action="store_true", help="redraw the figure from results/scale.json"
    )
    ap.add_argument("--plant-reach", default="truncated", choices=("truncated", "auto", "far"),
                    help="the plant of every point (default: truncated)")  # fmt: skip
    args = ap.parse_args()
    if args.figure_only:
        rows = json.loads((ROOT / "benchmarks" / "results" / "scale.json").read_text())
        figure(rows, ROOT / "docs" / "figures" / "scale.png")
        return
    sizes, duration = (QUICK, 1.0) if args.quick else (FULL, 5.0)
    rows = []
    print(f"== swarm scale: {duration:g} s at τ = 0.01 s, spacing 2 x 2 m, plant "
          f"{args.plant_reach}, one run per point ==")  # fmt: skip
    head = ("controller", "N", "C", "compile", "run", "wall", "us/v-step", "all-in", "slope",
            "RSS GiB", "e_pos")  # fmt: skip
    widths = (12, 7, 4, 8, 8, 8, 9, 8, 6, 8, 9)
    print(" ".join(f"{h:<{w}s}" if i == 0 else f"{h:>{w}s}" for i, (h, w) in
                   enumerate(zip(head, widths, strict=True))))  # fmt: skip
    for ctrl, ns in sizes.items():
        prev = None
        for n in ns:
            r = run(ctrl, n, duration, args.plant_reach)
            slope = (
                math.log(r["wall_s"] / prev["wall_s"]) / math.log(n / prev["n"]) if prev else None
            )
            r["slope"] = slope
            rows.append(r)
            prev = r
            print(
                f"{ctrl:12s} {n:7d} {r['columns']:4d} {r['compile_s']:8.2f} {r['run_s']:8.2f} "
                f"{r['wall_s']:8.2f} {r['us_run']:9.3f} {r['us_all_in']:8.3f} "
                f"{'' if slope is None else f'{slope:.2f}':>6s} {r['peak_rss_gib']:8.2f} "
                f"{r['e_pos']:9.2e}",
                flush=True,
            )
    approx = {r["n"]: r for r in rows if r["controller"] == "approximate"}
    if 1000 in approx and 100_000 in approx:
        s = math.log(approx[100_000]["wall_s"] / approx[1000]["wall_s"]) / math.log(100)
        print(f"approximate slope 10^3 -> 10^5 (all-in): {s:.3f} (target <= 1.1)")
    if not args.quick:
        # another plant gets its own file, and leaves the documented figure alone
        tag = "" if args.plant_reach == "truncated" else f"_{args.plant_reach}"
        out = ROOT / "benchmarks" / "results" / f"scale{tag}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rows, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")
        if not tag:
            figure(rows, ROOT / "docs" / "figures" / "scale.png")
            print("wrote docs/figures/scale.png")


if __name__ == "__main__":
    main()
