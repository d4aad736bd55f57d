"""The world: integrates the plant, publishes each vehicle's measurement per tick, applies the
inputs it receives, and ends the flight with its summary.

The world runs in ``flatswarm world`` (vehicles started elsewhere, by hand or by a host's own
launcher) or inside ``flatswarm fly`` (its local vehicles as children). Its plant step is the
simulator's (:func:`flatswarm._simulator.plant_step`). It serves the flight's description on the
queryable ``flatswarm/<run>/world/info``: the Setup's digest, the member capacity, the options and
the deadline; a vehicle whose own Setup has another digest is refused, and the flight ends with
exit 3, never a wrong flight.

Bounds (nothing waits forever): start-up ``FlightOptions.startup_bound(N)``; each tick
``tick_timeout`` (lockstep) or one period (``rate``); the end ``SHUTDOWN_GRACE_S``.

A dead vehicle (its process exited, or its liveliness token vanished) is disarmed and removed:
the world stops applying its inputs, freezes its state, and its coupling on the others vanishes;
it leaves the member lists the world sends, and its neighbours drop it when its token goes.
"""

from __future__ import annotations

import gc
import importlib.util
import json
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .._errors import FlatswarmError
from .._setup import Setup, digest_mismatch
from . import _messages as msg
from ._options import SHUTDOWN_GRACE_S, FlightOptions
from ._program import Program, check_memory, check_setup, member_capacity
from ._stats import Counters, merge, peak_rss_mib, percentiles
from ._transport import (
    ROUTER_ABOVE,
    check_endpoint,
    check_run_id,
    direct,
    free_endpoint,
    guarded,
    key,
    open_session,
    payload,
    publisher,
    vehicle_id,
)

