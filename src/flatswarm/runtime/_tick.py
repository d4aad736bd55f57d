"""One vehicle's tick: Algorithm 1's step from a measurement to the input it publishes.

Per tick k: take its measurement (and, for the ``model`` measurement, its members' states from
the ``mocap`` record), form z^i and v^i (:class:`~._program.Program`), publish (z^i, v^i),
gather its members' (:class:`~._exchange.Exchange`), compute u^i = Ψ^i and publish it to the
world. What the world sends comes in through the :class:`~._inbox.Inbox`.
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any

import numpy as np

from ._exchange import Exchange
from ._inbox import Inbox
from ._messages import Kind
from ._transport import publisher

#: Ticks between the young-generation collections a vehicle makes itself (see run_loop).
GC_EVERY = 100


class Vehicle:
    """The state of one vehicle's process (see :mod:`._vehicle`): its compiled program, its
    inbox from the world, its exchange with its members, and its timings."""

    def __init__(self, spec: dict[str, Any], i: int, setup: Any) -> None:
        from . import _messages as msg
        from ._program import Program
        from ._stats import Counters

        self.spec, self.i, self.n = spec, i, int(spec["n"])
        self.run, self.rh = spec["run"], msg.run_hash(spec["run"])
        self.opt = spec["options"]
        self.prog = Program(setup, int(spec["K"]))
        self.lay = self.prog.layouts
        self.codec = msg.Codec(self.lay, self.rh, self.n)
        self.steps = self.prog.steps
        self.counters = Counters()
        self.events = {"held": 0, "left_out": 0, "queries": 0, "nonfinite_u": 0}
        want_mocap = self.prog.q == 0 and self.prog.coupled
        self.inbox = Inbox(
            self.codec, i, self.n, self.run, self.steps, want_mocap, self.counters,
            spec.get("parent"),
        )  # fmt: skip
        self.exchange = Exchange(
            self.inbox, self.codec, i, self.run, self.steps, self.opt, self.events
        )
        self.compute: list[float] = []
        self.phases: list[float] = []
        self.cpu_s = 0.0  # process CPU (all threads) from the first tick to the last

    @property
    def callback_errors(self) -> int:
        """Unexpected errors in its Zenoh callbacks (each message dropped, see ``guarded``)."""
        return sum(getattr(o, "callback_errors", 0) for o in (self.inbox, self.exchange))

    def run_loop(self, session: Any) -> int:
        """Fly: one tick per measurement until the run is over (see :mod:`._vehicle`)."""
        from ._transport import key

        codec, inbox, ex = self.codec, self.inbox, self.exchange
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
            tick = inbox.wait_world(end)
            if tick is None:
                break
            t0 = monotonic()
            if cpu0 is None:
                cpu0 = time.process_time()
            with inbox.cv:
                x, truth, ids, mocap = inbox.take(tick)
                ex.forget(tick)
                dead = set(inbox.dead) if inbox.dead else None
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
                ex.latest_zv = data
                pub_zv.put(data)
                counters.add(Kind.ZV, "sent", len(data))
                # New members are subscribed once our own (z, v) is out (a declaration takes a
                # millisecond or more). A subscription declared now may miss a message its
                # member has already sent (before the declaration reached it): ask a new
                # member's queryable at once (and, as for any member still missing, again after
                # QUERY_AFTER_S).
                for j in ex.subscribe(session, members, tick):
                    ex.ask(session, j)
                others = [j for j in members if j != i]
                got = ex.gather(session, others, tick, t0 + wait_bound)
                phases.append(monotonic() - t0)
                ex.fill(got, others, hold, slot_ids, slot_mask, zs, vs)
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
