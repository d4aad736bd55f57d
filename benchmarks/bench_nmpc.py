"""NMPC configurations side by side on the planar crossing (issue 19).

Every configuration runs the same closed loop that ``flatswarm compare`` runs for its NMPC
rows (plant, reference, initial state and τ of the default crossing ``Scenario``), in this one
process, one after the other, so their timings share the machine's load. The converged
reference is "ipopt-tuned" at tol 1e-10; the default NMPC is the fastest configuration whose
e_pos stays within 2× of it and that fails no solve.

    python benchmarks/bench_nmpc.py            # N = 4 over the paper's 5 s, then N = 10
    python benchmarks/bench_nmpc.py --quick    # 1 s of the crossing, N = 4 only

Prints a markdown table and writes benchmarks/results/nmpc.json (not with --quick).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from flatswarm.baselines import NMPC, NMPCOptions
from flatswarm.experiments import _simulation as crossing
from flatswarm.experiments._scenario import Scenario
from flatswarm.simulation._simulator import simulate

#: (label, NMPCOptions keywords); the first ipopt-tuned at tol 1e-10 is the converged one.
CONFIGS: list[tuple[str, dict[str, Any]]] = [
    ("ipopt (landed)", {"solver": "ipopt"}),
    ("ipopt-tuned tol 1e-10 (converged)", {"solver": "ipopt-tuned", "tol": 1e-10}),
    ("ipopt-tuned", {"solver": "ipopt-tuned"}),
    ("ipopt-tuned tol 1e-6", {"solver": "ipopt-tuned", "tol": 1e-6}),
    ("ipopt-tuned mu_init 1e-6", {"solver": "ipopt-tuned", "mu_init": 1e-6}),
    ("ipopt-tuned mu_init 1e-4", {"solver": "ipopt-tuned", "mu_init": 1e-4}),
    ("fatrop", {"solver": "fatrop"}),
    ("fatrop mu_init 1e-9", {"solver": "fatrop", "mu_init": 1e-9}),
    ("sqp-rti (qrqp, landed)", {"solver": "sqp-rti"}),
    ("sqp-rti-hpipm", {"solver": "sqp-rti-hpipm"}),
    ("sqp-rti-osqp", {"solver": "sqp-rti-osqp"}),
    ("sqp-rti-hpipm-gn", {"solver": "sqp-rti-hpipm-gn"}),
]
#: Left out of the table: measured at N = 4, it did not finish 30 steps in 85 s of CPU (dense
#: qpOASES on the 1232-variable QP, over 2.8 s per step); it runs in the small tests.
LEFT_OUT = {"sqp-rti-qpoases": "over 2.8 s per step at N = 4 (dense active set on 1232 variables)"}
RESULTS = Path(__file__).parent / "results" / "nmpc.json"


def run(n: int, duration: float, label: str, kw: dict[str, Any]) -> dict[str, Any]:
    sc = Scenario(vehicles=n, columns=1, duration=duration, controller="exact")
    plant, ref = crossing.plant_network(sc), crossing.reference(sc)
    row: dict[str, Any] = {"config": label, "vehicles": n, **kw}
    try:
        t0 = time.perf_counter()
        nmpc = NMPC(n, ref, sc.dt, model="exact", options=NMPCOptions(**kw))
        row["build_s"] = time.perf_counter() - t0
        res = simulate(plant, nmpc, crossing.initial_state(sc, plant), ref,
                       t1=sc.steps * sc.dt, dt=sc.dt)  # fmt: skip
    except Exception as e:  # a configuration that cannot run is a row that says why
        row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
        return row
    d = res.diagnostics
    ms = np.asarray(d["solve_ms"])
    row.update(
        e_pos=float(res.e_pos), e_max=float(res.e_max),
        ms_median=float(np.median(ms)), ms_p95=float(np.percentile(ms, 95)),
        ms_max=float(ms.max()), iterations_mean=float(np.mean(d["iterations"])),
        failed=int(np.sum(np.asarray(d["success"]) == 0)), steps=int(ms.size),
    )  # fmt: skip
    return row


def table(rows: list[dict[str, Any]]) -> str:
    out = ["| N | configuration | e_pos [m] | e_max [m] | ms/step median | p95 | max "
           "| iterations | failed | build [s] |", "|" + "---|" * 10]  # fmt: skip
    for r in rows:
        if "error" in r:
            out.append(f"| {r['vehicles']} | {r['config']} | {r['error']} |||||||")
            continue
        out.append(
            f"| {r['vehicles']} | {r['config']} | {r['e_pos']:.3g} | {r['e_max']:.3g} "
            f"| {r['ms_median']:.1f} | {r['ms_p95']:.1f} | {r['ms_max']:.1f} "
            f"| {r['iterations_mean']:.2f} | {r['failed']} | {r['build_s']:.1f} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 s of the crossing, N = 4 only")
    ap.add_argument("--duration", type=float, default=None, help="crossing duration [s]")
    ap.add_argument("--only", default=None, help="comma-separated labels to run")
    a = ap.parse_args()
    duration = a.duration or (1.0 if a.quick else 5.0)
    configs = [c for c in CONFIGS if a.only is None or c[0] in a.only.split(",")]
    rows = []
    for label, kw in configs:
        rows.append(run(4, duration, label, kw))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    conv = next((r for r in rows if r["config"].endswith("(converged)") and "error" not in r),
                None)  # fmt: skip
    ok = [r for r in rows if "error" not in r and r["failed"] == 0
          and (conv is None or r["e_pos"] <= 2.0 * conv["e_pos"])]  # fmt: skip
    ok.sort(key=lambda r: r["ms_median"])
    for r in [] if a.quick else ok[:2]:  # the two fastest admissible at N = 10 (~1 min builds)
        kw = {k: r[k] for k in ("solver", "tol", "mu_init") if k in r}
        rows.append(run(10, duration, r["config"], kw))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    best = ok[0] if ok else None
    summary = {
        "default": None if best is None else best["config"],
        "converged_e_pos": None if conv is None else conv["e_pos"],
        "target_met": best is not None and best["ms_median"] <= 15.0 and best["e_pos"] <= 2e-5,
    }
    print(f"\n== NMPC configurations, {duration:g} s of the crossing, side by side ==")
    print(table(rows))
    print(f"\ndefault (fastest within 2x of converged, no failed solve): {summary}")
    if a.quick:  # a smoke test: the results file keeps the full run
        return
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({
        "duration_s": duration, "rows": rows, **summary, "left_out": LEFT_OUT,
        "machine": {"cpu_count": os.cpu_count(), "load": os.getloadavg(),
                    "python": platform.python_version()},
    }, indent=1) + "\n")  # fmt: skip


if __name__ == "__main__":
    main()
