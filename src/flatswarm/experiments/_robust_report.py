"""The robustness study's report: its rows as text tables, and one figure per axis."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ._robust_axes import _VALUE_KEY, AXES, KINDS


def _what(s: dict[str, Any]) -> str:
    """N and, for a Setup, its name."""
    if "scenario" in s:
        return f"N = {s['scenario']['vehicles']}"
    return f"{s['setup']['name']}, N = {s['setup']['n']}"


def _value_text(axis: str, v: Any) -> str:
    if axis == "noise":
        return f"{v:.0e}" if v else "0"
    if axis == "loss":
        return f"{100 * v:.0f} %"
    return str(v)


def _num(v: float | None) -> str:
    return "—" if v is None else f"{v:.3e}"


def format_robustness(result: dict[str, Any]) -> str:
    """The result's rows as plain-text tables, one per axis."""
    s = result["settings"]
    lines = [
        f"robustness Monte Carlo: {_what(s)}, {s['seeds']} seeds per point, "
        f"seed {s['seed']}{', quick' if s['quick'] else ''}, {s['wall_s']:.1f} s"
    ]
    for axis in AXES:
        if not result.get(axis):
            continue
        key = _VALUE_KEY[axis]
        lines.append("")
        lines.append(f"{axis}: e_pos [m], quantiles over the runs that did not fail")
        w = max([12, *(len(r["controller"]) for r in result[axis])])  # a Setup's name
        lines.append(
            f"  {'controller':<{w}} {'meas.':<7} {key:>9} {'median':>10} {'q1':>10} {'q3':>10} "
            f"{'failed':>9}"
        )
        for r in result[axis]:
            lines.append(
                f"  {r['controller']:<{w}} {r['measurement']:<7} {_value_text(axis, r[key]):>9} "
                f"{_num(r['e_pos_median']):>10} {_num(r['e_pos_q1']):>10} "
                f"{_num(r['e_pos_q3']):>10} {r['failures']:>4}/{r['seeds']:<4}"
            )
    return "\n".join(lines)


def _column(rows: list[dict[str, Any]], name: str) -> np.ndarray:
    return np.array([np.nan if r[name] is None else r[name] for r in rows], float)


def plot_robustness(result: dict[str, Any], out: Path) -> list[Path]:
    """One PNG per axis in ``out`` (one panel per measurement): the median e_pos of each
    controller with its IQR, as a band (or bars, for the mismatch cases).

    Noise is drawn against σ on log axes, σ = 0 as a dotted line (the clean run); the failures
    are written beside every point that had any.
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    colors = dict(zip(KINDS, ("tab:red", "tab:orange", "tab:blue"), strict=True))
    s = result["settings"]
    kinds = list(s.get("controllers", KINDS))
    for axis in AXES:
        if not result.get(axis):
            continue
        key = _VALUE_KEY[axis]
        meas = list(dict.fromkeys(r["measurement"] for r in result[axis]))
        fig = Figure(figsize=(6.4 * len(meas), 4.2))
        axs = fig.subplots(1, len(meas), squeeze=False)
        for ax, me in zip(axs[0], meas, strict=True):
            mine = [r for r in result[axis] if r["measurement"] == me]
            values = list(dict.fromkeys(r[key] for r in mine))
            for kind in kinds:
                rows = [r for r in mine if r["controller"] == kind]
                if not rows:
                    continue
                c = colors.get(kind, "tab:green")
                shift = kinds.index(kind) - (len(kinds) - 1) / 2
                med, lo, hi = (_column(rows, n) for n in ("e_pos_median", "e_pos_q1", "e_pos_q3"))
                if axis == "mismatch":
                    x = np.array([values.index(r[key]) for r in rows]) + 0.15 * shift
                    ax.errorbar(x, med, yerr=[med - lo, hi - med], fmt="o", color=c, capsize=3,
                                label=kind)  # fmt: skip
                else:
                    x = np.array([r[key] for r in rows], float)
                    on = x > 0 if axis == "noise" else np.ones(len(x), bool)
                    ax.plot(x[on], med[on], "o-", color=c, label=kind)
                    ax.fill_between(x[on], lo[on], hi[on], color=c, alpha=0.2)
                    if not on.all() and np.isfinite(med[~on][0]):
                        ax.axhline(med[~on][0], color=c, ls=":", lw=1)
                for xi, r, m in zip(x, rows, med, strict=True):
                    if r["failures"] and np.isfinite(m) and xi > (0 if axis == "noise" else -1):
                        ax.annotate(f"{r['failures']}/{r['seeds']} failed", (xi, m),
                                    xytext=(0, -14 - 9 * kinds.index(kind)), ha="center",
                                    textcoords="offset points", fontsize=7, color=c)  # fmt: skip
            if axis == "noise":
                ax.set_xscale("log")
                what = "p [m], v [m/s], a [m/s²]" if "scenario" in s else "each measured derivative"
                ax.set_xlabel(f"σ on {what} (dotted: σ = 0)")
            elif axis == "loss":
                ax.set_xlabel("message loss probability")
            else:
                ax.set_xticks(np.arange(len(values)), [str(v) for v in values])
                ax.set_xlabel("mismatched plant parameters")
            ax.set_yscale("log")
            ax.set_ylabel("e_pos [m] (median, IQR)")
            sep = " " if "scenario" in s else "\n"  # a Setup's name may be long
            ax.set_title(f"{axis}, {me} measurement:{sep}{_what(s)}, {s['seeds']} seeds per point")
            ax.legend()
        fig.tight_layout()
        p = out / f"robustness_{axis}.png"
        fig.savefig(p, dpi=110)
        paths.append(p)
    return paths
