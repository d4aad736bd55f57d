"""3D swarm-scale benchmark: µs per vehicle-step of the 3D crossing against N, each run from the
CLI in a fresh process (``flatswarm simulate --system quadrotor3d``), compile and peak RSS
included.

Scenario: layers C = min(100, ceil(√N)) lanes wide, 2 m apart vertically and between lanes
(``--spacing 2 --column-spacing 2``), each layer crossing the one below at right angles, plant
reach "auto" (all pairs up to N = 256, else (2.75, 4.75) m, on neighbour lists), 50 steps
(0.5 s at τ = 0.01 s: the 3D disk integral makes a step ~15x dearer than a planar one).

The downwash's disk quadrature uses 16 Gauss–Legendre points (``nodes = 16`` in a scenario file):
vehicles here stay ≥ 2 m apart vertically, where 16 points agree with 48 to 1e-14. One row at
N = 1000 repeats the approximate run with the default 48 points, to show what they cost.

Prints compile time, loop time, whole command, µs per vehicle-step (loop and all-in), log-log
slope of the all-in time, peak RSS and e_pos; writes ``benchmarks/results/scale3d.json``.

Run: ``.venv/bin/python benchmarks/bench_scale3d.py [--quick]`` (quick: N ≤ 300, 20 steps).
One run per point; rerun on a quiet machine before quoting.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_scale import launch  # the same fresh-process launcher

ROOT = Path(__file__).resolve().parent.parent
#: (controller, N, quadrature points)
FULL = [
    ("nominal", 10_000, 16),
    ("approximate", 1000, 48),
    ("approximate", 1000, 16),
    ("approximate", 10_000, 16),
    ("approximate", 100_000, 16),
    ("exact", 1000, 16),
    ("exact", 10_000, 16),
]
QUICK = [("approximate", 300, 16), ("exact", 300, 16)]


def run(controller: str, n: int, nodes: int, duration: float, folder: Path) -> dict[str, Any]:
    """One point: its summary, wall time and peak RSS."""
    toml = folder / f"nodes{nodes}.toml"
    toml.write_text(f"nodes = {nodes}\n")
    C = min(100, math.ceil(math.sqrt(n)))
    cmd = [
        sys.executable, "-m", "flatswarm", "simulate", "--system", "quadrotor3d",
        "--scenario", str(toml), "--vehicles", str(n), "--columns", str(C), "--spacing", "2",
        "--column-spacing", "2", "--controller", controller, "--duration", str(duration),
        "--json",
    ]  # fmt: skip
    res, wall, rss = launch(cmd)
    steps = res["steps"]
    nb = res.get("neighbours", {})
    return {
        "controller": controller, "n": n, "columns": C, "nodes": nodes, "steps": steps,
        "e_pos": res["e_pos"], "compile_s": res["wall_s"]["compile"],
        "run_s": res["wall_s"]["run"], "wall_s": wall, "us_run": res["us_per_vehicle_step"],
        "us_all_in": 1e6 * wall / (n * steps), "peak_rss_gib": rss, "reruns": res["reruns"],
        "plant_capacity": nb.get("plant", {}).get("capacity"),
        "model_capacity": nb.get("model", {}).get("capacity"),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 300 only, 20 steps, no file")
    args = ap.parse_args()
    points, duration = (QUICK, 0.2) if args.quick else (FULL, 0.5)
    print(f"== 3D swarm scale: {duration:g} s at τ = 0.01 s, 2 x 2 m, one run per point ==")
    head = ("controller", "N", "nodes", "compile", "run", "wall", "us/v-step", "all-in",
            "slope", "RSS GiB", "K plant", "e_pos")  # fmt: skip
    widths = (12, 7, 5, 8, 8, 8, 9, 8, 6, 8, 7, 9)
    print(" ".join(f"{h:<{w}s}" if i == 0 else f"{h:>{w}s}" for i, (h, w) in
                   enumerate(zip(head, widths, strict=True))))  # fmt: skip
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for ctrl, n, nodes in points:
            r = run(ctrl, n, nodes, duration, Path(tmp))
            prev = [q for q in rows if q["controller"] == ctrl and q["nodes"] == nodes]
            p = prev[-1] if prev else None
            r["slope"] = math.log(r["wall_s"] / p["wall_s"]) / math.log(n / p["n"]) if p else None
            rows.append(r)
            slope = "" if r["slope"] is None else f"{r['slope']:.2f}"
            print(
                f"{ctrl:12s} {n:7d} {nodes:5d} {r['compile_s']:8.2f} {r['run_s']:8.2f} "
                f"{r['wall_s']:8.2f} {r['us_run']:9.3f} {r['us_all_in']:8.3f} {slope:>6s} "
                f"{r['peak_rss_gib']:8.2f} {r['plant_capacity'] or 0:7d} {r['e_pos']:9.2e}",
                flush=True,
            )
    by = {(r["controller"], r["n"], r["nodes"]): r for r in rows}
    if ("approximate", 1000, 48) in by and ("approximate", 1000, 16) in by:
        ratio = by[("approximate", 1000, 48)]["us_run"] / by[("approximate", 1000, 16)]["us_run"]
        print(f"48 / 16 quadrature points, approximate N = 1000 (loop): {ratio:.2f}x")
    if not args.quick:
        out = ROOT / "benchmarks" / "results" / "scale3d.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rows, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
