"""One vehicle's exchange of (z, v) with its members: subscriptions, queries, loss, delay, hold.

A vehicle subscribes to each member's (z, v) key when it first appears, asks that member's
queryable for its latest (z, v) at once (a subscription declared late can miss a message already
sent), and again, with backoff, while it is missing; it answers the same questions about its
own. The injected loss is a seeded coin per (receiver, sender, tick) (:func:`lost`), the delay
holds a message back until it is due, and a member missing at the wait bound is held (its last
value) or left out (see :mod:`._vehicle`).
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np

from ._inbox import Inbox
from ._messages import Codec, Kind, Rejected
from ._transport import direct, guarded

#: Lockstep: a fresh member's (z, v) is asked of its queryable after this wait [s].
QUERY_AFTER_S = 0.02
#: (z, v) messages kept per member (several are in flight when --delay exceeds a period).
KEPT_PER_MEMBER = 8
#: Ticks a former member stays subscribed (a member that comes back costs no new declaration).
UNSUBSCRIBE_AFTER = 3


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


Entry = tuple[int, np.ndarray, np.ndarray, float]  # (tick, z, v, available at [monotonic s])


class Exchange:
    """The members' (z, v) as vehicle ``i`` receives them, and its own as it answers for them.

    Shares the inbox's condition, counters, current tick and dead vehicles; ``events`` counts
    the queries it makes and the members it holds or leaves out."""

    def __init__(
        self, inbox: Inbox, codec: Codec, i: int, run: str, steps: int, options: dict[str, Any],
        events: dict[str, int],
    ) -> None:  # fmt: skip
        self.inbox, self.codec, self.i, self.run, self.steps = inbox, codec, i, run, steps
        self.cv, self.counters, self.events = inbox.cv, inbox.counters, events
        self.delay_s = float(options["delay_ms"]) / 1e3
        self.delayed = self.delay_s > 0
        self.loss, self.seed = float(options["loss"]), int(options["seed"])
        self.need: set[int] = set()  # members whose (z, v) the main loop still waits for
        # j -> its last few (tick, z, v, available at), oldest first (several are in flight
        # when --delay exceeds a period)
        self.zv: dict[int, list[Entry]] = {}
        self.held: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self.dropped: set[tuple[int, int]] = set()
        self.latest_zv: bytes | None = None  # its own last (z, v) message
        self.subs: dict[int, Any] = {}
        self.last_member: dict[int, int] = {}

    # -- Zenoh callbacks (Zenoh's threads) ------------------------------------------------
    @guarded
    def on_zv(self, j: int, sample: Any) -> None:
        """Member j's (z, v) (its subscription or a query's reply for its key)."""
        data = sample.payload.to_bytes()
        try:
            tick, z, v = self.codec.zv(data, j)
        except Rejected as exc:
            self.counters.reject(Kind.ZV, exc.reason, len(data))
            return
        with self.cv:
            current = self.inbox.current
            if tick > current + KEPT_PER_MEMBER or tick >= self.steps:
                self.counters.reject(Kind.ZV, "tick", len(data))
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
            if tick < current:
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
        if tick == self.inbox.current and j in self.need:
            self.need.discard(j)
            if not self.need:
                self.cv.notify_all()

    @guarded
    def on_reply(self, j: int, reply: Any) -> None:
        """A reply of member j's queryable."""
        ok = getattr(reply, "ok", None)
        if ok is not None:
            self.on_zv(j, ok)

    @guarded
    def on_query(self, query: Any) -> None:
        """A question for this vehicle's latest (z, v)."""
        data = self.latest_zv
        if data is not None:
            query.reply(query.key_expr, data)

    @guarded
    def on_hello(self, query: Any) -> None:
        """A member's start-up question: this vehicle is subscribed and ready."""
        query.reply(query.key_expr, b"ready")

    # -- main loop ------------------------------------------------------------------------
    def subscribe_zv(self, session: Any, j: int) -> Any:
        """A subscription to member j's (z, v), called back on Zenoh's receiving thread."""
        from ._transport import key

        return session.declare_subscriber(key(self.run, j, "zv"), direct(partial(self.on_zv, j)))

    def subscribe(self, session: Any, members: list[int], tick: int) -> list[int]:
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

    def ask(self, session: Any, j: int) -> None:
        """Ask member j's queryable for its latest (z, v) (the reply comes to :meth:`on_zv`)."""
        from ._transport import key

        self.events["queries"] += 1
        session.get(key(self.run, j, "zv"), direct(partial(self.on_reply, j)), timeout=1.0)

    def greet(self, session: Any, members: list[int], deadline_s: float) -> None:
        """Wait (bounded by ``deadline_s``) until each member's ``hello`` answers."""
        from ._transport import key

        end = time.monotonic() + deadline_s
        for j in members:
            while time.monotonic() < end:
                replies = session.get(key(self.run, j, "hello"), timeout=1.0)
                if any(getattr(r, "ok", None) is not None for r in replies):
                    break
                time.sleep(0.05)

    def forget(self, tick: int) -> None:
        """Drop the loss records of ticks before ``tick - 1`` (under ``cv``)."""
        if self.dropped:
            self.dropped = {d for d in self.dropped if d[1] >= tick - 1}

    def gather(
        self, session: Any, others: list[int], tick: int, until: float
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """The members' (z, v) of ``tick`` that arrive by ``until`` (monotonic time)."""
        got: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if not others:
            return got
        backoff = QUERY_AFTER_S
        asked_at = time.monotonic() + backoff
        pending = set(others)
        dead = self.inbox.dead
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
                    elif (j, tick) in self.dropped or j in dead:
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
                            self.ask(session, j)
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

    def fill(
        self, got: dict[int, tuple[np.ndarray, np.ndarray]], others: list[int], hold: bool,
        ids: np.ndarray, mask: np.ndarray, zs: np.ndarray, vs: np.ndarray,
    ) -> None:  # fmt: skip
        """Slots 1.. of Ψ^i's members from ``got``, in place; a missing member is held (with
        ``hold``, its last value) or left out."""
        s = 1
        for j in others:
            val = got.get(j)
            if val is None and hold and j in self.held:
                val = self.held[j][1:]
                self.events["held"] += 1
            if val is None:
                self.events["left_out"] += 1
                continue
            ids[s], mask[s] = j, True
            zs[s], vs[s] = val
            s += 1

    def _entry(self, j: int, tick: int) -> Entry | None:
        for e in self.zv.get(j, ()):
            if e[0] == tick:
                return e
        return None


def _tick_of(entry: tuple[Any, ...]) -> int:
    return int(entry[0])
