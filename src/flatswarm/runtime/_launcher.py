"""The launcher: spawns one process per vehicle, runs the world, tears everything down.

The launcher's own process is the world: it integrates the plant (the same RK4 step and
downwash as ``simulate``), publishes each vehicle's measurement per tick, and applies the inputs
it receives. Start-up is a handshake: vehicle 0 starts first and fills JAX's persistent
compilation cache, then the others start and load from it; tick 0 begins only when every
vehicle's liveliness token is up (each declares it after compiling and subscribing).

Bounds (nothing waits forever): start-up ``FlightOptions.startup_bound(N)``; each tick
``tick_timeout`` (lockstep) or one period (``rate``); the end ``SHUTDOWN_GRACE_S``. A flight of k
ticks thus ends within startup + k·tick_timeout + SHUTDOWN_GRACE_S, after which every child is
SIGKILLed and reaped. Vehicles also die with the launcher (PR_SET_PDEATHSIG) and leave when its
liveliness token vanishes.

A dead vehicle (its process exited, or its liveliness token vanished) is disarmed and removed:
the world stops applying its inputs, freezes its state, and its downwash on the others vanishes;
it leaves the member lists the world sends, and its neighbours drop it when its token goes.
"""

from __future__ import annotations

import gc
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import FlatswarmError
from ..experiments._scenario import Scenario
from . import _messages as msg
from ._options import SHUTDOWN_GRACE_S, FlightOptions, default_cache_dir
from ._program import Program, check_memory, check_scenario, member_capacity
from ._stats import Counters, merge, percentiles
from ._transport import (
    ROUTER_ABOVE,
    check_endpoint,
    check_run_id,
    connect_to,
    free_endpoint,
    guarded,
    key,
    payload,
    publisher,
    vehicle_id,
)

#: Most (tick, vehicle) pairs of missed inputs listed in the summary.
MISSED_KEPT = 100
#: How often the world looks for exited vehicle processes during a tick [s] (liveliness tokens
#: usually tell first).
POLL_S = 0.02


