"""Figures of the paper (Figs. 2–5) and the crossing animation, as PNG and GIF files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from matplotlib import animation
from matplotlib.figure import Figure

from ..systems import downwash_force, load_quadrotor_params
from ._simulation import CrossingResult

COLORS = {"nominal": "tab:red", "approximate": "tab:orange", "exact": "tab:blue"}


def fig_downwash(path: Path, rho: float = 1.0, dys: Sequence[float] = (0.5, 1.0, 1.5, 2.0)) -> Path:
    """Fig. 2: F_D against δx at several δy, for T = m g."""
    p = load_quadrotor_params(rho=rho)
    dx = np.linspace(-1.5, 1.5, 301)
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for dy in dys:
        d = jnp.stack([jnp.asarray(dx), jnp.full(dx.shape, dy)], axis=-1)
        ax.plot(
            dx,
            np.asarray(downwash_force(d, jnp.asarray(p.mass * p.gravity), p)),
            label=f"δy = {dy:g} m",
        )
    ax.set_xlabel("horizontal separation δx [m]")
    ax.set_ylabel("downwash force F_D [N]")
    ax.set_title(f"Downwash force on the lower vehicle (T = mg, ρ = {rho:g} kg/m³)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def fig_errors(path: Path, runs: dict[str, CrossingResult]) -> Path:
    """Fig. 3: position error over time, averaged over the vehicles, per controller."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for name, res in runs.items():
        e = res.errors.mean(axis=1)
        ax.semilogy(res.t, np.maximum(e, 1e-12), label=f"{name} (e_pos = {res.e_pos:.2g} m)",
                    color=COLORS.get(name))  # fmt: skip
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("mean position error [m]")
    ax.set_title("Tracking error, averaged over vehicles")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def fig_trajectories(path: Path, runs: dict[str, CrossingResult]) -> Path:
    """Fig. 4: trajectories with their references (dotted grey), one panel per controller."""
    fig = Figure(figsize=(5 * len(runs), 4))
    axes = fig.subplots(1, len(runs), sharey=True, squeeze=False)
    for ax, (name, res) in zip(axes[0], runs.items(), strict=True):
        for i in range(res.positions.shape[1]):
            ax.plot(res.references[:, i, 0], res.references[:, i, 1], ":", color="grey")
            (line,) = ax.plot(res.positions[:, i, 0], res.positions[:, i, 1], label=f"vehicle {i}")
            # Start (circle) and end (arrow head): the two groups fly in opposite directions.
            ax.plot(*res.positions[0, i], "o", color=line.get_color(), ms=4)
            ax.annotate("", xy=res.positions[-1, i], xytext=res.positions[-8, i],
                        arrowprops={"arrowstyle": "->", "color": line.get_color()})  # fmt: skip
        ax.set_title(f"{name}: e_pos = {res.e_pos:.2g} m (o start, → end)")
        ax.set_xlabel("x [m]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("altitude y [m]")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def fig_sweep(path: Path, sweep: list[dict[str, Any]], exact: float, nominal: float) -> Path:
    """Fig. 5: per-vehicle e_pos median with IQR bars against the cut-off, and comm-set size.

    ``exact`` and ``nominal`` are the per-vehicle medians of those controllers, like the bars.
    """
    d = np.array([s["cutoff"] for s in sweep])
    med = np.array([s["e_pos_median"] for s in sweep])
    q1 = np.array([s["e_pos_q1"] for s in sweep])
    q3 = np.array([s["e_pos_q3"] for s in sweep])
    comm = np.array([s["mean_comm_set"] for s in sweep])
    fig = Figure(figsize=(6.5, 4.8))
    ax = fig.subplots()
    ax.errorbar(d, med, yerr=[med - q1, q3 - med], fmt="o-", capsize=3, color=COLORS["approximate"],
                label="approximate (median, IQR over vehicles)")  # fmt: skip
    ax.axhline(exact, color=COLORS["exact"], ls="--", label=f"exact, median ({exact:.2g} m)")
    ax.axhline(
        nominal, color=COLORS["nominal"], ls="--", label=f"nominal, median ({nominal:.2g} m)"
    )
    ax.set_yscale("log")
    ax.set_xlabel("cut-off δ̄ = [d, d], d [m]")
    ax.set_ylabel("mean position error e_pos [m]")
    ax2 = ax.twinx()
    ax2.plot(d, comm, "s:", color="tab:green", label="mean communication set")
    ax2.set_ylabel("mean communication-set size [vehicles]", color="tab:green")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    fig.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="lower center", ncol=2)
    ax.set_title(f"Cut-off sweep, N = {sweep[0].get('vehicles', '?')}")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(path, dpi=120)
    return path


def animate(path: Path, res: CrossingResult, frames: int = 50, title: str = "") -> Path:
    """GIF of the crossing with per-vehicle downwash arrows (length ∝ F_D)."""
    K, N, _ = res.positions.shape
    idx = np.linspace(0, K - 1, frames).astype(int)
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    lo, hi = res.references[..., 0].min() - 0.5, res.references[..., 0].max() + 0.5
    ax.set_xlim(lo, hi)
    ax.set_ylim(0, res.references[..., 1].max() + 1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("altitude y [m]")
    for i in range(N):
        ax.plot(res.references[:, i, 0], res.references[:, i, 1], ":", color="grey", lw=0.8)
    dots = ax.scatter(res.positions[0, :, 0], res.positions[0, :, 1], c="k", s=20, zorder=3)
    quiv = ax.quiver(res.positions[0, :, 0], res.positions[0, :, 1], np.zeros(N), res.downwash[0],
                     color="tab:red", angles="xy", scale_units="xy", scale=1.0)  # fmt: skip
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes)
    ax.set_title(title or f"{res.scenario.controller} controller: downwash arrows (1 m per N)")

    def update(f: int) -> tuple[Any, ...]:
        k = idx[f]
        dots.set_offsets(res.positions[k])
        quiv.set_offsets(res.positions[k])
        quiv.set_UVC(np.zeros(N), res.downwash[k])
        label.set_text(f"t = {res.t[k]:.2f} s")
        return dots, quiv, label

    anim = animation.FuncAnimation(fig, update, frames=frames, blit=False)
    anim.save(path, writer=animation.PillowWriter(fps=10))
    return path
