"""Study: what the flat-space disturbance observer buys (issue 21), and where it stops.

Sections (``--only`` picks some; each is merged into the JSON as it finishes):

* ``table``: the paper's N = 4 crossing, Nominal/Approximate/Exact, without and with the
  observer, under the ``model`` and the ``sensor`` measurement;
* ``sweep``: e_pos against the bandwidth (model measurement);
* ``start``: Nominal with the estimate started from the model's own derivatives instead;
* ``mismatch``: the robustness study's mismatch rows (mass ±10 %, C_D, ρ ±20 %, all; 64 seeds)
  with the observer, both measurements;
* ``mismatch_without``: the same rows without the observer;
* ``noise``: the robustness study's noise rows with the observer, and the bandwidth trade-off
  at one σ (Approximate);
* ``noise_without``: the noise rows without the observer;
* ``loss``: the message-loss rows with the observer;
* ``cutoff``: the cut-off sweep at N = 10 with and without the observer: e_pos and the mean
  communication set against δ̄.

Run: ``.venv/bin/python benchmarks/bench_disturbance.py [--only table sweep ...]``. Writes
``benchmarks/results/disturbance.json`` and ``docs/figures/disturbance.png``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import flatswarm as fs
from flatswarm.control import DisturbanceObserver
from flatswarm.experiments import Scenario, crossing_setup, run_robustness, simulate_cutoffs
from flatswarm.experiments._robustness import KINDS

#: The bandwidth the docs recommend [rad/s] (the sweep shows why).
BANDWIDTH = 40.0
SWEEP = (10.0, 20.0, 40.0, 60.0, 80.0, 100.0)
NOISE_SWEEP = (10.0, 20.0, 40.0, 80.0)
NOISE_SIGMA = 1e-3
CUTOFFS = ((0.25, 0.5), (0.5, 1.5), (0.5, 2.5), (1.0, 3.5), (2.0, 6.0), (4.0, 10.0))
OUT = Path(__file__).parent / "results" / "disturbance.json"
FIG = Path(__file__).parents[1] / "docs" / "figures" / "disturbance.png"


#: Scenario fields of every N = 4 run (``--quick``: a smoke test's).
FIELDS: dict[str, Any] = {}


def e_pos(controller: str, measurement: str, bw: float | None, **kw: Any) -> float:
    s = crossing_setup(controller=controller, measurement=measurement, **FIELDS)
    c = s.controller
    if bw is not None:
        c = replace(c, disturbance=DisturbanceObserver(bw, **kw))
    return float(fs.simulate(replace(s, controller=c)).e_pos)


def table() -> list[dict[str, Any]]:
    rows = []
    for meas in ("model", "sensor"):
        for kind in KINDS:
            row = {"controller": kind, "measurement": meas, "bandwidth": BANDWIDTH,
                   "without": e_pos(kind, meas, None),
                   "with": e_pos(kind, meas, BANDWIDTH)}  # fmt: skip
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def sweep() -> dict[str, Any]:
    rows = []
    for kind in KINDS:
        for bw in SWEEP:
            rows.append({"controller": kind, "bandwidth": bw, "e_pos": e_pos(kind, "model", bw)})
            print(json.dumps(rows[-1]), flush=True)
    return {"rows": rows}


def start() -> list[dict[str, Any]]:
    """Nominal, model measurement, the estimate started from the model's own derivatives."""
    rows = []
    for bw, warmup in ((20.0, 0.0), (40.0, 0.0), (80.0, 0.0), (40.0, 0.15)):
        e = e_pos("nominal", "model", bw, start="measurement", warmup=warmup)
        rows.append({"controller": "nominal", "bandwidth": bw, "start": "measurement",
                     "warmup": warmup, "e_pos": e})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return rows


def mismatch() -> dict[str, Any]:
    res = run_robustness(Scenario(disturbance_observer=BANDWIDTH), axes=("mismatch",))
    return {"bandwidth": BANDWIDTH, "rows": res["mismatch"]}


def mismatch_without() -> dict[str, Any]:
    """The same mismatch rows without the observer (the baseline of ``mismatch``)."""
    return {"rows": run_robustness(axes=("mismatch",))["mismatch"]}


def noise() -> dict[str, Any]:
    res = run_robustness(Scenario(disturbance_observer=BANDWIDTH), axes=("noise",))
    trade = []
    for bw in NOISE_SWEEP:
        r = run_robustness(Scenario(disturbance_observer=bw), axes=("noise",),
                           controllers=("approximate",), sigmas=(0.0, NOISE_SIGMA))  # fmt: skip
        for row in r["noise"]:
            trade.append({"bandwidth": bw, **row})
            print(json.dumps(trade[-1]), flush=True)
    base = run_robustness(axes=("noise",), controllers=("approximate",), sigmas=(0.0, NOISE_SIGMA))
    return {"bandwidth": BANDWIDTH, "rows": res["noise"], "tradeoff": trade,
            "tradeoff_without": base["noise"]}  # fmt: skip


