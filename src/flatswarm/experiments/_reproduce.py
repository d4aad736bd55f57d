"""``flatswarm reproduce``: the paper's table, cut-off sweep, figures and animations."""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ._scenario import Scenario
from ._simulation import CrossingResult, simulate, simulate_cutoffs

#: The paper's N = 4 results (§6.4), mean position error [m].
PAPER_TABLE = {"nominal": 0.0572, "approximate": 0.015, "exact": 0.0001}
SWEEP_FULL = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
SWEEP_QUICK = (0.5, 1.5, 3.0, 5.0)
#: Relative slack when checking that the sweep's error does not grow with the cut-off.
SWEEP_NOISE = 0.1


def _comm(v: float | None) -> str:
    return "not counted" if v is None else f"{v:.2f}"


def _sweep_row(d: float, res: CrossingResult) -> dict[str, Any]:
    per = res.e_pos_per_vehicle
    return {
        "cutoff": d,
        "e_pos": res.e_pos,
        "e_pos_median": float(np.median(per)),
        "e_pos_q1": float(np.percentile(per, 25)),
        "e_pos_q3": float(np.percentile(per, 75)),
        "mean_comm_set": res.mean_comm_set,
        "vehicles": res.scenario.vehicles,
    }


def acceptance(table: dict[str, dict[str, Any]], sweep: list[dict[str, Any]]) -> dict[str, bool]:
    """The issue's acceptance bounds, evaluated on our numbers."""
    nom = table["nominal"]["e_pos"]
    med = [s["e_pos_median"] for s in sweep]
    return {
        "nominal_within_15pct_of_paper": abs(nom / PAPER_TABLE["nominal"] - 1) <= 0.15,
        "exact_below_2e-4": table["exact"]["e_pos"] <= 2e-4,
        "approximate_below_half_nominal": table["approximate"]["e_pos"] <= 0.5 * nom,
        "sweep_not_increasing": all(
            b <= a * (1 + SWEEP_NOISE) + 1e-9 for a, b in itertools.pairwise(med)
        ),
    }


def format_table(table: dict[str, dict[str, Any]]) -> str:
    """Paper-versus-ours table as text."""
    lines = [
        "N = 4, δ̄ = [0.5, 2.5]      paper e_pos   ours (model)   ours (sensor)   mean comm set",
    ]
    for name in ("nominal", "approximate", "exact"):
        row = table[name]
        lines.append(
            f"  {name:24s} {row['paper']:10.4f}   {row['e_pos']:12.6f}"
            f"   {row['sensor_e_pos']:13.6f}   {_comm(row['mean_comm_set']):>13s}"
        )
    return "\n".join(lines)


def reproduce(
    out: Path, *, quick: bool = False, progress: bool = True, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run everything; write ``out/results.json``, the figures and animations; return results."""
    from . import _figures  # matplotlib only when figures are drawn

    out.mkdir(parents=True, exist_ok=True)
    cutoffs = SWEEP_QUICK if quick else SWEEP_FULL
    base = Scenario(vehicles=4, cutoff=(0.5, 2.5))
    t0 = time.perf_counter()
    steps = ["table (model)", "table (sensor)", "sweep", "figures", "animations"]
    bar = tqdm(total=len(steps), disable=not progress, desc="reproduce", unit="stage")

    runs: dict[str, CrossingResult] = {}
    sensor: dict[str, CrossingResult] = {}
    for meas, store in (("model", runs), ("sensor", sensor)):
        bar.set_postfix_str(f"table ({meas})")
        for name in ("nominal", "approximate", "exact"):
            store[name] = simulate(base.with_(controller=name, measurement=meas))
        bar.update()
    table = {
        name: {
            "e_pos": runs[name].e_pos,
            "paper": PAPER_TABLE[name],
            "e_max": runs[name].e_max,
            "mean_comm_set": runs[name].mean_comm_set,
            "sensor_e_pos": sensor[name].e_pos,
            "sensor_e_max": sensor[name].e_max,
        }
        for name in ("nominal", "approximate", "exact")
    }

    bar.set_postfix_str("sweep")
    sw = Scenario(vehicles=10, controller="approximate")
    sweep_runs = simulate_cutoffs(sw, [(d, d) for d in cutoffs])
    sweep = [_sweep_row(d, r) for d, r in zip(cutoffs, sweep_runs, strict=True)]
    refs = {name: simulate(sw.with_(controller=name)) for name in ("exact", "nominal")}
    bar.update()

    bar.set_postfix_str("figures")
    figs = {
        "fig2_downwash": _figures.fig_downwash(out / "fig2_downwash.png", rho=base.rho),
        "fig3_error": _figures.fig_errors(out / "fig3_error.png", runs),
        "fig4_trajectories": _figures.fig_trajectories(out / "fig4_trajectories.png", runs),
        "fig5_sweep": _figures.fig_sweep(
            out / "fig5_sweep.png",
            sweep,
            float(np.median(refs["exact"].e_pos_per_vehicle)),
            float(np.median(refs["nominal"].e_pos_per_vehicle)),
        ),
    }
    bar.update()

    bar.set_postfix_str("animations")
    torque_run = simulate(base.with_(controller="exact", torque=True))
    frames = 20 if quick else 50
    figs["anim_crossing"] = _figures.animate(out / "crossing.gif", runs["exact"], frames=frames)
    figs["anim_crossing_torque"] = _figures.animate(
        out / "crossing_torque.gif", torque_run, frames=frames,
        title="exact controller, drag torque on",
    )  # fmt: skip
    bar.update()
    bar.close()

    results: dict[str, Any] = {
        "paper_table": table,
        "sweep": sweep,
        "sweep_reference": {
            name: {
                "e_pos": refs[name].e_pos,
                "e_pos_median": float(np.median(refs[name].e_pos_per_vehicle)),
                "mean_comm_set": refs[name].mean_comm_set,
            }
            for name in ("exact", "nominal")
        },
        "torque_run": {"exact_e_pos": torque_run.e_pos},
        # Size of each vehicle's communication set at every step (rows: steps, columns: vehicles).
        "comm_sets": {name: runs[name].comm.tolist() for name in runs},
        "acceptance": acceptance(table, sweep),
        "figures": {k: str(v.name) for k, v in figs.items()},
        "settings": {
            "table_scenario": base.to_dict(),
            "sweep_scenario": sw.to_dict(),
            "sweep_cutoffs": list(cutoffs),
            "quick": quick,
            "initial_state": "on the reference, attitude and thrust from the exact flat map "
            "(trimmed for the true downwash)",
            "wall_time_s": round(time.perf_counter() - t0, 2),
        },
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    log(format_table(table))
    log("cut-off sweep (N = 10): d, median e_pos [IQR], mean comm set")
    for s in sweep:
        log(
            f"  d = {s['cutoff']:4.1f} m: {s['e_pos_median']:.5f} "
            f"[{s['e_pos_q1']:.5f}, {s['e_pos_q3']:.5f}]  comm {_comm(s['mean_comm_set'])}"
        )
    log(f"  exact {refs['exact'].e_pos:.6f}, nominal {refs['nominal'].e_pos:.5f}")
    log("acceptance: " + ", ".join(f"{k}={v}" for k, v in results["acceptance"].items()))
    log(
        f"wrote {out / 'results.json'} and {len(figs)} figures "
        f"in {results['settings']['wall_time_s']} s"
    )
    return results
