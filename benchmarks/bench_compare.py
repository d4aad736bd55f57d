"""Benchmark: Algorithm 1 against the CasADi NMPC (issue 9), through ``flatswarm compare``.

For each N, one ``compare`` run in this process: flatness Nominal/Approximate/Exact and NMPC
with the exact and the nominal model, on the same plant, e_pos computed identically. Prints the
table, the speed ratio of exact-model NMPC over flatness Exact (ms per step in the compiled loop,
and per call from Python) and the per-vehicle figures, then the acceptance bounds: NMPC exact
e_pos ≤ 2e-5 with no failed solve, flatness Exact's e_pos within 10× NMPC's (issue 19). The NMPC
is the default baseline, ``sqp-rti-hpipm-gn`` (``--solver`` picks another).

Run: ``.venv/bin/python benchmarks/bench_compare.py [--quick] [--vehicles 4 10]``. Writes the
``runs`` of ``benchmarks/results/compare.json`` (its ``cost_vs_n``, from ``bench_compare_n.py``,
is kept), not with --quick.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from flatswarm.baselines.nmpc import DEFAULT_SOLVER, SOLVERS
from flatswarm.experiments._compare import CompareSettings, compare, format_compare


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="N = 2, H = 5, 0.2 s: a smoke test")
    ap.add_argument("--vehicles", type=int, nargs="+", default=[4, 10])
    ap.add_argument("--solver", default=DEFAULT_SOLVER, choices=SOLVERS)
    args = ap.parse_args()
    if args.quick:
        runs = [CompareSettings(vehicles=2, horizon=5, duration=0.2, repeats=3)]
    else:
        runs = [CompareSettings(vehicles=n, solver=args.solver) for n in args.vehicles]
    out = []
    for st in runs:
        t0 = time.perf_counter()
        res = compare(st, log=print)
        print(f"== N = {st.vehicles} ({time.perf_counter() - t0:.0f} s)")
        print(format_compare(res))
        rows = {(r["controller"], r["model"]): r for r in res["rows"]}
        fe, ne = rows[("flatness", "exact")], rows[("nmpc", "exact")]
        nm = ne["ms_per_step_median"]
        print(
            f"NMPC exact / flatness Exact: {nm / fe['ms_per_step_median']:.0f}× per step (in the "
            f"loop), {nm / fe['ms_per_call_median']:.0f}× per call from Python; e_pos ratio "
            f"flatness/NMPC {fe['e_pos'] / ne['e_pos']:.3g}"
        )
        n = st.vehicles
        print(
            "per vehicle-step: "
            + ", ".join(
                f"{c} {m} {1e3 * r['ms_per_step_median'] / n:.3g} µs" for (c, m), r in rows.items()
            )
        )
        out.append(res)
    if not args.quick:
        path = Path(__file__).parent / "results" / "compare.json"
        path.parent.mkdir(exist_ok=True)
        old = json.loads(path.read_text()) if path.exists() else {}
        cost = old.get("cost_vs_n") if isinstance(old, dict) else None
        path.write_text(json.dumps({"runs": out, "cost_vs_n": cost}, indent=1) + "\n")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
