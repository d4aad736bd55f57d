"""The result of one closed-loop run: named series, error metrics, save and plot."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run, sampled after each step k = 1..K (t = k·dt).

    Attributes:
        t: (K,) [s].
        outputs: flat outputs y = x_1, (K, N, m).
        references: y_ref at the same instants, (K, N, m).
        inputs: U applied over each step, (K, N, m).
        states: full states (K, N, r, m), or None if not recorded.
        comm: size of each agent's communication set at each step (K, N), or None.
        channels: named per-agent series (K, N) that the system supplied (e.g. "thrust").
        dt: the control period [s].
        timing: wall times of the compiled loop: "compile_s" and "run_s".
        meta: free-form labels (controller, scenario) carried into ``summary``.
    """

    t: np.ndarray
    outputs: np.ndarray
    references: np.ndarray
    inputs: np.ndarray
    states: np.ndarray | None = None
    comm: np.ndarray | None = None
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    dt: float = 0.0
    timing: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def errors(self) -> np.ndarray:
        """‖y^i(kτ) − y^i_ref(kτ)‖, shape (K, N)."""
        return np.linalg.norm(self.outputs - self.references, axis=-1)

    @property
    def duration(self) -> float:
        """K·dt [s]."""
        return float(self.t.shape[0] * self.dt)

    @property
    def e_pos(self) -> float:
        """The paper's mean output error: τ/(N T) Σ_i Σ_k ‖y^i(kτ) − y^i_ref(kτ)‖."""
        N = self.errors.shape[1]
        return float(self.dt / (N * self.duration) * self.errors.sum())

    @property
    def e_pos_per_vehicle(self) -> np.ndarray:
        """The same mean for each agent alone, (N,)."""
        return self.dt / self.duration * self.errors.sum(axis=0)

    @property
    def e_max(self) -> float:
        """Largest output error over agents and time."""
        return float(self.errors.max())

    @property
    def mean_comm_set(self) -> float:
        """Mean communication-set size over agents and steps (0 if not recorded)."""
        return 0.0 if self.comm is None else float(self.comm.mean())

    def summary(self) -> dict[str, Any]:
        """Scalars for JSON output."""
        out: dict[str, Any] = {
            "e_pos": self.e_pos,
            "e_max": self.e_max,
            "mean_comm_set": self.mean_comm_set,
            "max_comm_set": 0 if self.comm is None else int(self.comm.max()),
            "e_pos_per_vehicle": self.e_pos_per_vehicle.tolist(),
            **{f"min_{k}": float(v.min()) for k, v in self.channels.items()},
            "timing": dict(self.timing),
        }
        out.update(self.meta)
        return out

    def save(self, path: str | Path) -> Path:
        """Write the summary and every recorded series (states included) as JSON."""
        series: dict[str, Any] = {
            "t": self.t.tolist(),
            "outputs": self.outputs.tolist(),
            "references": self.references.tolist(),
            "inputs": self.inputs.tolist(),
        }
        if self.states is not None:
            series["states"] = self.states.tolist()
        if self.comm is not None:
            series["comm"] = self.comm.tolist()
        series.update({k: v.tolist() for k, v in self.channels.items()})
        out = Path(path)
        out.write_text(json.dumps({**self.summary(), "series": series}))
        return out

    def figure(self, title: str = "") -> Any:
        """Outputs with references (left, first two output coordinates) and per-agent error."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        m = self.outputs.shape[-1]
        for i in range(self.outputs.shape[1]):
            if m >= 2:
                ax1.plot(self.references[:, i, 0], self.references[:, i, 1], ":", color="grey")
                ax1.plot(self.outputs[:, i, 0], self.outputs[:, i, 1], label=f"agent {i}")
            else:
                ax1.plot(self.t, self.references[:, i, 0], ":", color="grey")
                ax1.plot(self.t, self.outputs[:, i, 0], label=f"agent {i}")
            ax2.semilogy(self.t, np.maximum(self.errors[:, i], 1e-12), label=f"agent {i}")
        ax1.set_xlabel("y₁" if m >= 2 else "t [s]")
        ax1.set_ylabel("y₂" if m >= 2 else "y")
        ax2.set_xlabel("time t [s]")
        ax2.set_ylabel("output error ‖y − y_ref‖")
        ax1.set_title(title or f"e_pos = {self.e_pos:.3g}")
        if self.outputs.shape[1] <= 12:
            ax2.legend(fontsize=7)
        fig.tight_layout()
        return fig

    def plot(self, path: str | Path, title: str = "") -> Path:
        """Save :meth:`figure` as a PNG."""
        out = Path(path)
        self.figure(title).savefig(out, dpi=110)
        return out