#: Most (tick, vehicle) pairs of missed inputs listed in the summary.
MISSED_KEPT = 100
#: How often the world looks for exited vehicle processes during a tick [s] (liveliness tokens
#: usually tell first).
POLL_S = 0.02
#: Largest report a vehicle may send at the end [bytes].
MAX_REPORT_BYTES = 64 * 2**20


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
        ``trajectories.mcap`` (:func:`flatswarm._log.write_mcap`, for Foxglove)."""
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

        from .._log import MAX_LOG_VEHICLE_STEPS, write_mcap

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


class _World:
    """The world's Zenoh side: publishers, the inputs it receives, liveliness."""

    def __init__(self, session: Any, run: str, prog: Program) -> None:
        self.session, self.run, self.prog = session, run, prog
        self.rh = msg.run_hash(run)
        self.lay = prog.layouts
        self.codec = msg.Codec(self.lay, self.rh, prog.n)
        self.n = prog.n
        self.mocap = prog.q == 0 and prog.coupled  # the model measurement of a coupled model
        self.counters = Counters()
        self.cv = threading.Condition()
        self.current = -1
        self.U = np.zeros((self.n, prog.m))
        self.arrived = np.zeros(self.n, bool)
        self.expect = np.ones(self.n, bool)  # the armed vehicles, whose inputs a tick waits for
        self.waiting = self.n  # inputs of the tick still to come (at most)
        self.last_arrival = 0.0
        self.up: set[int] = set()
        self.gone: dict[int, float] = {}
        self.pub_meas = [publisher(session, key(run, i, "meas")) for i in range(self.n)]
        self.pub_stop = publisher(session, key(run, "world", "stop"))
        self.sub_u = session.declare_subscriber(key(run, "*", "u"), direct(self._u))
        self.sub_alive = session.liveliness().declare_subscriber(
            key(run, "*", "alive"), self._alive, history=True
        )
        self.listen = ""
        self.refused: dict[int, str] = {}
        self.reports: dict[int, dict[str, Any]] = {}
        self.info: bytes = b"{}"
        self.sub_refuse = session.declare_subscriber(key(run, "*", "refuse"), self._refuse)
        self.sub_report = session.declare_subscriber(key(run, "*", "report"), self._report)
        self.pub_kill = publisher(session, key(run, "world", "kill"))
        self.q_info = session.declare_queryable(key(run, "world", "info"), self._info)
        self.token = session.liveliness().declare_token(key(run, "world", "alive"))

    @guarded
    def _info(self, query: Any) -> None:
        query.reply(query.key_expr, self.info)

    def _vehicle_json(self, sample: Any) -> tuple[int, Any] | None:
        parts = str(sample.key_expr).split("/")
        j = vehicle_id(parts[2], self.n) if len(parts) == 4 else -1
        data = payload(sample)
        if j < 0 or len(data) > MAX_REPORT_BYTES:
            return None
        try:
            return j, json.loads(data)
        except ValueError:
            return None

    @guarded
    def _refuse(self, sample: Any) -> None:
        got = self._vehicle_json(sample)
        if got is not None:
            with self.cv:
                self.refused[got[0]] = str(got[1].get("reason", "refused"))[:500]
                self.cv.notify_all()

    @guarded
    def _report(self, sample: Any) -> None:
        got = self._vehicle_json(sample)
        if got is not None and isinstance(got[1], dict):
            with self.cv:
                self.reports[got[0]] = got[1]
                self.cv.notify_all()

    def kill(self, i: int) -> None:
        """Ask vehicle i to SIGKILL itself (a fault for vehicles that are not our children)."""
        self.pub_kill.put(json.dumps({"vehicle": int(i)}).encode())

    @guarded
    def _u(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        parts = str(sample.key_expr).split("/")
        j = vehicle_id(parts[2], self.n) if len(parts) == 4 else -1
        try:
            tick, u = self.codec.u(data, j)
        except msg.Rejected as exc:
            self.counters.reject(msg.Kind.U, exc.reason, len(data))
            return
        with self.cv:
            if tick < self.current:
                self.counters.add(msg.Kind.U, "received", len(data))
                self.counters.add(msg.Kind.U, "late")
                return
            if tick != self.current or self.arrived[j]:
                self.counters.reject(msg.Kind.U, "tick", len(data))
                return
            self.counters.add(msg.Kind.U, "received", len(data))
            self.U[j] = u
            self.arrived[j] = True
            self.waiting -= 1
            self.last_arrival = time.monotonic()
            if self.waiting <= 0 and np.all(self.arrived[self.expect]):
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
        """Every armed vehicle's measurement of ``tick``, encoded in one batch, with (for the
        ``model`` measurement of a coupled model) its ``mocap`` record in the same put."""
        lay, K = self.lay, self.prog.K
        with self.cv:
            self.current = tick
            self.arrived[:] = False
            self.expect = armed.copy()
            self.waiting = int(armed.sum())
        # Fewest members first: a vehicle that reads no one else's (z, v) finishes first, and
        # those that read many get their measurement once the (z, v) they wait for are coming.
        who = np.flatnonzero(armed)
        who = who[np.argsort(counts[who], kind="stable")]
        meas = msg.batch(lay, msg.Kind.MEAS, self.rh, msg.WORLD, tick, len(who))
        meas["x"], meas["count"], meas["ids"] = X[who], np.minimum(counts[who], K), ids[who]
        if truth is not None:
            meas["truth"] = truth[who]
        size = lay.size(msg.Kind.MEAS)
        buf = meas.tobytes()
        if self.mocap:
            # each mocap record as encode_mocap makes it: header, count, pad, the c ids, the
            # c members' states
            head = msg.header(msg.Kind.MOCAP, self.rh, msg.WORLD, tick)
            cs = np.minimum(counts[who], K).tolist()
            mids = np.ascontiguousarray(ids[who], "<i4")
            states = np.ascontiguousarray(X[mids], "<f8")  # (len(who), K, r, m)
            sent = 0
            for row, i in enumerate(who.tolist()):
                c = cs[row]
                data = b"".join((buf[row * size : (row + 1) * size], head, msg.count_pad(c),
                                 mids[row, :c].tobytes(), states[row, :c].tobytes()))  # fmt: skip
                self.pub_meas[i].put(data)
                sent += len(data) - size
            self.counters.add_many(msg.Kind.MOCAP, "sent", len(who), 0)
            self.counters.add_bytes(msg.Kind.MOCAP, "sent", sent)
        else:
            for row, i in enumerate(who.tolist()):
                self.pub_meas[i].put(buf[row * size : (row + 1) * size])
        self.counters.add_many(msg.Kind.MEAS, "sent", len(who), size)

    def stop(self) -> None:
        data = msg.encode(self.lay, msg.Kind.STOP, self.rh, msg.WORLD, max(self.current, 0))
        self.pub_stop.put(data)
        self.counters.add(msg.Kind.STOP, "sent", len(data))


def _fly_loop(world: _World, crew: Crew, prog: Program, opt: FlightOptions,
              X: np.ndarray, view: dict[str, np.ndarray],
              say: Callable[[str], None], armed: np.ndarray) -> dict[str, Any]:  # fmt: skip
    n, steps, dt, K = prog.n, prog.steps, prog.dt, prog.K
    armed = armed.copy()
    U_last = np.zeros((n, prog.m))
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
        out = prog.world_tick(X, U, armed, k, bool(armed.all()))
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


@dataclass
class WorldHooks:
    """What ``fly`` adds to a world: its local vehicles, started once the world listens."""

    start: Callable[[_World, dict[str, Any]], Crew] | None = None
    reap: Callable[[float], dict[int, int]] = field(default=lambda grace: {})


def prepare(setup: Setup, options: FlightOptions, local: int | None = None) -> int:
    """Check a flight before anything starts and return its member capacity K."""
    check_setup(setup)
    check_memory(setup.n, setup.steps, r=setup.r, m=setup.m, local=local)
    options.check_kills(setup.n, setup.t1, setup.dt)
    return member_capacity(setup, options.capacity)


def run_world(
    setup: Setup,
    options: FlightOptions | None = None,
    *,
    expect: int | None = None,
    hooks: WorldHooks | None = None,
    progress: Callable[[str], None] | None = None,
    local: int | None = 0,
) -> FlightResult:
    """Fly ``setup``: listen, wait for the roster, run every tick, end with the summary.

    Args:
        expect: how many vehicles tick 0 waits for (default all N; the lowest ids that are up
            then fly, the others are absent: removed from t = 0).
        hooks: local vehicles to start (``fly``); None: vehicles connect by themselves.
        local: vehicle processes on this host, for the memory check (``fly``: N).

    Raises:
        FlatswarmError: bad options (before anything starts).
        FlightError: start-up failed (a vehicle refused the Setup, died or never came) or the
            world left the valid region (with the summary so far).
    """
    opt = options or FlightOptions()
    hooks = hooks or WorldHooks()
    K = prepare(setup, opt, local)
    n = setup.n
    want = n if expect is None else int(expect)
    if not 1 <= want <= n:
        raise FlatswarmError(f"argument --expect: must be in [1, {n}], got {expect!r}")
    say = progress or (lambda s: None)
    run = check_run_id(opt.run_id) if opt.run_id else f"r{os.getpid()}x{time.time_ns() % 10**9}"
    listen = check_endpoint(opt.listen) if opt.listen else free_endpoint()
    router = opt.router if opt.router is not None else (n > ROUTER_ABOVE or hooks.start is None)
    prog = Program(setup, K)
    t_start = time.monotonic()
    session = None
    crew: Crew | None = None
    failed_start = True
    try:
        session = open_session("router" if router else "peer", [listen], [])
        say(f"world: run {run}, {n} vehicles, Zenoh {'router' if router else 'peer'} on {listen}")
        world = _World(session, run, prog)
        world.listen = listen
        X = prog.initial_state()
        armed = np.ones(n, bool)
        view = prog.world_view(X, armed)
        prog.world_tick(X, np.zeros((n, prog.m)), armed, 0, True)  # compiled before tick 0
        prog.world_tick(X, np.zeros((n, prog.m)), armed, 0, False)
        ids, counts = view["ids"], view["counts"]
        info = {
            "run": run, "n": n, "K": K, "digest": setup.digest(), "version": _version(),
            "source": None if setup.source is None else setup.source.to_dict(),
            "mode": "client" if router else "peer", "options": opt.to_dict(),
            "deadline_s": opt.startup_bound(n) + setup.steps * opt.tick_bound
            + 2 * SHUTDOWN_GRACE_S,
            "initial_members": {str(i): [int(j) for j in ids[i, : counts[i]]] for i in range(n)},
            "fail_at_start": list(opt.extra.get("fail_at_start", [])),
        }  # fmt: skip
        world.info = json.dumps(info).encode()
        crew = hooks.start(world, info) if hooks.start is not None else Remote(world)
        end = t_start + opt.startup_bound(n)
        if want == n:
            wait_roster(world, crew, list(range(n)), end, opt.startup_bound(n))
        else:
            wait_roster(world, crew, list(range(n)), end, opt.startup_bound(n),
                        ready=lambda: len(world.up) >= want)  # fmt: skip
            armed = np.zeros(n, bool)
            armed[sorted(world.up)[:want]] = True
            view = prog.world_view(X, armed)
        failed_start = False
        t_ready = time.monotonic()
        say(f"world: {int(armed.sum())} vehicles ready in {t_ready - t_start:.1f} s")
        enabled = gc.isenabled()
        gc.disable()  # no collector pause inside a tick; young garbage goes between ticks
        try:
            body = _fly_loop(world, crew, prog, opt, X, view, say, armed)
        finally:
            if enabled:
                gc.enable()
        t_end = time.monotonic()
        world.stop()
        # Reports come over Zenoh before each vehicle leaves; the token goes after them.
        live = set(np.flatnonzero(armed).tolist()) - set(body["dead"])
        grace_end = time.monotonic() + SHUTDOWN_GRACE_S
        with world.cv:
            while not live <= set(world.reports) and time.monotonic() < grace_end:
                world.cv.wait(0.05)
        world.token.undeclare()  # a vehicle that missed the stop leaves when the token goes
        codes = hooks.reap(SHUTDOWN_GRACE_S)
        for d in body["dead"].values():
            d["exit_code"] = codes.get(d["vehicle"], d.get("exit_code"))
        with world.cv:
            reports = dict(world.reports)
        stats = _summary(world, prog, opt, body, reports, codes, run, listen, router,
                         startup=t_ready - t_start, run_s=t_end - t_ready,
                         total=time.monotonic() - t_start)  # fmt: skip
        stats["missing_reports"] = sorted(live - set(reports))
        result = FlightResult(setup, opt, body["states"], body["inputs"], body["errors"], stats)
        if body["failure"] is not None:
            raise FlightError(body["failure"], stats)
        return result
    except FlightError as exc:
        if failed_start and hooks.start is not None:
            raise FlightError(f"{exc}; all vehicles were killed", exc.summary) from None
        raise
    finally:
        if failed_start:
            hooks.reap(0.0)
        try:
            if session is not None:
                session.close()
        except Exception:
            pass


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
