"""One vehicle's process: Algorithm 1 over Zenoh.

Per tick k: take its measurement (and, for the ``model`` measurement, its members' states from
the motion-capture record ``mocap`` that comes in the same put), form z^i and v^i, publish
(z^i, v^i), gather the (z^j, v^j) of its members, compute u^i = Ψ^i and publish it to the world.

Members come from the world's measurement message: the world plays the vehicle's neighbour
sensor (its model's in-neighbours at the current state). A vehicle subscribes to each member's
(z, v) key when it first appears (once its own (z, v) of the tick is out), and, because a
subscription declared late can miss a message already sent, asks that member's queryable for
its latest (z, v) at once, and again, with backoff, while it is missing. Members whose
liveliness token is gone are dropped from the information set.

Missing data: a member whose (z, v) for tick k has not arrived by the wait bound (lockstep:
half the tick timeout; real time: 60 % of the period after the measurement), was dropped by
the loss injection, or is held back by ``--delay`` past that bound, is *missing*: under
``hold`` the vehicle uses the last (z, v) it received from it, under ``drop`` it leaves it out
of Ψ^i's model for the tick. Data for a tick already computed is *late*: counted, never used for
its own tick, and kept as the member's last value under ``hold``.

Start-up: the vehicle rebuilds its Setup from the source it was given, asks the world's
queryable ``flatswarm/<run>/world/info`` for the flight (the run id may be left out when one
world answers), and compares the two Setups' digests; on a mismatch it tells the world
(``<i>/refuse``) and exits with code 3, so the flight ends instead of flying a wrong Setup.

Run as ``flatswarm vehicle`` or ``python -m flatswarm.runtime._vehicle --source-file F --id I
--connect ENDPOINT``; it exits by itself when the world says stop, when the world's liveliness
token vanishes, when its parent (``--parent``) dies, or at the flight's deadline. Its report
(counters, timings) goes to the world over ``<i>/report``.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ._messages import Kind, Rejected
from ._stats import peak_rss_mib
from ._transport import direct, guarded, publisher, vehicle_id

#: Lockstep: a fresh member's (z, v) is asked of its queryable after this wait [s].
QUERY_AFTER_S = 0.02
#: Ticks between the young-generation collections a vehicle makes itself (see run_loop).
GC_EVERY = 100
#: (z, v) messages kept per member (several are in flight when --delay exceeds a period).
KEPT_PER_MEMBER = 8
#: Ticks a former member stays subscribed (a member that comes back costs no new declaration).
UNSUBSCRIBE_AFTER = 3


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent (the launcher) dies: no orphans."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _mix(*parts: int) -> int:
    """splitmix64 over the parts: a seeded, order-independent coin for the loss."""
    h = 0x9E3779B97F4A7C15
    for p in parts:
        h = (h ^ (p & 0xFFFFFFFFFFFFFFFF)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 31
        h = (h * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 29
    return h


def lost(seed: int, receiver: int, sender: int, tick: int, p: float) -> bool:
    """Whether ``receiver`` drops ``sender``'s (z, v) of ``tick`` under loss probability p."""
    return p > 0 and _mix(seed, receiver, sender, tick) / 2.0**64 < p


