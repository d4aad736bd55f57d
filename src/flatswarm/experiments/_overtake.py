"""Overtaking in altitude: the exact model with an order re-derived from the state at each step.

The paper's exact model is lower-triangular only in the altitude order; a fixed (index) order
rejects any run in which two interacting vehicles swap altitude. With ``ordering = "altitude"``
the downwash coupling carries an order key (minus the altitude), and Theorem 2's top-down pass
runs in the state's order inside jit, sorted on primal values, with no recompile. The scenario
(``examples/scenarios/overtake.toml``, :data:`OVERTAKE`): the lower of two crossing vehicles climbs
past the other while horizontally ≥ 1 m away, then they cross with the order reversed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError
from ._scenario import Scenario
from ._simulation import CrossingResult, simulate

#: The shipped scenario (``examples/scenarios/overtake.toml`` holds the same fields; tested).
OVERTAKE = Scenario(
    vehicles=2, controller="exact", ordering="altitude", duration=10.0, dt=0.01, speed=0.5,
    spacing=1.0, climbs=((1, 2.0, 0.5, 4.0),),
)  # fmt: skip


def run_overtake(sc: Scenario = OVERTAKE) -> tuple[dict[str, Any], dict[str, CrossingResult]]:
    """Exact, Approximate and Nominal with the state's order, plus Exact with the index order
    (which is rejected: its error and the time are reported), and Exact on the same climb
    without downwash (ρ = 0), which isolates what the climb alone costs a sampled controller.

    Returns ``(table, runs)``: the JSON-able table and the three runs by controller.
    """
    rows: dict[str, Any] = {}
    runs: dict[str, CrossingResult] = {}
    for name in ("exact", "approximate", "nominal"):
        t0 = time.perf_counter()
        res = simulate(sc.with_(controller=name), record=True)
        runs[name] = res
        wall = time.perf_counter() - t0
        rows[name] = {"e_pos": res.e_pos, "e_max": res.e_max,
                      "mean_comm_set": res.mean_comm_set, "wall_s": wall}  # fmt: skip
    free = simulate(sc.with_(controller="exact", rho=0.0), record=False)
    rows["exact_without_downwash"] = {"e_pos": free.e_pos, "e_max": free.e_max}
    try:
        fixed = simulate(sc.with_(controller="exact", ordering="index"), record=False)
        rows["exact_index_order"] = {"e_pos": fixed.e_pos, "e_max": fixed.e_max, "error": None}
    except FlatswarmError as exc:
        rows["exact_index_order"] = {"e_pos": None, "e_max": None, "error": str(exc)}
    return {"scenario": sc.to_dict(), "rows": rows}, runs


def format_overtake(table: dict[str, Any]) -> str:
    """The overtake table as text."""
    lines = ["overtake (N = 2, the lower vehicle climbs past the other): e_pos / e_max [m]"]
    for name, r in table["rows"].items():
        if r.get("error"):
            lines.append(f"  {name:24s} rejected: {r['error']}")
        else:
            lines.append(f"  {name:24s} {r['e_pos']:.3e} / {r['e_max']:.3e}")
    return "\n".join(lines)


def overtake_figures(out: Path, runs: dict[str, CrossingResult]) -> list[Path]:
    """Trajectories and errors (PNG) and an animation (GIF) of the swap."""
    from ._figures import animate, fig_errors, fig_trajectories

    out.mkdir(parents=True, exist_ok=True)
    paths = [
        fig_trajectories(out / "overtake_trajectories.png", runs),
        fig_errors(out / "overtake_error.png", runs),
        animate(out / "overtake.gif", runs["exact"], title="overtake: exact model, state order"),
    ]
    return paths