def noise_without() -> dict[str, Any]:
    """The noise rows without the observer (the baseline of ``noise``)."""
    return {"rows": run_robustness(axes=("noise",))["noise"]}


def loss() -> dict[str, Any]:
    """The robustness study's message-loss rows with the observer (model measurement)."""
    res = run_robustness(Scenario(disturbance_observer=BANDWIDTH), axes=("loss",))
    return {"bandwidth": BANDWIDTH, "rows": res["loss"]}


def cutoff() -> dict[str, Any]:
    rows = []
    for bw in (None, BANDWIDTH):
        sc = Scenario(vehicles=10, controller="approximate", disturbance_observer=bw)
        for r in simulate_cutoffs(sc, [tuple(c) for c in CUTOFFS]):
            res = r.result
            rows.append({"bandwidth": bw, "cutoff": list(r.scenario.cutoff),
                         "e_pos": float(res.e_pos), "comm_mean": _mean(res.comm_mean)})  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
        ex = fs.simulate(replace_observer(crossing_setup(vehicles=10), bw))
        rows.append({"bandwidth": bw, "cutoff": "exact", "e_pos": float(ex.e_pos),
                     "comm_mean": _mean(ex.comm_mean)})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return {"vehicles": 10, "rows": rows}


def _mean(comm: Any) -> float | None:
    return None if comm is None else float(np.mean(comm))


def replace_observer(setup: Any, bw: float | None) -> Any:
    if bw is None:
        return setup
    return replace(setup, controller=replace(setup.controller, disturbance=DisturbanceObserver(bw)))


def figure(data: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    if "sweep" in data:
        ax = axes[0]
        for kind in KINDS:
            rows = [r for r in data["sweep"]["rows"] if r["controller"] == kind]
            ax.semilogy([r["bandwidth"] for r in rows], [r["e_pos"] for r in rows], "o-",
                        label=kind)  # fmt: skip
        for row in data.get("table", []):
            if row["measurement"] == "model":
                ax.axhline(row["without"], ls=":", lw=0.8, color="grey")
        ax.set_xlabel("observer bandwidth [rad/s]")
        ax.set_ylabel("e_pos [m]")
        ax.set_title("N = 4, model measurement (dotted: without)")
        ax.legend()
    if "cutoff" in data:
        ax = axes[1]
        for bw, style in ((None, "s--"), (BANDWIDTH, "o-")):
            rows = [r for r in data["cutoff"]["rows"] if r["bandwidth"] == bw]
            cut = [r for r in rows if r["cutoff"] != "exact"]
            label = "approximate" + ("" if bw is None else f" + observer {bw:g}")
            ax.loglog([r["comm_mean"] for r in cut], [r["e_pos"] for r in cut], style, label=label)
            ex = [r for r in rows if r["cutoff"] == "exact"]
            ax.plot([ex[0]["comm_mean"]], [ex[0]["e_pos"]], "k*" if bw else "kx", ms=9,
                    label="exact" + ("" if bw is None else " + observer"))  # fmt: skip
        ax.set_xlabel("mean communication set")
        ax.set_ylabel("e_pos [m]")
        ax.set_title("N = 10, cut-off sweep δ̄")
        ax.legend(fontsize=8)
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=110)


SECTIONS = {"table": table, "sweep": sweep, "start": start, "mismatch": mismatch,
            "mismatch_without": mismatch_without, "noise": noise,
            "noise_without": noise_without, "loss": loss, "cutoff": cutoff}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="+", choices=list(SECTIONS), default=list(SECTIONS))
    ap.add_argument("--figure", action="store_true", help="only redraw the figure")
    ap.add_argument("--quick", action="store_true", help="the table at N = 2 for 0.5 s; no files")
    args = ap.parse_args()
    if args.quick:
        FIELDS.update(vehicles=2, duration=0.5)
        rows = table()
        print("== table (quick: N = 2, 0.5 s)")
        for r in rows:
            print(f"{r['controller']:12s} {r['measurement']:7s} {r['without']:.3e} {r['with']:.3e}")
        return
    data: dict[str, Any] = json.loads(OUT.read_text()) if OUT.exists() else {}
    if not args.figure:
        for name in args.only:
            t0 = time.perf_counter()
            data[name] = SECTIONS[name]()
            data.setdefault("seconds", {})[name] = round(time.perf_counter() - t0, 1)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            OUT.write_text(json.dumps(data, indent=1))
            print(f"== {name}: {data['seconds'][name]} s", flush=True)
    figure(data)


if __name__ == "__main__":
    main()
