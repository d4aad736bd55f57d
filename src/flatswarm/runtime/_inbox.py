"""What the world tells one vehicle: its measurements, the stop, who is alive, a fault's kill.

Zenoh's threads call the ``on_*`` callbacks; each message is checked (and counted) as its own
message, and the vehicle's main loop reads what they keep under the one condition ``cv`` that
it also waits on for its members' (z, v) (:class:`~._exchange.Exchange`).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from typing import Any

from ._messages import Codec, Kind, Rejected
from ._stats import Counters
from ._transport import guarded, vehicle_id


class Inbox:
    """The world's messages to vehicle ``i`` and the state the vehicle shares with Zenoh's
    threads: the condition ``cv``, the tick being computed ``current``, the counters and the
    vehicles whose liveliness token is gone (``dead``)."""

    def __init__(
        self, codec: Codec, i: int, n: int, run: str, steps: int, want_mocap: bool,
        counters: Counters, parent: int | None,
    ) -> None:  # fmt: skip
        self.codec, self.i, self.n, self.run, self.steps = codec, i, n, run, steps
        self.want_mocap = want_mocap  # the model measurement of a coupled model
        self.counters = counters
        self.parent = parent
        self.cv = threading.Condition()
        self.current = -1  # the tick being computed
        # tick -> (x, truth, member ids, (mocap ids, mocap states) or None): complete ones only
        self.meas: dict[int, tuple[Any, ...]] = {}
        self.dead: set[int] = set()  # tokens seen, then gone
        self.seen: set[int] = set()
        self.world_alive = False
        self.world_seen = False
        self.stop = False

    def _reject(self, kind: Any, reason: str, nbytes: int) -> None:
        self.counters.reject(kind, reason, nbytes)

    # -- Zenoh callbacks (Zenoh's threads) ------------------------------------------------
    @guarded
    def on_meas(self, sample: Any) -> None:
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
    def on_liveliness(self, sample: Any) -> None:
        """A liveliness token came or went: the world's, or a vehicle's."""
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
    def on_stop(self, sample: Any) -> None:
        """The world's stop: the main loop ends after its tick."""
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
    def on_kill(self, sample: Any) -> None:
        """A fault injection's kill, addressed to one vehicle."""
        from ._transport import payload

        try:
            who = json.loads(payload(sample)).get("vehicle")
        except (ValueError, AttributeError):
            return
        if who == self.i:  # a fault asked by a world whose vehicles are not its children
            os.kill(os.getpid(), signal.SIGKILL)

    # -- main loop ------------------------------------------------------------------------
    def wait_world(self, deadline: float) -> int | None:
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

    def take(self, tick: int) -> tuple[Any, ...]:
        """Start computing ``tick`` (under ``cv``): its measurement (x, truth, member ids, mocap
        or None); older ones still kept are dropped."""
        self.current = tick
        got = self.meas.pop(tick)
        if self.meas:
            for old in [k for k in self.meas if k < tick]:
                del self.meas[old]
        return got
