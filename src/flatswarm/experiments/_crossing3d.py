"""The 3D crossing's table and figures: layers of quadrotors crossing over one another under
axisymmetric downwash.

The run itself is the one composition of every vehicle (``_simulation.py``) with
``Scenario(system="quadrotor3d")``; these are the 3D vehicle's words for its result.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..simulation._result import drawn
from ._scenario import Scenario
from ._simulation import CrossingResult, simulate


def table3d(
    sc: Scenario | None = None, controllers: tuple[str, ...] = ("exact", "approximate", "nominal")
) -> dict[str, dict[str, Any]]:
    """The 3D table: per controller, e_pos and e_max [m], mean communication set, the largest
    downward force [N] and wall times [s] (default: the 3D default scenario)."""
    base = sc if sc is not None else Scenario(system="quadrotor3d")
    out: dict[str, dict[str, Any]] = {}
    for name in controllers:
        r = simulate(base.with_(controller=name))
        out[name] = {
            "e_pos": r.e_pos,
            "e_max": r.e_max,
            "yaw_error_max": r.yaw_error_max,
            "mean_comm_set": r.result.mean_comm_set,
            "max_downwash": (
                -r.result.channel_range["downwash"][0]
                if "downwash" in r.result.channel_range
                else None
            ),
            "wall_s": dict(r.result.timing),
        }
    return out


def _views(axes: Any) -> tuple[Any, Any]:
    ax1, ax2 = axes
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("altitude z [m]")
    ax1.set_title("side view (x–z)")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view (x–y)")
    ax2.set_aspect("equal", adjustable="datalim")
    return ax1, ax2


def plot3d(res: CrossingResult, path: str | Path) -> Path:
    """Two-view projection (x–z and x–y) of trajectories (solid) and references (dotted), and
    the altitude error z − z_ref over time (the downwash's mark, too small to see in metres), PNG.
    """
    from matplotlib.figure import Figure  # here: a vehicle's process never draws

    fig = Figure(figsize=(13, 4.2))
    ax1, ax2 = _views(fig.subplots(1, 3)[:2])
    ax3 = fig.axes[2]
    P, R = res.positions, res.references
    every = max(1, P.shape[0] // 20)  # markers: a layer flying along y is a point in x–z
    shown = drawn(P.shape[1])
    for i in shown:
        (line,) = ax1.plot(P[:, i, 0], P[:, i, 2], lw=1.2, marker=".", markevery=every,
                           label=f"vehicle {i}")  # fmt: skip
        ax1.plot(R[:, i, 0], R[:, i, 2], ":", color="grey", lw=0.8)
        ax2.plot(P[:, i, 0], P[:, i, 1], lw=1.2, color=line.get_color())
        ax2.plot(R[:, i, 0], R[:, i, 1], ":", color="grey", lw=0.8)
        ax3.plot(res.t, 1e3 * (P[:, i, 2] - R[:, i, 2]), lw=1.2, color=line.get_color())
    ax1.set_ylim(R[..., 2].min() - 0.5, R[..., 2].max() + 0.5)
    if P.shape[1] <= 12:
        ax1.legend(fontsize=7, loc="lower right")
    ax3.set_xlabel("t [s]")
    ax3.set_ylabel("z − z_ref [mm]")
    ax3.set_title("altitude error")
    some = f" ({shown.size} of {P.shape[1]} vehicles drawn)" if shown.size < P.shape[1] else ""
    fig.suptitle(f"3D crossing, {res.scenario.controller}: e_pos = {res.e_pos:.3g} m{some}")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    return out


def animate3d(res: CrossingResult, path: str | Path, frames: int = 40) -> Path:
    """GIF of the crossing in both views, with downwash arrows in the side view (the largest
    force drawn 0.5 m long: 3D forces are a few hundredths of a newton)."""
    from matplotlib import animation
    from matplotlib.figure import Figure

    P, R, F = res.positions, res.references, res.downwash
    peak = max(float(np.abs(F).max()), 1e-12)
    F = F * (0.5 / peak)
    K, N, _ = P.shape
    idx = np.linspace(0, K - 1, frames).astype(int)
    fig = Figure(figsize=(8, 3.4))
    ax1, ax2 = _views(fig.subplots(1, 2))
    for i in range(N):
        ax1.plot(R[:, i, 0], R[:, i, 2], ":", color="grey", lw=0.8)
        ax2.plot(R[:, i, 0], R[:, i, 1], ":", color="grey", lw=0.8)
    ax1.set_ylim(R[..., 2].min() - 0.7, R[..., 2].max() + 0.5)
    side = ax1.scatter(P[0, :, 0], P[0, :, 2], c="k", s=16, zorder=3)
    top = ax2.scatter(P[0, :, 0], P[0, :, 1], c="k", s=16, zorder=3)
    quiv = ax1.quiver(P[0, :, 0], P[0, :, 2], np.zeros(N), F[0], color="tab:red",
                      angles="xy", scale_units="xy", scale=1.0)  # fmt: skip
    label = ax1.text(0.02, 0.92, "", transform=ax1.transAxes)
    fig.suptitle(
        f"3D crossing, {res.scenario.controller} controller (downwash: 0.5 m = {peak:.2g} N)"
    )
    fig.tight_layout()

    def update(f: int) -> tuple[Any, ...]:
        k = idx[f]
        side.set_offsets(P[k][:, [0, 2]])
        top.set_offsets(P[k][:, :2])
        quiv.set_offsets(P[k][:, [0, 2]])
        quiv.set_UVC(np.zeros(N), F[k])
        label.set_text(f"t = {res.t[k]:.2f} s")
        return side, top, quiv, label

    anim = animation.FuncAnimation(fig, update, frames=frames, blit=False)
    out = Path(path)
    anim.save(out, writer=animation.PillowWriter(fps=10), dpi=70)
    return out
