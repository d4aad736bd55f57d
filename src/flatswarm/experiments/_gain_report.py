"""The gain trade-off's report: its findings, its table and its figure.

The findings read the sweep's rows (see :mod:`flatswarm.experiments._gains`): the paper point's
e_pos and effort per controller, and the smallest q at which a weaker model matches a stronger
one's paper point, interpolated in log q between the bracketing grid points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

#: The paper's weight (Q = 100·I); always swept, since the findings and the figure refer to it.
PAPER_Q = 100.0
#: Controllers swept, in the order they are reported.
GAIN_CONTROLLERS: tuple[str, ...] = ("nominal", "approximate", "exact")


def _curve(rows: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return sorted(
        (r for r in rows if r["controller"] == kind and r["failed"] is None), key=lambda r: r["q"]
    )


def _at(rows: list[dict[str, Any]], kind: str, q: float) -> dict[str, Any] | None:
    return next((r for r in _curve(rows, kind) if r["q"] == q), None)


def _match(rows: list[dict[str, Any]], kind: str, target: dict[str, Any]) -> dict[str, Any]:
    """Smallest q at which ``kind``'s e_pos reaches target's, interpolated on the log grid."""
    curve = _curve(rows, kind)
    goal = target["e_pos"]
    i = next((j for j, r in enumerate(curve) if r["e_pos"] <= goal), None)
    out: dict[str, Any] = {"controller": kind, "target_e_pos": goal, "target_effort":
                           target["effort"]}  # fmt: skip
    if i is None:
        best = min(curve, key=lambda r: r["e_pos"]) if curve else None
        return {**out, "reached": False, "q": None, "bracket": None,
                "best_e_pos": None if best is None else best["e_pos"],
                "best_q": None if best is None else best["q"]}  # fmt: skip
    hi = curve[i]
    grid = {"q_grid": hi["q"], "effort_ratio_grid": hi["effort"] / target["effort"]}
    if i == 0:  # already at the smallest q swept: no lower bracket
        return {**out, "reached": True, "q": None, "bracket": [None, hi["q"]], **grid,
                "effort_ratio": None}  # fmt: skip
    lo = curve[i - 1]
    # log e_pos and log effort are close to linear in log q between grid points.
    s = (math.log(goal) - math.log(lo["e_pos"])) / (math.log(hi["e_pos"]) - math.log(lo["e_pos"]))
    q = math.exp(math.log(lo["q"]) + s * (math.log(hi["q"]) - math.log(lo["q"])))
    eff = math.exp(math.log(lo["effort"]) + s * (math.log(hi["effort"]) - math.log(lo["effort"])))
    return {**out, "reached": True, "q": q, "bracket": [lo["q"], hi["q"]], **grid,
            "effort": eff, "effort_ratio": eff / target["effort"]}  # fmt: skip


def gain_findings(
    rows: list[dict[str, Any]], kinds: Sequence[str] = GAIN_CONTROLLERS
) -> dict[str, Any]:
    """The paper point's e_pos and effort per controller, and, for each weaker model, the
    smallest q at which it matches a stronger model's paper point and what that costs in effort
    (interpolated in log q between the bracketing grid points, which are given too). ``kinds``:
    the controllers swept (a Setup's sweep has one, so no matches)."""
    paper = {k: _at(rows, k, PAPER_Q) for k in kinds}
    out: dict[str, Any] = {
        "paper_point": {
            k: None if p is None else {"e_pos": p["e_pos"], "effort": p["effort"]}
            for k, p in paper.items()
        },
        "failed": sum(r["failed"] is not None for r in rows),
        "monotone_e_pos": {
            k: all(a["e_pos"] >= b["e_pos"] for a, b in pairwise(c))
            for k in kinds
            for c in [_curve(rows, k)]
        },
    }
    for weak, strong in (("nominal", "approximate"), ("nominal", "exact"),
                         ("approximate", "exact")):  # fmt: skip
        if weak not in kinds or strong not in kinds:
            continue
        tgt = paper[strong]
        out[f"{weak}_matches_{strong}"] = None if tgt is None else _match(rows, weak, tgt)
    return out


def format_gains(result: dict[str, Any]) -> str:
    """The sweep as a plain-text table, then the findings in words."""
    st = result.get("settings", {})
    planar = st.get("setup") is None
    w = max([12, *(len(r["controller"]) + 1 for r in result["rows"])])  # a Setup's name
    head = f"{'controller':<{w}}{'q':>9}{'e_pos':>12}{'e_max':>12}"
    head += f"{'peak|T̈|':>11}{'peak|τ|':>11}" if planar else f"{'peak|u_k|':>22}"
    lines = [head + f"{'effort':>12}  failed"]
    for r in result["rows"]:
        if r["failed"] is not None:
            lines.append(f"{r['controller']:<{w}}{r['q']:>9.3g}  FAILED: {r['failed']}")
            continue
        peaks = (
            f"{r['peak_Tddot']:>11.4g}{r['peak_tau']:>11.4g}"
            if planar
            else f"{', '.join(f'{v:.3g}' for v in r['peak_u']):>22}"
        )
        lines.append(
            f"{r['controller']:<{w}}{r['q']:>9.3g}{r['e_pos']:>12.4e}{r['e_max']:>12.4e}"
            f"{peaks}{r['effort']:>12.4e}  -"
        )
    if not planar:
        lines.append(f"NMPC rows {st['nmpc']}")
    for r in result.get("nmpc_rows", []):
        if r["failed"] is not None:
            lines.append(f"{'nmpc-nominal':<12}{r['q']:>9.3g}  FAILED: {r['failed']}")
            continue
        lines.append(
            f"{'nmpc-nominal':<12}{r['q']:>9.3g}{r['e_pos']:>12.4e}{r['e_max']:>12.4e}"
            f"{r['peak_Tddot']:>11.4g}{r['peak_tau']:>11.4g}{r['effort']:>12.4e}  "
            f"(q column: w_pos; {r['solver_failures']} failed solves)"
        )
    f = result["findings"]
    for key in (
        "nominal_matches_approximate",
        "nominal_matches_exact",
        "approximate_matches_exact",
    ):
        mt = f.get(key)
        if mt is None:
            continue
        weak, strong = key.split("_matches_")
        what = f"{weak} reaches {strong}'s e_pos at q = {PAPER_Q:g} ({mt['target_e_pos']:.4g} m)"
        if not mt["reached"]:
            lines.append(f"{what}: not within the sweep (best {mt['best_e_pos']:.4g} m at "
                         f"q = {mt['best_q']:.3g})")  # fmt: skip
        elif mt["q"] is None:
            lines.append(f"{what}: already at the smallest q swept ({mt['q_grid']:.3g})")
        else:
            lo, hi = mt["bracket"]
            lines.append(
                f"{what}: at q ≈ {mt['q']:.3g} (between grid points {lo:.3g} and {hi:.3g}), "
                f"effort {mt['effort_ratio']:.3g}× {strong}'s at q = {PAPER_Q:g} "
                f"({mt['effort_ratio_grid']:.3g}× at grid q = {hi:.3g})"
            )
    return "\n".join(lines)


def plot_gains(result: dict[str, Any], path: Path) -> Path:
    """Log-log e_pos against effort, one curve per controller, q at every other decade, the paper's
    point (q = 100) starred; failed points are left out (they are in the table)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    fig = Figure(figsize=(6.4, 4.8))
    ax = fig.subplots()
    for kind in result["settings"].get("controllers", GAIN_CONTROLLERS):
        curve = _curve(result["rows"], kind)
        if not curve:
            continue
        eff = [r["effort"] for r in curve]
        err = [r["e_pos"] for r in curve]
        (line,) = ax.loglog(eff, err, "o-", ms=4, label=kind)
        for r in curve:
            if r["q"] == PAPER_Q:
                ax.loglog(r["effort"], r["e_pos"], "*", ms=14, color=line.get_color(), mec="k")
            if float(np.log10(r["q"]) / 2).is_integer():  # q = 1, 100, 10^4
                ax.annotate(f"q={r['q']:g}", (r["effort"], r["e_pos"]), fontsize=7,
                            xytext=(4, 3), textcoords="offset points")  # fmt: skip
    nm = [r for r in result.get("nmpc_rows", []) if r["failed"] is None]
    if nm:
        ax.loglog([r["effort"] for r in nm], [r["e_pos"] for r in nm], "s--", ms=4, color="k",
                  label="NMPC, nominal model (w_pos swept)")  # fmt: skip
        for r in nm:
            ax.annotate(f"w={r['q']:g}", (r["effort"], r["e_pos"]), fontsize=7,
                        xytext=(4, -9), textcoords="offset points")  # fmt: skip
    ax.plot([], [], "*", ms=10, color="grey", mec="k", label=f"paper (q = {PAPER_Q:g})")
    ax.set_xlabel("control effort ∫‖u‖² dt (sum over vehicles)")
    ax.set_ylabel("e_pos [m]")
    n = result["settings"]["vehicles"]
    ax.set_title(f"Gain trade-off, N = {n}: Q = q·I, R = {result['settings']['r_weight']:g}·I")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    out = Path(path)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out