class FlightError(FlatswarmError):
    """A flight could not run to its end (start-up failed, the world left the valid region)."""

    def __init__(self, message: str, summary: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.summary = summary


@dataclass(frozen=True)
class FlightResult:
    """One flight.

    Attributes:
        scenario, options: what flew and how.
        states: (k, N, r, m) state after each tick (a dead vehicle's is frozen).
        inputs: (k, N, m) inputs applied at each tick.
        errors: (k, N) position error after each tick [m] (NaN once a vehicle is dead).
        stats: the JSON summary (see :meth:`summary`).
    """

    scenario: Scenario
    options: FlightOptions
    states: np.ndarray = field(repr=False)
    inputs: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    stats: dict[str, Any] = field(repr=False)

    @property
    def t(self) -> np.ndarray:
        """(k,) [s], the time after each tick."""
        return (np.arange(self.states.shape[0]) + 1) * self.scenario.dt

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
        """``flight.json`` (the summary) and ``trajectories.npz`` (t, states, inputs, errors)."""
        out = Path(folder)
        a = out / "flight.json"
        a.write_text(json.dumps(self.stats))
        b = out / "trajectories.npz"
        np.savez_compressed(b, t=self.t, states=self.states, inputs=self.inputs,
                            errors=self.errors)  # fmt: skip
        return [a, b]


class _World:
    """The world's Zenoh side: publishers, the inputs it receives, liveliness."""

    def __init__(self, session: Any, run: str, prog: Program) -> None:
        self.session, self.run, self.prog = session, run, prog
        self.rh = msg.run_hash(run)
        self.lay = prog.layouts
        self.n = prog.n
        self.counters = Counters()
        self.cv = threading.Condition()
        self.current = -1
        self.U = np.zeros((self.n, prog.m))
        self.arrived = np.zeros(self.n, bool)
        self.expect = np.ones(self.n, bool)  # the armed vehicles, whose inputs a tick waits for
        self.last_arrival = 0.0
        self.up: set[int] = set()
        self.gone: dict[int, float] = {}
        self.pub_meas = [publisher(session, key(run, i, "meas")) for i in range(self.n)]
        self.pub_mocap = [publisher(session, key(run, i, "mocap")) for i in range(self.n)]
        self.pub_stop = publisher(session, key(run, "world", "stop"))
        self.sub_u = session.declare_subscriber(key(run, "*", "u"), self._u)
        self.sub_alive = session.liveliness().declare_subscriber(
            key(run, "*", "alive"), self._alive, history=True
        )
        self.token = session.liveliness().declare_token(key(run, "world", "alive"))

    @guarded
    def _u(self, sample: Any) -> None:
        data = payload(sample)
        parts = str(sample.key_expr).split("/")
        j = vehicle_id(parts[2], self.n) if len(parts) == 4 else -1
        try:
            rec = msg.decode(self.lay, msg.Kind.U, data, run=self.rh, senders=range(self.n),
                             expect_sender=j, n=self.n)  # fmt: skip
        except msg.Rejected as exc:
            self.counters.reject(msg.Kind.U, exc.reason, len(data))
            return
        tick = int(rec["tick"])
        with self.cv:
            if tick < self.current:
                self.counters.add(msg.Kind.U, "received", len(data))
                self.counters.add(msg.Kind.U, "late")
                return
            if tick != self.current or self.arrived[j]:
                self.counters.reject(msg.Kind.U, "tick", len(data))
                return
            self.counters.add(msg.Kind.U, "received", len(data))
            self.U[j] = rec["u"]
            self.arrived[j] = True
            self.last_arrival = time.monotonic()
            if np.all(self.arrived[self.expect]):
                self.cv.notify_all()  # once per tick, when the last input is in

    @guarded
    def _alive(self, sample: Any) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        j = vehicle_id(parts[2], self.n) if len(parts) == 4 else -1
        if j < 0:
            return
        with self.cv:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.gone.setdefault(j, time.monotonic())
            else:
                self.up.add(j)
            self.cv.notify_all()

    def publish(self, tick: int, X: np.ndarray, truth: np.ndarray | None, ids: np.ndarray,
                counts: np.ndarray, armed: np.ndarray) -> None:  # fmt: skip
        """Every armed vehicle's measurement (and mocap) of ``tick``, encoded in one batch."""
        lay, K = self.lay, self.prog.K
        with self.cv:
            self.current = tick
            self.arrived[:] = False
            self.expect = armed.copy()
        who = np.flatnonzero(armed)
        meas = msg.batch(lay, msg.Kind.MEAS, self.rh, msg.WORLD, tick, len(who))
        meas["x"], meas["count"], meas["ids"] = X[who], np.minimum(counts[who], K), ids[who]
        if truth is not None:
            meas["truth"] = truth[who]
        if self.prog.q == 0 and self.prog.coupled:
            for i in who:
                c = min(int(counts[i]), K)
                data = msg.encode(lay, msg.Kind.MOCAP, self.rh, msg.WORLD, tick, count=c,
                                  ids=ids[i, :c], x=X[ids[i, :c]])  # fmt: skip
                self.pub_mocap[i].put(data)
                self.counters.add(msg.Kind.MOCAP, "sent", len(data))
        size = lay.size(msg.Kind.MEAS)
        buf = meas.tobytes()
        for row, i in enumerate(who):
            self.pub_meas[i].put(buf[row * size : (row + 1) * size])
        self.counters.add_many(msg.Kind.MEAS, "sent", len(who), size)

    def stop(self) -> None:
        data = msg.encode(self.lay, msg.Kind.STOP, self.rh, msg.WORLD, max(self.current, 0))
        self.pub_stop.put(data)
        self.counters.add(msg.Kind.STOP, "sent", len(data))


class _Children:
    """The vehicle processes: spawned, watched, killed and reaped."""

    def __init__(self, spec_path: Path, logs: Path, run: str) -> None:
        self.spec_path, self.logs, self.run = spec_path, logs, run
        self.procs: dict[int, subprocess.Popen[bytes]] = {}
        self.files: list[Any] = []

    def spawn(self, i: int) -> None:
        log = open(self.logs / f"vehicle-{i}.log", "wb")
        self.files.append(log)
        env = dict(os.environ)
        flags = env.get("XLA_FLAGS", "")
        if "xla_cpu_multi_thread_eigen" not in flags:
            # One thread per vehicle's XLA: N processes of spinning Eigen pools starve 2 cores.
            env["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false").strip()
        env["PYTHONUNBUFFERED"] = "1"
        self.procs[i] = subprocess.Popen(
            [sys.executable, "-m", "flatswarm.runtime._vehicle", str(self.spec_path), str(i),
             self.run],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
        )  # fmt: skip

    def exited(self) -> dict[int, int]:
        return {i: p.returncode for i, p in self.procs.items() if p.poll() is not None}

    def kill(self, i: int) -> None:
        p = self.procs.get(i)
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGKILL)

    def last_line(self, i: int) -> str:
        try:
            lines = (self.logs / f"vehicle-{i}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        lines = [ln for ln in lines if ln.strip()]
        return lines[-1][:300] if lines else ""

    def reap(self, grace: float) -> dict[int, int]:
        """Wait up to ``grace`` s for every child, SIGKILL the rest; their exit codes."""
        end = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in self.files:
            f.close()
        return {i: int(p.returncode) for i, p in self.procs.items()}


def fly(
    sc: Scenario,
    options: FlightOptions | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> FlightResult:
    """Fly ``sc`` with one OS process per vehicle over Zenoh (see module and README).

    Raises:
        FlatswarmError: bad options (before anything starts).
        FlightError: start-up failed (the failed vehicles are named, every child is killed),
            or the world left the valid region (with the summary so far).
    """
    opt = options or FlightOptions()
    check_scenario(sc)
    check_memory(sc.vehicles, sc.steps)
    opt.check_kills(sc.vehicles, sc.duration, sc.dt)
    say = progress or (lambda s: None)
    run = check_run_id(opt.run_id) if opt.run_id else f"r{os.getpid()}x{time.time_ns() % 10**9}"
    listen = check_endpoint(opt.listen) if opt.listen else free_endpoint()
    n = sc.vehicles
    router = opt.router if opt.router is not None else n > ROUTER_ABOVE
    K = member_capacity(sc)
    prog = Program(sc, K)
    t_start = time.monotonic()
    from ._transport import open_session

    work = Path(tempfile.mkdtemp(prefix="flatswarm-fly-"))
    session = None
    children: _Children | None = None
    try:
        session = open_session("router" if router else "peer", [listen], [])
        say(f"fly: run {run}, {n} vehicles, Zenoh {'router' if router else 'peer'} on {listen}")
        world = _World(session, run, prog)
        X = prog.initial_state()
        armed = np.ones(n, bool)
        view = prog.world_view(X, armed)
        prog.world_tick(X, np.zeros((n, prog.m)), armed, 0, True)  # compiled before tick 0
        if opt.kills:
            prog.world_tick(X, np.zeros((n, prog.m)), armed, 0, False)
        ids, counts = view["ids"], view["counts"]
        spec = {
            "scenario": sc.to_dict(), "K": K, "gain": prog.ctl.K.tolist(), "n": n, "run": run,
            "endpoint": connect_to(listen),
            "mode": "client" if router else "peer", "options": opt.to_dict(),
            "cache_dir": opt.cache_dir or default_cache_dir(), "report_dir": str(work),
            "launcher_pid": os.getpid(),
            "deadline_s": opt.startup_bound(n) + sc.steps * opt.tick_bound + SHUTDOWN_GRACE_S,
            "initial_members": {str(i): [int(j) for j in ids[i, : counts[i]]] for i in range(n)},
            "fail_at_start": list(opt.extra.get("fail_at_start", [])),
        }  # fmt: skip
        spec_path = work / "spec.json"
        spec_path.write_text(json.dumps(spec))
        children = _Children(spec_path, work, run)
        _start(world, children, n, opt, say)
        t_ready = time.monotonic()
        say(f"fly: {n} vehicles ready in {t_ready - t_start:.1f} s")
        enabled = gc.isenabled()
        gc.disable()  # no collector pause inside a tick; young garbage goes between ticks
        try:
            body = _fly_loop(world, children, prog, opt, X, view, say)
        finally:
            if enabled:
                gc.enable()
        t_end = time.monotonic()
        world.stop()
        world.token.undeclare()  # a vehicle that missed the stop leaves when the world's token goes
        codes = children.reap(SHUTDOWN_GRACE_S)
        for d in body["dead"].values():
            d["exit_code"] = codes.get(d["vehicle"])
        reports = _reports(work, n)
        stats = _summary(world, prog, opt, body, reports, codes, run, listen, router,
                         startup=t_ready - t_start, run_s=t_end - t_ready,
                         total=time.monotonic() - t_start)  # fmt: skip
        result = FlightResult(sc, opt, body["states"], body["inputs"], body["errors"], stats)
        if body["failure"] is not None:
            raise FlightError(body["failure"], stats)
        return result
    finally:
        if children is not None:
            children.reap(0.0 if sys.exc_info()[0] is not None else SHUTDOWN_GRACE_S)
        try:
            if session is not None:
                session.close()
        except Exception:
            pass
        shutil.rmtree(work, ignore_errors=True)


def _start(world: _World, children: _Children, n: int, opt: FlightOptions,
           say: Callable[[str], None]) -> None:  # fmt: skip
    """Vehicle 0 first, until it has filled the compilation cache; then the rest. Ready means
    every token is up: each vehicle declares it once it has compiled, subscribed and heard back
    from each of its first members."""
    end = time.monotonic() + opt.startup_bound(n)

    def wait_for(ids: range, ready: Callable[[], bool]) -> None:
        with world.cv:
            while True:
                died = {i: c for i, c in children.exited().items() if i in ids}
                if died:
                    break
                if ready():
                    return
                if time.monotonic() > end:
                    missing = [i for i in ids if i not in world.up]
                    raise FlightError(
                        f"start-up timed out after {opt.startup_bound(n):g} s: vehicles "
                        f"{_ids(missing)} never became ready; all vehicles were killed"
                    )
                world.cv.wait(0.05)
        what = "; ".join(
            f"vehicle {i} exited with code {c}"
            + (f" ({children.last_line(i)})" if children.last_line(i) else "")
            for i, c in sorted(died.items())
        )
        raise FlightError(f"start-up failed: {what}; all vehicles were killed")

    children.spawn(0)
    wait_for(range(1), lambda: (children.logs / "warm").exists())
    say("fly: vehicle 0 compiled (the others load from the cache)")
    for i in range(1, n):
        children.spawn(i)
    wait_for(range(n), lambda: all(i in world.up for i in range(n)))


def _ids(ids: list[int]) -> str:
    head = ", ".join(str(i) for i in ids[:10])
    return head + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")


def _fly_loop(world: _World, children: _Children, prog: Program, opt: FlightOptions,
              X: np.ndarray, view: dict[str, np.ndarray],
              say: Callable[[str], None]) -> dict[str, Any]:  # fmt: skip
    n, steps, dt, K = prog.n, prog.steps, prog.dt, prog.K
    armed = np.ones(n, bool)
    U_last = np.zeros((n, prog.m))
    states = np.zeros((steps, n, prog.r, prog.m))
    inputs = np.zeros((steps, n, prog.m))
    errors = np.full((steps, n), np.nan)
    err_sum, err_cnt = np.zeros(n), np.zeros(n, int)
    latency: list[float] = []
    missed = 0
    missed_at: list[list[int]] = []
    dead: dict[int, dict[str, Any]] = {}
    kills = {i: t for i, t in opt.kills}
    killed_at: dict[int, float] = {}
    failure = None
    period = None if opt.rate is None else 1.0 / opt.rate
    t0 = time.monotonic()
    cpu0 = time.process_time()
    prof = {"publish": 0.0, "wait": 0.0, "step": 0.0}
    report_every = max(1, steps // 10)
    ticks = 0
    for k in range(steps):
        if k % 100 == 99:
            gc.collect(0)
        tk = k * dt
        for i, T in kills.items():
            if i not in killed_at and T <= tk + 1e-9:
                children.kill(i)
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
        polled = 0.0
        exited: dict[int, int] = {}
        with world.cv:
            while True:
                if time.monotonic() - polled > POLL_S:
                    exited, polled = children.exited(), time.monotonic()
                for a in np.flatnonzero(armed).tolist():
                    if a in exited or a in world.gone:
                        armed[a] = False
                        world.expect[a] = False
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
        out = prog.world_tick(X, U, armed, k, bool(armed.all()))
        Xn, chk = out["X"], out["checks"]
        bad = np.flatnonzero(armed & ~np.all(chk, axis=1))
        if bad.size:
            i = int(bad[0])
            what = (
                "diverged (non-finite state or input)",
                "left its region (thrust <= 0)",
                "left the coupling's domain (vehicles at equal altitude under downwash)",
            )
            col = int(np.argmin(chk[i]))
            failure = f"vehicle {i} {what[col]} at t = {tk + dt:g} s"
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
            say(f"fly: tick {ticks}/{steps} ({100 * ticks // steps}%), {rate:.0f} ticks/s")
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


def _reports(folder: Path, n: int) -> dict[int, dict[str, Any]]:
    out = {}
    for i in range(n):
        p = folder / f"vehicle-{i}.json"
        try:
            out[i] = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
    return out


def _summary(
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
    cpu = []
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
    dead = sorted(body["dead"].values(), key=lambda d: d["vehicle"])
    # failed: every vehicle that died unasked (whatever its exit code), or exited non-zero
    killed = set(body["killed"])
    gone = {d["vehicle"] for d in dead}
    failed = sorted(i for i, c in codes.items() if i not in killed and (c != 0 or i in gone))
    return {
        "run": run,
        "scenario": prog.sc.to_dict(),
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
            **{f"{k}_ms_per_tick": 1e3 * v / max(ticks, 1) for k, v in body["world_s"].items()},
        },
    }
