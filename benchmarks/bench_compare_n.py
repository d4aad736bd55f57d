"""Benchmark: each controller's cost against N (issue 19): flatness Exact and Approximate and the
default NMPC (``sqp-rti-hpipm-gn``) on the crossing at N = 4, 10, 16 and 32, side by side.

At each N the three run one after the other in this process (``experiments._compare_n``), so
they share the machine's load; ms per step is a median, and each controller's exponent is the
least-squares slope of log(ms per step) against log N. The NMPC at N = 32 would take more than
10 minutes over the crossing's 500 steps, so it runs its first ``--nmpc-steps`` (default 32=100)
there; its row says how many (``steps``) and every row carries its e_pos over those steps too.

Run: ``.venv/bin/python benchmarks/bench_compare_n.py [--quick] [--vehicles 4 10 16 32]``. The
full run writes the ``cost_vs_n`` section of ``benchmarks/results/compare.json`` (the ``runs``
of ``bench_compare.py`` are kept) and ``docs/figures/cost_vs_n.png``; --quick writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

from flatswarm.baselines.nmpc import DEFAULT_SOLVER, SOLVERS
from flatswarm.experiments._compare_n import (
    QUICK,
    VEHICLES,
    compare_n,
    format_compare_n,
    plot_compare_n,
)

RESULTS = Path(__file__).parent / "results" / "compare.json"
FIGURE = Path(__file__).parent.parent / "docs" / "figures" / "cost_vs_n.png"


def _cap(text: str) -> tuple[int, int]:
    n, _, k = text.partition("=")
    return int(n), int(k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 2 and 4, H = 10, 0.5 s: a smoke test")
    ap.add_argument("--vehicles", type=int, nargs="+", default=list(VEHICLES))
    ap.add_argument(
        "--nmpc-steps", type=_cap, nargs="*", default=[(32, 100)], metavar="N=STEPS",
        help="run the NMPC over only its first STEPS at N (default 32=100)",
    )  # fmt: skip
    ap.add_argument("--solver", default=DEFAULT_SOLVER, choices=SOLVERS)
    a = ap.parse_args()
    if a.quick:
        res = compare_n(**QUICK, nmpc_steps={4: 20}, log=print)  # type: ignore[arg-type]
    else:
        res = compare_n(a.vehicles, solver=a.solver, nmpc_steps=dict(a.nmpc_steps), log=print)
    res["machine"] = {"cpu_count": os.cpu_count(), "load": os.getloadavg(),
                      "python": platform.python_version()}  # fmt: skip
    print("\n== cost against N, side by side at each N ==")
    print(format_compare_n(res))
    if a.quick:  # a smoke test: the results file keeps the full run
        return
    old = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    runs = old if isinstance(old, list) else old.get("runs", [])  # the file before issue 19
    RESULTS.write_text(json.dumps({"runs": runs, "cost_vs_n": res}, indent=1) + "\n")
    plot_compare_n(res, FIGURE)
    print(f"wrote {RESULTS} and {FIGURE}")


if __name__ == "__main__":
    main()
