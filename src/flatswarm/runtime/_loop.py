"""The world's tick loop and its start-up roster: integrate, publish, gather the inputs by their
deadline, detect dead vehicles; and wait, bounded, until every vehicle is up."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ._options import FlightOptions
from ._program import Program
from ._result import FlightError

if TYPE_CHECKING:
    from ._world import _World

#: Most (tick, vehicle) pairs of missed inputs listed in the summary.
MISSED_KEPT = 100
#: How often the world looks for exited vehicle processes during a tick [s] (liveliness tokens
#: usually tell first).
POLL_S = 0.02


def fly_loop(world: _World, crew: Crew, prog: Program, opt: FlightOptions,
              X: np.ndarray, view: dict[str, np.ndarray],
              say: Callable[[str], None], armed: np.ndarray) -> dict[str, Any]:  # fmt: skip
    n, steps, dt, K = prog.n, prog.steps, prog.dt, prog.K
    armed = armed.copy()
    U_last = np.zeros((n, prog.m))
    far = None  # a far field's last two evaluations (Program.world_tick)
    far_armed: np.ndarray | None = None
    states = np.zeros((steps, n, prog.r, prog.m))
    inputs = np.zeros((steps, n, prog.m))
    errors = np.full((steps, n), np.nan)
    err_sum, err_cnt = np.zeros(n), np.zeros(n, int)
    latency: list[float] = []
    missed = 0
    missed_at: list[list[int]] = []
    dead: dict[int, dict[str, Any]] = {
        int(a): {"vehicle": int(a), "killed_at_s": None, "detected_at_s": 0.0,
                 "detection_ms": None, "how": "absent", "exit_code": None}
        for a in np.flatnonzero(~armed)
    }  # fmt: skip
    kills = {i: t for i, t in opt.kills}
    killed_at: dict[int, float] = {}
    failure = None
    period = None if opt.rate is None else 1.0 / opt.rate
    t0 = time.monotonic()
    cpu0 = time.process_time()
    prof = {"publish": 0.0, "wait": 0.0, "step": 0.0}
    report_every = max(1, steps // 10)
    ticks = 0
    polled = 0.0  # when the vehicles' processes were last polled (every POLL_S, across ticks)
    exited: dict[int, int] = {}
    for k in range(steps):
        if k % 100 == 99:
            gc.collect(0)
        tk = k * dt
        for i, T in kills.items():
            if i not in killed_at and T <= tk + 1e-9:
                crew.kill(i)
                killed_at[i] = time.monotonic()
                dead.setdefault(i, {"vehicle": i, "killed_at_s": T})
                say(f"fly: SIGKILL vehicle {i} at t = {tk:g} s")
        ids, counts = view["ids"], view["counts"]
        over = np.flatnonzero(armed & (counts > K))
        if over.size:
            i = int(over[0])
            failure = (f"vehicle {i} has {int(counts[i])} members at t = {tk:g} s, more than the "
                       f"member capacity {K}; rerun with --capacity {int(counts[i])}")  # fmt: skip
            break
        truth = view["truth"] if prog.q else None
        start = t0 + k * period if period is not None else time.monotonic()
        if period is not None:
            _sleep_until(start)
        t_pub = time.monotonic()
        world.publish(k, X, truth, ids, counts, armed)
        t_w = time.monotonic()
        prof["publish"] += t_w - t_pub
        deadline = t_pub + opt.tick_timeout if period is None else start + period
        with world.cv:
            while True:
                if time.monotonic() - polled > POLL_S:
                    exited, polled = crew.exited(), time.monotonic()
                for a in np.flatnonzero(armed).tolist():
                    if a in exited or a in world.gone:
                        armed[a] = False
                        world.expect[a] = False
                        if not world.arrived[a]:
                            world.waiting -= 1
                        d = dead.setdefault(a, {"vehicle": a, "killed_at_s": None})
                        d["detected_at_s"] = tk
                        ref = killed_at.get(a)
                        seen = world.gone.get(a, time.monotonic())
                        d["detection_ms"] = None if ref is None else 1e3 * max(0.0, seen - ref)
                        d["how"] = "liveliness" if a in world.gone else "process exit"
                        d["exit_code"] = exited.get(a)
                        say(f"fly: vehicle {a} is gone ({d['how']}), removed at t = {tk:g} s")
                if np.all(world.arrived[armed]) or time.monotonic() >= deadline:
                    break
                world.cv.wait(min(0.05, max(1e-4, deadline - time.monotonic())))
            got = world.arrived & armed
            U = np.where(got[:, None], world.U, U_last)
            late_tick = bool(np.any(armed & ~got))
            if not late_tick:
                latency.append(max(world.last_arrival, t_pub) - t_pub)
            missed += int(np.sum(armed & ~got))
            for a in np.flatnonzero(armed & ~got).tolist()[: max(0, MISSED_KEPT - len(missed_at))]:
                missed_at.append([k, a])
        t_s = time.monotonic()
        prof["wait"] += t_s - t_w
        if far_armed is None or not np.array_equal(far_armed, armed):
            far = None  # a removed vehicle's wake must leave the held far field now
        far_armed = armed.copy()
        out = prog.world_tick(X, U, armed, k, bool(armed.all()), far)
        far = out["last"]
        Xn, chk = out["X"], out["checks"]
        bad = np.flatnonzero(armed & ~np.all(chk, axis=1))
        if bad.size:
            failure = prog.failure_text(chk, int(bad[0]), tk + dt)
            states[k], inputs[k] = Xn, U
            ticks = k + 1
            break
        err = out["errors"]
        errors[k] = np.where(armed, err, np.nan)
        err_sum[armed] += err[armed]
        err_cnt[armed] += 1
        states[k], inputs[k] = Xn, U
        X, U_last = Xn, U
        view = out
        ticks = k + 1
        prof["step"] += time.monotonic() - t_s
        if ticks % report_every == 0 or ticks == steps:
            rate = ticks / max(time.monotonic() - t0, 1e-9)
            say(f"world: tick {ticks}/{steps} ({100 * ticks // steps}%), {rate:.0f} ticks/s")
    return {
        "states": states[:ticks], "inputs": inputs[:ticks], "errors": errors[:ticks],
        "err_sum": err_sum, "err_cnt": err_cnt, "latency": latency, "missed": missed,
        "dead": dead, "killed": list(killed_at), "missed_at": missed_at, "ticks": ticks,
        "failure": failure, "loop_s": time.monotonic() - t0,
        "world_cpu_s": time.process_time() - cpu0, "world_s": prof,
    }  # fmt: skip


def _sleep_until(when: float) -> None:
    while True:
        left = when - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.002) if left < 0.004 else left - 0.002)


class Crew(Protocol):
    """The vehicles as the world sees their processes: which exited, how to kill one, and the
    last line one printed (for a start-up failure)."""

    def exited(self) -> dict[int, int]: ...

    def kill(self, i: int) -> None: ...

    def last_line(self, i: int) -> str: ...


class Remote:
    """Vehicles started elsewhere: no exit codes (liveliness tokens tell), kills asked over
    Zenoh."""

    def __init__(self, world: _World) -> None:
        self.world = world

    def exited(self) -> dict[int, int]:
        return {}

    def kill(self, i: int) -> None:
        self.world.kill(i)

    def last_line(self, i: int) -> str:
        return ""


def _ids(ids: list[int]) -> str:
    head = ", ".join(str(i) for i in ids[:10])
    return head + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")


def wait_roster(world: _World, crew: Crew, ids: list[int], end: float, bound: float,
                ready: Callable[[], bool] | None = None) -> None:  # fmt: skip
    """Wait until every vehicle of ``ids`` is up (or ``ready()``); raise a :class:`FlightError`
    naming those that refused the Setup, exited or never came."""
    ready = ready or (lambda: all(i in world.up for i in ids))
    with world.cv:
        while True:
            if world.refused:
                j, why = sorted(world.refused.items())[0]
                raise FlightError(f"vehicle {j} refused the flight: {why}")
            died = {i: c for i, c in crew.exited().items() if i in ids}
            if died:
                break
            if ready():
                return
            if time.monotonic() > end:
                missing = [i for i in ids if i not in world.up]
                raise FlightError(
                    f"start-up timed out after {bound:g} s: vehicles {_ids(missing)} never "
                    "became ready"
                )
            world.cv.wait(0.05)
    what = "; ".join(
        f"vehicle {i} exited with code {c}"
        + (f" ({crew.last_line(i)})" if crew.last_line(i) else "")
        for i, c in sorted(died.items())
    )
    raise FlightError(f"start-up failed: {what}")
