"""What a flight leaves: its result (states, inputs, errors and the JSON summary), the errors
that end one early, and the check that a vehicle flies the world's own Setup."""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._errors import FlatswarmError
from ..simulation._setup import Setup, digest_mismatch
from ._options import FlightOptions
from ._program import Program
from ._stats import merge, peak_rss_mib, percentiles

if TYPE_CHECKING:
    from ._world import _World


class FlightError(FlatswarmError):
    """A flight could not run to its end (start-up failed, the world left the valid region)."""

    def __init__(self, message: str, summary: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.summary = summary


@dataclass(frozen=True)
class FlightResult:
    """One flight.

    Attributes:
        setup, options: what flew and how.
        states: (k, N, r, m) state after each tick (a dead vehicle's is frozen).
        inputs: (k, N, m) inputs applied at each tick.
        errors: (k, N) position error after each tick [m] (NaN once a vehicle is dead).
        stats: the JSON summary (see :meth:`summary`).
    """

    setup: Setup
    options: FlightOptions
    states: np.ndarray = field(repr=False)
    inputs: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    stats: dict[str, Any] = field(repr=False)

    @property
    def t(self) -> np.ndarray:
        """(k,) [s], the time after each tick."""
        return (np.arange(self.states.shape[0]) + 1) * self.setup.dt

    @property
    def e_pos(self) -> float:
        """Mean position error over every live vehicle-tick [m]."""
        return float(self.stats["e_pos"])

    @property
    def e_pos_per_vehicle(self) -> np.ndarray:
        """(N,) mean position error of each vehicle while it was alive [m]."""
        return np.asarray(self.stats["e_pos_per_vehicle"], float)

    def summary(self) -> dict[str, Any]:
        return dict(self.stats)

    def save(self, folder: str | Path) -> list[Path]:
        """``flight.json`` (the summary), ``trajectories.npz`` (t, states, inputs, errors) and,
        where the ``mcap`` package is installed and the flight not too long,
        ``trajectories.mcap`` (:func:`flatswarm.simulation._log.write_mcap`, for Foxglove)."""
        out = Path(folder)
        a = out / "flight.json"
        a.write_text(json.dumps(self.stats))
        b = out / "trajectories.npz"
        np.savez_compressed(b, t=self.t, states=self.states, inputs=self.inputs,
                            errors=self.errors)  # fmt: skip
        paths = [a, b]
        log = self.save_log(out / "trajectories.mcap")
        return paths if log is None else [*paths, log]

    def save_log(self, path: str | Path) -> Path | None:
        """The flight as an MCAP log: poses, references, inputs, errors and the Setup's
        channels. None without the ``mcap`` package or above ``MAX_LOG_VEHICLE_STEPS``."""
        import jax
        import jax.numpy as jnp

        from ..simulation._log import MAX_LOG_VEHICLE_STEPS, write_mcap

        K, N = self.states.shape[:2]
        if K * N > MAX_LOG_VEHICLE_STEPS or importlib.util.find_spec("mcap") is None:
            return None
        setup = self.setup
        X, U = jnp.asarray(self.states), jnp.asarray(self.inputs)
        refs = jax.vmap(lambda t: setup.reference(t)[0][:, 0])(jnp.asarray(self.t))
        channels = {n: np.asarray(jax.vmap(ch)(X, U)) for n, ch in (setup.channels or {}).items()}
        return write_mcap(
            path, self.t, self.states[:, :, 0], references=np.asarray(refs), inputs=self.inputs,
            errors=self.errors, channels=channels,
        )  # fmt: skip


def _version() -> str:
    from .. import __version__

    return __version__


def refusal(mine: dict[str, Any], info: dict[str, Any]) -> str | None:
    """Why a vehicle whose Setup has digest ``mine`` must not fly the world's flight ``info``
    (None: it may)."""
    theirs = info.get("digest") or {}
    bad = digest_mismatch(mine, theirs)
    if not bad:
        return None
    words = ", ".join(bad)
    src = info.get("source") or {}
    return (
        f"its Setup differs from the world's in {words} (the world's factory "
        f"{src.get('factory')!r} with {json.dumps(src.get('kwargs', {}), sort_keys=True)[:300]}); "
        "start every vehicle with the world's setup source, version and files"
    )


def summarize(
    world: _World, prog: Program, opt: FlightOptions, body: dict[str, Any],
    reports: dict[int, dict[str, Any]], codes: dict[int, int], run: str, listen: str,
    router: bool, *, startup: float, run_s: float, total: float,
) -> dict[str, Any]:  # fmt: skip
    n, ticks = prog.n, body["ticks"]
    cnt = body["err_cnt"]
    per = np.where(cnt > 0, body["err_sum"] / np.maximum(cnt, 1), np.nan)
    e_pos = float(np.sum(body["err_sum"]) / max(int(np.sum(cnt)), 1))
    counters = merge([world.counters.snapshot()] + [r["counters"] for r in reports.values()])
    vt = max(n * ticks, 1)
    per_kind = {k: {"messages": v["received"] / vt, "bytes": v["bytes_received"] / vt}
                for k, v in counters.items() if k != "stop"}  # fmt: skip
    events: dict[str, int] = {"callback_errors": getattr(world, "callback_errors", 0)}
    compute: list[float] = []
    phases: dict[str, list[float]] = {"measure": [], "gather": [], "control": []}
    cpu: list[float] = []
    rss: list[float] = []
    for r in reports.values():
        for k2, v2 in r.get("events", {}).items():
            events[k2] = events.get(k2, 0) + int(v2)
        c = list(r.get("compute_s", []))
        compute.extend(c)
        ph = r.get("phases", [])
        if len(ph) == 2 * len(c):  # (measured, gathered) per tick, from the tick's start
            phases["measure"].extend(ph[0::2])
            phases["gather"].extend(b - a for a, b in zip(ph[0::2], ph[1::2], strict=True))
            phases["control"].extend(t - b for b, t in zip(ph[1::2], c, strict=True))
        if r.get("ticks"):
            cpu.append(1e3 * float(r["cpu_s"]) / int(r["ticks"]))
        if r.get("rss_mib") is not None:
            rss.append(float(r["rss_mib"]))
    dead = sorted(body["dead"].values(), key=lambda d: d["vehicle"])
    # failed: every vehicle that died unasked (whatever its exit code), or exited non-zero
    killed = set(body["killed"])
    gone = {d["vehicle"] for d in dead}
    failed = sorted(i for i, c in codes.items() if i not in killed and (c != 0 or i in gone))
    return {
        "run": run,
        "setup": prog.setup.describe(),
        "options": opt.to_dict(),
        "mode": "lockstep" if opt.rate is None else "rate",
        "zenoh": {"mode": "router" if router else "peer", "endpoint": listen},
        "vehicles": n,
        "member_capacity": prog.K,
        "e_pos": e_pos,
        "e_pos_per_vehicle": [None if math.isnan(x) else float(x) for x in per],
        "ticks": ticks,
        "ticks_per_s": ticks / max(body["loop_s"], 1e-9),
        "tick_latency_ms": percentiles(body["latency"]),
        "vehicle_compute_ms": percentiles(compute),
        "vehicle_phases_ms": {k: percentiles(v)["p50"] for k, v in phases.items()},
        "vehicle_rss_mib": {
            "median": float(np.median(rss)) if rss else None,
            "max": float(np.max(rss)) if rss else None,
        },
        "vehicle_cpu_ms_per_tick": {
            "mean": float(np.mean(cpu)) if cpu else None,
            "max": float(np.max(cpu)) if cpu else None,
        },
        "messages": counters,
        "per_vehicle_tick": per_kind,
        "bytes_per_vehicle_tick": sum(v["bytes"] for v in per_kind.values()),
        "messages_per_vehicle_tick": sum(v["messages"] for v in per_kind.values()),
        "layouts": prog.layouts.describe(),
        # lockstep and nothing missing: every vehicle used every member's (z, v) of every tick
        "lockstep_complete": None
        if opt.rate is not None
        else (
            int(body["missed"]) == 0
            and events.get("left_out", 0) == 0
            and events.get("held", 0) == 0
        ),
        "missed_deadlines": int(body["missed"]),
        "missed_at": body["missed_at"],
        "events": events,
        "dead": dead,
        "failed": failed,
        "exit_codes": {str(i): c for i, c in sorted(codes.items())},
        "wall_s": {"startup": startup, "run": run_s, "total": total},
        "world": {
            "cpu_ms_per_tick": 1e3 * body["world_cpu_s"] / max(ticks, 1),
            "rss_mib": peak_rss_mib(),  # the world's process (under fly, the launcher's)
            **{f"{k}_ms_per_tick": 1e3 * v / max(ticks, 1) for k, v in body["world_s"].items()},
        },
    }
