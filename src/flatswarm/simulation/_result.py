"""The result of one closed-loop run: named series, error metrics, save and plot."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Most agents a figure draws: beyond it, this many evenly spaced ones (their indices kept), so
#: that a short run of 10⁶ vehicles draws in a second, not in tens of minutes.
MAX_DRAWN = 64


def drawn(n: int, most: int = MAX_DRAWN) -> np.ndarray:
    """Indices of the agents a figure of n draws: all, or ``most`` evenly spaced."""
    return np.arange(n) if n <= most else np.unique(np.linspace(0, n - 1, most).astype(int))


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run, sampled after each step k = 1..K (t = k·dt).

    The series (outputs, references, inputs, states, comm, channels) are None when the run
    kept only its reductions (``Record(series=False)``, or automatically for large runs); the
    metrics then come from the sums the loop kept.

    Attributes:
        t: (K,) [s].
        outputs: flat outputs y = x_1, (K, N, m), or None.
        references: y_ref at the same instants, (K, N, m), or None.
        inputs: U applied over each step, (K, N, m), or None.
        states: full states (K, N, r, m), or None if not recorded.
        comm: size of each agent's communication set at each step (K, N), or None.
        channels: named per-agent series (K, N) that the system supplied (e.g. "thrust").
        dt: the control period [s].
        timing: wall times: "compile_s" and "run_s" (the compiled loop alone).
        meta: free-form labels (controller, scenario) carried into ``summary``.
        error_sum: Σ_k ‖y^i − y^i_ref‖ per agent (N,), kept by the loop.
        error_max: largest output error, kept by the loop.
        comm_mean: mean communication-set size per agent (N,); comm_max: the largest.
        messages: messages Algorithm 1 sends at each step (K,) (one per member of each set);
            None, like comm_mean and comm_max, when the controller could not count its sets.
        comm_truncated: some padded communication set was cut at its capacity (sizes are then
            lower bounds).
        message_bytes: bytes of one message.
        channel_range: (min, max) of each channel over agents and time.
        neighbours: capacities and use of the neighbour lists ("plant", "model").
        n: number of agents.
        diagnostics: the controller's own per-step scalars (K,) by name, e.g. an NMPC's
            ``solve_ms``, ``iterations`` and ``success``.
        tracked: the coordinates of y the errors measure (None: all).
    """

    t: np.ndarray
    outputs: np.ndarray | None
    references: np.ndarray | None
    inputs: np.ndarray | None
    states: np.ndarray | None = None
    comm: np.ndarray | None = None
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    dt: float = 0.0
    timing: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    error_sum: np.ndarray | None = None
    error_max: float | None = None
    comm_mean: np.ndarray | None = None
    comm_max: int | None = None
    messages: np.ndarray | None = None
    message_bytes: int = 0
    comm_truncated: bool = False
    channel_range: dict[str, tuple[float, float]] = field(default_factory=dict)
    neighbours: dict[str, Any] = field(default_factory=dict)
    n: int = 0
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    tracked: tuple[int, ...] | None = None

    @property
    def has_series(self) -> bool:
        """True if the time series were kept."""
        return self.outputs is not None and self.references is not None

    @property
    def errors(self) -> np.ndarray:
        """‖y^i(kτ) − y^i_ref(kτ)‖ over the ``tracked`` coordinates, (K, N) (needs the series)."""
        if self.outputs is None or self.references is None:
            raise ValueError("this run kept no series (Record(series=True) keeps them)")
        gap = self.outputs - self.references
        if self.tracked is not None:
            gap = gap[..., list(self.tracked)]
        return np.linalg.norm(gap, axis=-1)

    @property
    def duration(self) -> float:
        """K·dt [s]."""
        return float(self.t.shape[0] * self.dt)

    @property
    def e_pos(self) -> float:
        """The paper's mean output error: τ/(N T) Σ_i Σ_k ‖y^i(kτ) − y^i_ref(kτ)‖."""
        return float(np.mean(self.e_pos_per_vehicle))

    @property
    def e_pos_per_vehicle(self) -> np.ndarray:
        """The same mean for each agent alone, (N,)."""
        if self.has_series:
            return self.dt / self.duration * self.errors.sum(axis=0)
        assert self.error_sum is not None
        return self.dt / self.duration * np.asarray(self.error_sum)

    @property
    def e_max(self) -> float:
        """Largest output error over agents and time."""
        if self.has_series:
            return float(self.errors.max())
        assert self.error_max is not None
        return float(self.error_max)

    @property
    def mean_comm_set(self) -> float | None:
        """Mean communication-set size over agents and steps; None where the controller did not
        count it (e.g. a dense coupling, whose sets are not known), never a made-up 0."""
        if self.comm_mean is not None:
            return float(np.mean(self.comm_mean))
        return None if self.comm is None else float(self.comm.mean())

    @property
    def max_comm_set(self) -> int | None:
        """Largest communication set over agents and steps; None where it was not counted."""
        if self.comm_max is not None:
            return int(self.comm_max)
        return None if self.comm is None else int(self.comm.max())

    def summary(self) -> dict[str, Any]:
        """Scalars for JSON output."""
        steps = int(self.t.shape[0])
        msgs = None if self.messages is None else float(np.mean(self.messages))
        out: dict[str, Any] = {
            "e_pos": self.e_pos,
            "e_max": self.e_max,
            "mean_comm_set": self.mean_comm_set,
            "max_comm_set": self.max_comm_set,
            "messages_per_step": msgs,
            "bytes_per_step": None if msgs is None else msgs * self.message_bytes,
            "bytes_per_vehicle_step": (
                None if msgs is None else msgs * self.message_bytes / max(self.n, 1)
            ),
            "comm_sets_truncated": self.comm_truncated,
            "e_pos_per_vehicle": self.e_pos_per_vehicle.tolist(),
            **{f"min_{k}": lo for k, (lo, _) in self.channel_range.items()},
            "timing": dict(self.timing),
            "steps": steps,
        }
        if self.neighbours:
            out["neighbours"] = dict(self.neighbours)
        out.update(self.meta)
        return out

    def save(self, path: str | Path) -> Path:
        """Write the summary and every recorded series (states included) as JSON."""
        series: dict[str, Any] = {"t": self.t.tolist()}
        for name in ("outputs", "references", "inputs"):
            v = getattr(self, name)
            if v is not None:
                series[name] = v.tolist()
        if self.states is not None:
            series["states"] = self.states.tolist()
        if self.comm is not None:
            series["comm"] = self.comm.tolist()
        series.update({k: v.tolist() for k, v in self.channels.items()})
        out = Path(path)
        out.write_text(json.dumps({**self.summary(), "series": series}))
        return out

    def save_log(self, path: str | Path) -> Path | None:
        """Write the series as an MCAP log for Foxglove
        (:func:`flatswarm.simulation._log.write_mcap`): poses, references, inputs, errors and
        channels. None if no series were kept or the log would exceed ``MAX_LOG_VEHICLE_STEPS``."""
        from ._log import MAX_LOG_VEHICLE_STEPS, write_mcap

        if self.outputs is None or self.outputs.size // max(self.outputs.shape[-1], 1) > (
            MAX_LOG_VEHICLE_STEPS
        ):
            return None
        return write_mcap(
            path, self.t, self.outputs, references=self.references, inputs=self.inputs,
            errors=self.errors if self.references is not None else None,
            channels=dict(self.channels),
        )  # fmt: skip

    def figure(self, title: str = "") -> Any:
        """Outputs with references (left, first two output coordinates) and per-agent error."""
        from matplotlib.figure import Figure

        if self.outputs is None or self.references is None:
            raise ValueError("a figure needs the series: run with Record(series=True)")
        fig = Figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        m, n = self.outputs.shape[-1], self.outputs.shape[1]
        shown = drawn(n)
        for i in shown:
            # Each agent's reference is dotted in its own colour, so they can be told apart.
            c = f"C{i % 10}"
            if m >= 2:
                ax1.plot(self.references[:, i, 0], self.references[:, i, 1], ":", color=c)
                ax1.plot(self.outputs[:, i, 0], self.outputs[:, i, 1], color=c,
                         label=f"agent {i}")  # fmt: skip
            else:
                ax1.plot(self.t, self.references[:, i, 0], ":", color=c)
                ax1.plot(self.t, self.outputs[:, i, 0], color=c, label=f"agent {i}")
            ax2.semilogy(self.t, np.maximum(self.errors[:, i], 1e-12), color=c,
                         label=f"agent {i}")  # fmt: skip
        ax1.plot([], [], ":", color="k", label="references (dotted)")
        ax1.set_xlabel("y₁" if m >= 2 else "t [s]")
        ax1.set_ylabel("y₂" if m >= 2 else "y")
        ax2.set_xlabel("time t [s]")
        ax2.set_ylabel("output error ‖y − y_ref‖")
        ax1.set_title(title or f"e_pos = {self.e_pos:.3g}")
        if shown.size < n:
            fig.suptitle(f"{shown.size} of {n} agents drawn, evenly spaced by index", fontsize=9)
        if self.outputs.shape[1] <= 12:
            ax1.legend(fontsize=7)
            ax2.legend(fontsize=7)
        fig.tight_layout()
        return fig

    def plot(self, path: str | Path, title: str = "") -> Path:
        """Save :meth:`figure` as a PNG."""
        out = Path(path)
        self.figure(title).savefig(out, dpi=110)
        return out
