"""Cost against N: flatness Exact and Approximate and the default NMPC on crossings of N vehicles.

For each N, the three controllers run the crossing ``Scenario(vehicles=N, columns=C)`` one after
the other in this process, timed as ``compare`` times them (flatness: the controller step in a
compiled scan over the run's own observations; NMPC: each step's solve), so each N's numbers
share the machine's load. The exponent of each controller is the least-squares slope of
log(ms per step) against log N.

The centralized NMPC's cost grows fast with N (all N(N−1) downwash pairs in every stage of its
NLP); ``nmpc_steps`` caps its closed loop at an N, and every row then also carries its e_pos over
those first steps (``e_pos_nmpc_steps``), so that the errors stay comparable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import FlatswarmError
from ..baselines.nmpc import DEFAULT_SOLVER
from ._compare import REPEATS, _flatness, nmpc_row
from ._scenario import Scenario
from ._setups import scenario_setup

#: The vehicle counts of the full sweep.
VEHICLES = (4, 10, 16, 32)
#: The three controllers, in the order they run at each N.
CONTROLLERS = ("flatness exact", "flatness approximate", "nmpc exact")
#: The quick form (``reproduce --all``, the benchmark's smoke test): seconds, not minutes.
QUICK = {"vehicles": (2, 4), "duration": 0.5, "horizon": 10, "repeats": 3}


def _window(res: Any, steps: int) -> float:
    """e_pos over the first ``steps`` steps of a recorded run."""
    return float(np.mean(res.errors[:steps]))


def compare_n(
    vehicles: Sequence[int] = VEHICLES,
    *,
    columns: int = 1,
    duration: float = 5.0,
    horizon: int = 30,
    solver: str = DEFAULT_SOLVER,
    nmpc_steps: Mapping[int, int] | None = None,
    repeats: int = REPEATS,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """ms per step and e_pos of the three :data:`CONTROLLERS` at each N of ``vehicles``.

    Args:
        vehicles: the N, each ≥ 2 and at least two distinct (the exponent is a fit).
        columns: columns C of every crossing (default 1: the paper's stack, N layers).
        duration: the crossing's T [s]; horizon, solver: the NMPC's (``NMPCOptions``).
        nmpc_steps: {N: steps}: run the NMPC over only its first steps at that N.
        repeats: timed scans per flatness controller.

    Returns:
        ``{"rows": [...], "exponents": {controller: slope}, "settings": {...}}``; a row per
        (N, controller): vehicles, columns, controller, solver, steps (of its closed loop),
        e_pos, e_max, e_pos_nmpc_steps (e_pos over the steps the NMPC ran at this N),
        ms_per_step_median / _p95, speed_ratio (over flatness Exact's at this N),
        solver_failures, build_s (NMPC).
    """
    from ..baselines import NMPCOptions

    ns = [int(n) for n in vehicles]
    if len(set(ns)) < 2 or min(ns) < 2:
        raise FlatswarmError(f"compare_n needs at least two distinct N >= 2, got {list(vehicles)}")
    caps = dict(nmpc_steps or {})
    options = NMPCOptions(horizon=horizon, solver=solver)  # type: ignore[arg-type]
    say = log or (lambda s: None)
    wall0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for n in ns:
        sc = Scenario(vehicles=n, columns=min(columns, n), duration=duration)
        k = min(caps.get(n, sc.steps), sc.steps)
        at_n = []
        for model in ("exact", "approximate"):
            t0 = time.perf_counter()
            r, res = _flatness(scenario_setup(sc.with_(controller=model)), model, repeats)
            at_n.append(_record(n, sc, f"flatness {model}", None, sc.steps, r, _window(res, k)))
            us = r["ms_per_step_median"] * 1e3
            say(f"N = {n} flatness {model}: e_pos {r['e_pos']:.3g}, {us:.1f} µs/step, "
                f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
        r = nmpc_row(sc, "exact", options, steps=k, log=log)
        at_n.append(_record(n, sc, "nmpc exact", solver, r["steps"], r, r["e_pos"]))
        exact_ms = at_n[0]["ms_per_step_median"]
        for row in at_n:
            row["speed_ratio"] = row["ms_per_step_median"] / exact_ms
        rows += at_n
    return {
        "rows": rows,
        "exponents": exponents(rows),
        "settings": {
            "vehicles": ns, "columns": columns, "duration": duration, "dt": sc.dt,
            "horizon": horizon, "solver": solver,
            "nmpc_steps": {str(n): v for n, v in caps.items()},
            "repeats": repeats, "wall_s": time.perf_counter() - wall0,
        },
    }  # fmt: skip


def _record(n: int, sc: Scenario, controller: str, solver: str | None, steps: int,
            r: dict[str, Any], window: float) -> dict[str, Any]:  # fmt: skip
    return {
        "vehicles": n, "columns": sc.columns, "controller": controller, "solver": solver,
        "steps": steps, "e_pos": r["e_pos"], "e_max": r["e_max"], "e_pos_nmpc_steps": window,
        "ms_per_step_median": r["ms_per_step_median"], "ms_per_step_p95": r["ms_per_step_p95"],
        "solver_failures": r["solver_failures"], "build_s": r.get("build_s"),
    }  # fmt: skip


def exponents(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Each controller's fitted log-log exponent: the least-squares slope of log(ms per step
    median) against log N over its rows."""
    out = {}
    for c in dict.fromkeys(r["controller"] for r in rows):
        pts = [(r["vehicles"], r["ms_per_step_median"]) for r in rows if r["controller"] == c]
        n, ms = np.log(np.asarray(pts, dtype=np.float64)).T
        out[c] = float(np.polyfit(n, ms, 1)[0])
    return out


def format_compare_n(result: dict[str, Any]) -> str:
    """The sweep as a text table, then the exponents."""
    s = result["settings"]
    lines = [
        f"cost against N: C = {s['columns']}, {s['duration']:g} s at τ = {s['dt']:g} s, "
        f"NMPC H = {s['horizon']} ({s['solver']})",
        f"{'N':>4s} {'controller':21s} {'steps':>5s} {'e_pos [m]':>10s} {'e_pos@steps':>11s} "
        f"{'ms/step med':>12s} {'p95':>10s} {'× exact':>9s} {'fails':>5s}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['vehicles']:4d} {r['controller']:21s} {r['steps']:5d} {r['e_pos']:10.3e} "
            f"{r['e_pos_nmpc_steps']:11.3e} {r['ms_per_step_median']:12.4g} "
            f"{r['ms_per_step_p95']:10.4g} {r['speed_ratio']:9.3g} {r['solver_failures']:5d}"
        )
    lines.append("log-log exponent of ms/step against N: " + ", ".join(
        f"{c} {e:.2f}" for c, e in result["exponents"].items()))  # fmt: skip
    return "\n".join(lines)


def plot_compare_n(result: dict[str, Any], path: str | Path) -> Path:
    """ms per step against N (log-log, with each fitted exponent) and e_pos against N. Where the
    NMPC ran fewer steps, its point is hollow, and so are every controller's e_pos over those
    steps (the full runs' e_pos stay filled)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    fig = Figure(figsize=(10.0, 4.2))
    ax, ax2 = fig.subplots(1, 2)
    colours = {"flatness exact": "tab:green", "flatness approximate": "tab:orange",
               "nmpc exact": "tab:blue"}  # fmt: skip
    most: dict[int, int] = {}  # the most steps run at each N: the crossing's
    for r in result["rows"]:
        most[r["vehicles"]] = max(most.get(r["vehicles"], 0), r["steps"])
    short = {r["vehicles"] for r in result["rows"] if r["steps"] < most[r["vehicles"]]}
    for c, slope in result["exponents"].items():
        rs = [r for r in result["rows"] if r["controller"] == c]
        n = np.asarray([r["vehicles"] for r in rs], dtype=np.float64)
        ms = np.asarray([r["ms_per_step_median"] for r in rs])
        e, ew = (np.asarray([r[k] for r in rs]) for k in ("e_pos", "e_pos_nmpc_steps"))
        ran_all = np.asarray([r["steps"] == most[r["vehicles"]] for r in rs])
        at_short = np.asarray([r["vehicles"] in short for r in rs])
        col, mark = colours.get(c, "tab:gray"), "s" if c.startswith("nmpc") else "o"
        fit = np.exp(np.polyval(np.polyfit(np.log(n), np.log(ms), 1), np.log(n)))
        ax.loglog(n, fit, "-", color=col, lw=1, label=f"{c}: slope {slope:.2f}")
        ax.loglog(n[ran_all], ms[ran_all], mark, color=col, ms=7)
        ax.loglog(n[~ran_all], ms[~ran_all], mark, mfc="none", color=col, ms=7)
        ax2.loglog(n[ran_all], e[ran_all], mark + ":", color=col, ms=7, lw=0.8, label=c)
        ax2.loglog(n[at_short], ew[at_short], mark, mfc="none", color=col, ms=7)
    for a in (ax, ax2):
        ns = sorted({r["vehicles"] for r in result["rows"]})
        a.set_xticks(ns, [str(v) for v in ns])
        a.minorticks_off()
        a.set_xlabel("vehicles N")
        a.grid(True, which="major", alpha=0.3)
        a.legend(fontsize=8)
    ax.set_ylabel("ms per step (median)")
    ax.set_title("compute per control step (hollow: NMPC over fewer steps)", fontsize=10)
    ax2.set_ylabel("e_pos [m]")
    ax2.set_title("mean position error (hollow: over the NMPC's steps only)", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out
