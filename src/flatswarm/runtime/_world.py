"""The world: integrates the plant, publishes each vehicle's measurement per tick, applies the
inputs it receives, and ends the flight with its summary.

The world runs in ``flatswarm world`` (vehicles started elsewhere, by hand or by a host's own
launcher) or inside ``flatswarm fly`` (its local vehicles as children). Its plant step is the
simulator's (:func:`flatswarm.simulation._plant.plant_step`). It serves the flight's description
on the queryable ``flatswarm/<run>/world/info``: the Setup's digest, the member capacity, the
options and the deadline; a vehicle whose own Setup has another digest is refused, and the flight
ends with exit 3, never a wrong flight.

Bounds (nothing waits forever): start-up ``FlightOptions.startup_bound(N)``; each tick
``tick_timeout`` (lockstep) or one period (``rate``); the end ``SHUTDOWN_GRACE_S``.

A dead vehicle (its process exited, or its liveliness token vanished) is disarmed and removed:
the world stops applying its inputs, freezes its state, and its coupling on the others vanishes;
it leaves the member lists the world sends, and its neighbours drop it when its token goes.
"""

from __future__ import annotations

import gc
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._errors import FlatswarmError
from ..simulation._remainder import remainder_meta
from ..simulation._setup import Setup
from . import _messages as msg
from ._checks import check_memory, check_setup
from ._loop import Crew, Remote, fly_loop, wait_roster
from ._membership import member_capacity
from ._options import SHUTDOWN_GRACE_S, FlightOptions
from ._program import Program
from ._result import FlightError, FlightResult, _version, summarize
from ._stats import Counters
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

#: Largest report a vehicle may send at the end [bytes].
MAX_REPORT_BYTES = 64 * 2**20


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
            body = fly_loop(world, crew, prog, opt, X, view, say, armed)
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
        stats = summarize(world, prog, opt, body, reports, codes, run, listen, router,
                         startup=t_ready - t_start, run_s=t_end - t_ready,
                         total=time.monotonic() - t_start)  # fmt: skip
        stats["missing_reports"] = sorted(live - set(reports))
        stats.update(remainder_meta(prog.plant))  # the far field's mesh, as simulate says it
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