class Vehicle:
    """The state of one vehicle's process (see module)."""

    def __init__(self, spec: dict[str, Any], i: int, setup: Any) -> None:
        from . import _messages as msg
        from ._program import Program
        from ._stats import Counters

        self.spec, self.i, self.n = spec, i, int(spec["n"])
        self.run, self.rh = spec["run"], msg.run_hash(spec["run"])
        self.opt = spec["options"]
        self.parent = spec.get("parent")
        self.prog = Program(setup, int(spec["K"]))
        self.lay = self.prog.layouts
        self.codec = msg.Codec(self.lay, self.rh, self.n)
        self.want_mocap = self.prog.q == 0 and self.prog.coupled
        self.delay_s = float(spec["options"]["delay_ms"]) / 1e3
        self.delayed = self.delay_s > 0
        self.loss, self.seed = float(self.opt["loss"]), int(self.opt["seed"])
        self.steps = self.prog.steps
        self.need: set[int] = set()  # members whose (z, v) the main loop still waits for
        self.msg = msg
        self.counters = Counters()
        self.cv = threading.Condition()
        self.current = -1  # the tick being computed
        # tick -> (x, truth, member ids, (mocap ids, mocap states) or None): complete ones only
        self.meas: dict[int, tuple[Any, ...]] = {}
        # j -> its last few (tick, z, v, available at), oldest first (several are in flight
        # when --delay exceeds a period)
        self.zv: dict[int, list[tuple[int, np.ndarray, np.ndarray, float]]] = {}
        self.held: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self.dropped: set[tuple[int, int]] = set()
        self.dead: set[int] = set()  # tokens seen, then gone
        self.seen: set[int] = set()
        self.world_alive = False
        self.world_seen = False
        self.stop = False
        self.latest_zv: bytes | None = None
        self.subs: dict[int, Any] = {}
        self.last_member: dict[int, int] = {}
        self.events = {"held": 0, "left_out": 0, "queries": 0, "nonfinite_u": 0}
        self.compute: list[float] = []
        self.phases: list[float] = []
        self.cpu_s = 0.0  # process CPU (all threads) from the first tick to the last

    # -- Zenoh callbacks (Zenoh's threads) ------------------------------------------------
    def _reject(self, kind: Any, reason: str, nbytes: int) -> None:
        self.counters.reject(kind, reason, nbytes)

    @guarded
    def _world_msg(self, sample: Any) -> None:
        """A measurement: the ``meas`` record and, for the ``model`` measurement of a coupled
        model, the ``mocap`` record after it in the same put; each is checked (and counted)
        as its own message."""
        codec = self.codec
        data = sample.payload.to_bytes()
        size = codec.meas_size
        head = data[:size] if self.want_mocap else data
        try:
            tick, x, truth, _, ids = codec.meas(head)
        except Rejected as exc:
            self._reject(Kind.MEAS, exc.reason, len(data))
            return
        mocap = None
        if self.want_mocap:
            tail = data[size:]
            try:
                mtick, mids, mx = codec.mocap(tail)
            except Rejected as exc:
                self.counters.add(Kind.MEAS, "received", size)
                self._reject(Kind.MOCAP, exc.reason, len(tail))
                return
            mocap = (mids, mx)
        with self.cv:
            if tick <= self.current or tick >= self.steps:
                self._reject(Kind.MEAS, "tick", size)
                if mocap is not None:
                    self._reject(Kind.MOCAP, "tick", len(data) - size)
                return
            if mocap is not None and mtick != tick:
                self.counters.add(Kind.MEAS, "received", size)
                self._reject(Kind.MOCAP, "tick", len(data) - size)
                return
            self.meas[tick] = (x, truth, ids, mocap)
            self.counters.add(Kind.MEAS, "received", size)
            if mocap is not None:
                self.counters.add(Kind.MOCAP, "received", len(data) - size)
            self.cv.notify_all()  # wake the main loop once per tick, not per message

    @guarded
    def _zv(self, j: int, sample: Any) -> None:
        """Member j's (z, v) (its subscription or a query's reply for its key)."""
        data = sample.payload.to_bytes()
        try:
            tick, z, v = self.codec.zv(data, j)
        except Rejected as exc:
            self._reject(Kind.ZV, exc.reason, len(data))
            return
        with self.cv:
            if tick > self.current + KEPT_PER_MEMBER or tick >= self.steps:
                self._reject(Kind.ZV, "tick", len(data))
                return
            if self.dropped and (j, tick) in self.dropped:
                return  # a second copy (a query's reply) of a message already dropped
            if self.loss > 0 and lost(self.seed, self.i, j, tick, self.loss):
                self.dropped.add((j, tick))
                self.counters.add(Kind.ZV, "dropped", len(data))
                self._satisfied(j, tick)
                return
            kept = self.zv.get(j)
            if kept is None:
                kept = self.zv[j] = []
            if kept and kept[-1][0] >= tick and any(e[0] == tick for e in kept):
                return  # a duplicate (subscription and query both delivered it)
            self.counters.add(Kind.ZV, "received", len(data))
            if tick < self.current:
                self.counters.add(Kind.ZV, "late")
            # z, v view the received bytes (read-only): copied into the slots when used
            kept.append((tick, z, v, time.monotonic() + self.delay_s))
            if len(kept) > 1 and kept[-2][0] > tick:
                kept.sort(key=_tick_of)
            if len(kept) > KEPT_PER_MEMBER:
                del kept[:-KEPT_PER_MEMBER]
            if not self.delayed:
                self._satisfied(j, tick)

    def _satisfied(self, j: int, tick: int) -> None:
        # Wake the main loop once, when the last member it waits for is in (under self.cv).
        if tick == self.current and j in self.need:
            self.need.discard(j)
            if not self.need:
                self.cv.notify_all()

    @guarded
    def _liveliness(self, sample: Any) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        if len(parts) != 4 or parts[1] != self.run:
            return
        gone = sample.kind == zenoh.SampleKind.DELETE
        with self.cv:
            if parts[2] == "world":
                self.world_alive = not gone
                self.world_seen = self.world_seen or not gone
            elif vehicle_id(parts[2], self.n) >= 0:
                j = vehicle_id(parts[2], self.n)
                if gone and j in self.seen:
                    self.dead.add(j)
                self.seen.add(j)
            self.cv.notify_all()

    @guarded
    def _stop(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        try:
            self.codec.stop(data)
        except Rejected as exc:
            self._reject(Kind.STOP, exc.reason, len(data))
            return
        with self.cv:
            self.counters.add(Kind.STOP, "received", len(data))
            self.stop = True
            self.cv.notify_all()

    @guarded
    def _hello(self, query: Any) -> None:
        query.reply(query.key_expr, b"ready")

    @guarded
    def _query(self, query: Any) -> None:
        data = self.latest_zv
        if data is not None:
            query.reply(query.key_expr, data)

    # -- main loop ------------------------------------------------------------------------
    def subscribe_zv(self, session: Any, j: int) -> Any:
        """A subscription to member j's (z, v), called back on Zenoh's receiving thread."""
        from ._transport import key

        return session.declare_subscriber(key(self.run, j, "zv"), direct(partial(self._zv, j)))

    def _subscribe(self, session: Any, members: list[int], tick: int) -> list[int]:
        """Subscribe to the members not yet subscribed (returned), drop those gone for more
        than UNSUBSCRIBE_AFTER ticks."""
        last = self.last_member
        fresh = []
        for j in members:
            last[j] = tick
            if j != self.i and j not in self.subs:
                self.subs[j] = self.subscribe_zv(session, j)
                fresh.append(j)
        if len(last) > len(members):
            for j in [j for j, t in last.items() if tick - t > UNSUBSCRIBE_AFTER]:
                sub = self.subs.pop(j, None)
                if sub is not None:
                    sub.undeclare()
                del last[j]
        return fresh

    def _ask(self, session: Any, j: int) -> None:
        from ._transport import key

        self.events["queries"] += 1
        session.get(key(self.run, j, "zv"), direct(partial(self._reply, j)), timeout=1.0)

    def greet(self, session: Any, members: list[int]) -> None:
        """Wait (bounded by the spec's deadline) until each member's ``hello`` answers."""
        from ._transport import key

        end = time.monotonic() + float(self.spec["deadline_s"])
        for j in members:
            while time.monotonic() < end:
                replies = session.get(key(self.run, j, "hello"), timeout=1.0)
                if any(getattr(r, "ok", None) is not None for r in replies):
                    break
                time.sleep(0.05)

    @guarded
    def _reply(self, j: int, reply: Any) -> None:
        ok = getattr(reply, "ok", None)
        if ok is not None:
            self._zv(j, ok)

    def _wait_world(self, deadline: float) -> int | None:
        """The next tick's measurement (and mocap), or None when the run is over."""
        with self.cv:
            while True:
                # the newest complete measurement: one lost in transit must not stall us
                if self.meas:
                    return max(self.meas)
                if self.stop or (self.world_seen and not self.world_alive):
                    return None
                if time.monotonic() > deadline or self._orphaned():
                    return None
                self.cv.wait(0.2)

    def _orphaned(self) -> bool:
        return self.parent is not None and os.getppid() != self.parent

    @guarded
    def _kill(self, sample: Any) -> None:
        from ._transport import payload

        try:
            who = json.loads(payload(sample)).get("vehicle")
        except (ValueError, AttributeError):
            return
        if who == self.i:  # a fault asked by a world whose vehicles are not its children
            os.kill(os.getpid(), signal.SIGKILL)

    def run_loop(self, session: Any) -> int:
        from ._transport import key

        codec = self.codec
        p, i = self.prog, self.i
        pub_zv = publisher(session, key(self.run, i, "zv"))
        pub_u = publisher(session, key(self.run, i, "u"))
        rate = self.opt["rate"]
        wait_bound = 0.5 * float(self.opt["tick_timeout"]) if rate is None else 0.6 / float(rate)
        hold = self.opt["on_missing"] == "hold"
        end = time.monotonic() + float(self.spec["deadline_s"])
        xi = None
        xd: Any = None  # the disturbance observer's state (with one), carried tick to tick
        observed = p.observed
        K, r, m, rm = p.K, p.r, p.m, p.r * p.m
        coupled, dt = p.coupled, p.dt
        me = np.int32(i)
        pad_ids = np.full(K, i, np.int32)  # the slots' padding: itself, masked out
        only_me = np.zeros(K, bool)
        only_me[0] = True
        monotonic = time.monotonic
        compute, phases, counters = self.compute, self.phases, self.counters
        cpu0 = None
        # No collector pauses inside a tick: what start-up made is frozen, young garbage is
        # collected every GC_EVERY ticks, between ticks.
        gc.freeze()
        gc.disable()
        while True:
            if len(compute) % GC_EVERY == GC_EVERY - 1:
                gc.collect(0)
            tick = self._wait_world(end)
            if tick is None:
                break
            t0 = monotonic()
            if cpu0 is None:
                cpu0 = time.process_time()
            with self.cv:
                self.current = tick
                x, truth, ids, mocap = self.meas.pop(tick)
                if self.meas:
                    for old in [k for k in self.meas if k < tick]:
                        del self.meas[old]
                if self.dropped:
                    self.dropped = {d for d in self.dropped if d[1] >= tick - 1}
                dead = set(self.dead) if self.dead else None
            members = ids  # the count member ids, itself first
            if dead is not None:
                members = [j for j in members if j == i or j not in dead]
            t = np.float64(tick * dt)
            fresh = xd is None  # the disturbance observer starts from the first z^i
            if fresh and observed:
                xd = p.disturbance_init()
            if p.q:
                if xi is None:
                    xi = p.observer_init(truth)
                if observed:
                    zv, xi_next, xd_next = p.measure_sensor(me, truth, xi, t, xd, fresh)
                else:
                    zv, xi_next = p.measure_sensor(me, truth, xi, t)
            else:
                # Λ^i from the members' states of the motion-capture feed; padding: itself
                xs = np.empty((K, r, m))
                xs[:] = x
                lam_ids, mask = pad_ids.copy(), only_me.copy()
                if mocap is not None:
                    c = len(mocap[0])
                    xs[:c], lam_ids[:c], mask[:c] = mocap[1], mocap[0], True
                if observed:
                    zv, xd_next = p.measure_model(me, lam_ids, mask, xs, t, xd, fresh)
                else:
                    zv = p.measure_model(me, lam_ids, mask, xs, t)
            zv = np.asarray(zv)  # (z^i, v^i) flattened: the (z, v) message's body
            z, v = zv[:rm].reshape(r, m), zv[rm:]
            zs = np.empty((K, r, m))
            zs[:] = z
            vs = np.empty((K, m))
            vs[:] = v
            slot_ids, slot_mask = pad_ids.copy(), only_me.copy()
            if coupled:
                phases.append(monotonic() - t0)
                data = codec.encode_zv(i, tick, zv)
                self.latest_zv = data
                pub_zv.put(data)
                counters.add(Kind.ZV, "sent", len(data))
                # New members are subscribed once our own (z, v) is out (a declaration takes a
                # millisecond or more). A subscription declared now may miss a message its
                # member has already sent (before the declaration reached it): ask a new
                # member's queryable at once (and, as for any member still missing, again after
                # QUERY_AFTER_S).
                for j in self._subscribe(session, members, tick):
                    self._ask(session, j)
                others = [j for j in members if j != i]
                got = self._gather(session, others, tick, t0 + wait_bound)
                phases.append(monotonic() - t0)
                s = 1
                for j in others:
                    val = got.get(j)
                    if val is None and hold and j in self.held:
                        val = self.held[j][1:]
                        self.events["held"] += 1
                    if val is None:
                        self.events["left_out"] += 1
                        continue
                    slot_ids[s], slot_mask[s] = j, True
                    zs[s], vs[s] = val
                    s += 1
            u = np.asarray(p.control(me, slot_ids, slot_mask, zs, vs))
            if p.q:
                xi = xi_next
            if observed:
                xd = xd_next
            if not all(map(math.isfinite, u.tolist())):
                self.events["nonfinite_u"] += 1
                compute.append(monotonic() - t0)
                continue  # never send a NaN: the world holds this vehicle's last input
            data = codec.encode_u(i, tick, u)
            pub_u.put(data)
            counters.add(Kind.U, "sent", len(data))
            compute.append(monotonic() - t0)
        if cpu0 is not None:
            self.cpu_s = time.process_time() - cpu0
        return 0

    def _gather(
        self, session: Any, others: list[int], tick: int, until: float
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """The members' (z, v) of ``tick`` that arrive by ``until`` (monotonic time)."""
        got: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if not others:
            return got
        backoff = QUERY_AFTER_S
        asked_at = time.monotonic() + backoff
        pending = set(others)
        with self.cv:
            self.need = {
                j for j in others if self._entry(j, tick) is None and (j, tick) not in self.dropped
            }
            while pending:
                now = time.monotonic()
                soonest = until
                for j in list(pending):
                    e = self._entry(j, tick)
                    if e is not None:
                        if e[3] <= now:
                            got[j] = (e[1], e[2])
                            self.held[j] = (tick, e[1], e[2])
                            pending.discard(j)
                        else:
                            soonest = min(soonest, e[3])
                    elif (j, tick) in self.dropped or j in self.dead:
                        pending.discard(j)
                if not pending or now >= until:
                    break
                if now >= asked_at:
                    # A subscription declared late (or not yet known to its publisher) can miss
                    # a message: ask the members still pending for their latest, with backoff,
                    # outside the lock (Zenoh's threads need it to deliver).
                    ask = [j for j in pending if self._entry(j, tick) is None]
                    self.cv.release()
                    try:
                        for j in ask:
                            self._ask(session, j)
                    finally:
                        self.cv.acquire()
                    backoff *= 2.0
                    asked_at = now + backoff
                if self.need or self.delayed:
                    self.cv.wait(max(1e-4, min(soonest, asked_at, until) - now))
            if pending:
                now = time.monotonic()
                for j in pending:
                    if self._entry(j, tick) is not None:
                        self.counters.add(Kind.ZV, "late")  # arrived, delayed past us
                    # hold keeps the freshest value that has arrived, even one that came late
                    ready = [e for e in self.zv.get(j, []) if e[3] <= now]
                    if ready and (j not in self.held or self.held[j][0] < ready[-1][0]):
                        self.held[j] = ready[-1][:3]
        return got

    def _entry(self, j: int, tick: int) -> tuple[int, np.ndarray, np.ndarray, float] | None:
        for e in self.zv.get(j, ()):
            if e[0] == tick:
                return e
        return None


def _tick_of(entry: tuple[Any, ...]) -> int:
    return int(entry[0])


def configure_cache(cache_dir: str) -> None:
    """JAX's persistent compilation cache, for every compile of this process."""
    import jax

    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


#: Seconds a vehicle waits for the world's flight description before it gives up.
WORLD_WAIT_S = 300.0


class Refused(Exception):
    """The vehicle must not fly (its Setup differs, or its id is not in the roster)."""


def ask_world(session: Any, run: str | None, timeout: float) -> dict[str, Any]:
    """The world's flight description (its info queryable), waited for up to ``timeout`` s."""
    from ._transport import key, payload

    end = time.monotonic() + timeout
    while True:
        found: dict[str, dict[str, Any]] = {}
        for reply in session.get(key(run or "*", "world", "info"), timeout=1.0):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                info = json.loads(payload(ok))
                found[str(info["run"])] = info
            except (ValueError, KeyError, TypeError):
                continue
        if len(found) == 1:
            return next(iter(found.values()))
        if len(found) > 1:
            raise Refused(
                f"several worlds answer ({', '.join(sorted(found))}); name one with --run"
            )
        if time.monotonic() > end:
            where = f"run {run!r}" if run else "any run"
            raise Refused(f"no world answered for {where} within {timeout:g} s")
        time.sleep(0.2)


def run_vehicle(
    source: Any, i: int, connect: str, *, run: str | None = None, mode: str = "client",
    parent: int | None = None, cache_dir: str | None = None, warm_flag: str | None = None,
    say: Any = None, wait_s: float = WORLD_WAIT_S,
) -> int:  # fmt: skip
    """One vehicle, in this process, from start-up to its report (see module). Returns the exit
    code: 0 flown, 1 the world went away or a start-up hook failed, 3 refused."""
    from ..simulation._setup import SetupSource
    from ._options import default_cache_dir
    from ._result import refusal
    from ._transport import key, open_retrying

    say = say or (lambda text: print(text, flush=True))
    configure_cache(cache_dir or default_cache_dir())
    import jax

    # A vehicle's calls are tiny: run them on this thread, not through XLA's dispatch thread
    # (half the CPU of a tick, measured).
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    import flatswarm  # noqa: F401  (float64)

    src = source if isinstance(source, SetupSource) else SetupSource.from_dict(source)
    setup = src.load()
    listen = ["tcp/127.0.0.1:0"] if mode == "peer" else []
    session = open_retrying(mode, listen, [connect], wait_s)
    try:
        try:
            info = ask_world(session, run, wait_s)
        except Refused as exc:
            say(f"vehicle {i}: {exc}")
            return 1
        run = info["run"]
        why = refusal(setup.digest(), info)
        if why is None and not 0 <= i < int(info["n"]):
            why = f"its id is not in the world's roster 0..{int(info['n']) - 1}"
        if why is not None:
            session.put(key(run, i, "refuse"), json.dumps({"reason": why}).encode())
            time.sleep(0.2)  # let the put leave before the session closes
            say(f"vehicle {i}: refused: {why}")
            return 3
        if i in info.get("fail_at_start", []):  # a test hook: a vehicle that dies at start-up
            say(f"vehicle {i}: failing at start-up as asked (fail_at_start)")
            return 1
        spec = {**info, "parent": parent}
        say(f"vehicle {i}: flying run {run} ({info['n']} vehicles)")
        code = _fly(session, spec, i, setup, warm_flag)
        say(f"vehicle {i}: done (exit {code})")
        return code
    finally:
        session.close()


def _fly(session: Any, spec: dict[str, Any], i: int, setup: Any, warm_flag: str | None) -> int:
    from ._transport import key

    veh = Vehicle(spec, i, setup)
    veh.prog.warm_vehicle()
    if warm_flag:  # the compilation cache is filled: the launcher starts the others now
        Path(warm_flag).touch()
    run = spec["run"]
    # the measurement (with the mocap record in the same put) and the members' (z, v) are
    # called back on Zenoh's receiving thread: no hand-over to a Python thread per message
    session.declare_subscriber(key(run, i, "meas"), direct(veh._world_msg))
    session.declare_subscriber(key(run, "world", "stop"), veh._stop)
    session.declare_subscriber(key(run, "world", "kill"), veh._kill)
    session.declare_queryable(key(run, i, "zv"), veh._query)
    session.declare_queryable(key(run, i, "hello"), veh._hello)
    session.liveliness().declare_subscriber(key(run, "*", "alive"), veh._liveliness, history=True)
    # Members of tick 0, subscribed before this vehicle says it is ready.
    first = [j for j in spec.get("initial_members", {}).get(str(i), []) if j != i]
    for j in first:
        veh.subs[j] = veh.subscribe_zv(session, j)
        veh.last_member[j] = 0
    # Ready only once every initial member answers: its reply comes over the link our
    # subscriptions went out on, so its publications of tick 0 will reach us.
    veh.greet(session, first)
    token = session.liveliness().declare_token(key(run, i, "alive"))
    code = veh.run_loop(session)
    report = {
        "vehicle": i, "counters": veh.counters.snapshot(),
        "events": {**veh.events, "callback_errors": getattr(veh, "callback_errors", 0)},
        "compute_s": veh.compute, "phases": veh.phases,
        "cpu_s": veh.cpu_s, "ticks": len(veh.compute), "rss_mib": peak_rss_mib(),
    }  # fmt: skip
    session.put(key(run, i, "report"), json.dumps(report).encode())
    time.sleep(0.1)  # the report leaves before the token goes
    token.undeclare()
    return code


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m flatswarm.runtime._vehicle")
    ap.add_argument("--source-file", required=True)
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--mode", choices=("client", "peer"), default="client")
    ap.add_argument("--run", default=None)
    ap.add_argument("--parent", type=int, default=None)
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--warm-flag", default=None)
    args = ap.parse_args(argv)
    if args.parent is not None:
        _die_with_parent()
        if os.getppid() != args.parent:
            return 1
    source = json.loads(Path(args.source_file).read_text())
    try:
        return run_vehicle(
            source, args.id, args.connect, run=args.run, mode=args.mode, parent=args.parent,
            cache_dir=args.cache_dir, warm_flag=args.warm_flag,
        )  # fmt: skip
    except Exception as exc:  # one line for the launcher's log, not a traceback
        from .._errors import FlatswarmError

        if isinstance(exc, FlatswarmError):
            print(f"vehicle {args.id}: {exc}", flush=True)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
