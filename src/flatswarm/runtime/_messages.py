"""Fixed binary layouts of the runtime's messages, and their validation.

Every message is one packed little-endian record (a numpy structured dtype, so the layout is data;
``flight.json`` lists every layout under ``layouts``), never pickle. The 16-byte header is

====== ===== =================================================================
field  type  meaning
====== ===== =================================================================
magic  u2    0x4653 ("FS")
ver    u1    layout version (``VERSION``)
kind   u1    :class:`Kind`
run    u4    CRC-32 of the run id (the run's key segment)
sender u4    vehicle id, or ``WORLD`` for the world
tick   u4    control tick k (time k·τ)
====== ===== =================================================================

followed by a payload whose shape is fixed for the run by (r, m, q, K); only ``mocap`` carries a
count of members (≤ K) that fixes its length. :func:`decode` checks the size, the layout (magic,
version, kind), the run, the sender (in the roster and matching the key), that every number is
finite and the member ids; the receiver then checks the tick; a message failing any check is
dropped and counted under that reason, never trusted.
"""

from __future__ import annotations

import enum
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

MAGIC = 0x4653
VERSION = 1
#: Sender id of the world process.
WORLD = 0xFFFFFFFF
#: Reasons a message is rejected, in the order they are checked.
REJECT_REASONS = ("size", "layout", "run", "sender", "tick", "nonfinite", "members")

HEADER_BYTES = 16
HEADER = [
    ("magic", "<u2"),
    ("ver", "u1"),
    ("kind", "u1"),
    ("run", "<u4"),
    ("sender", "<u4"),
    ("tick", "<u4"),
]


class Kind(enum.IntEnum):
    """Message kinds; the last segment of the key ``flatswarm/<run>/<vehicle>/<kind>``."""

    MEAS = 1  #: world → vehicle i: its own state (and true flat derivatives) and its members
    MOCAP = 2  #: world → vehicle i: the states of its members (``model`` measurement only)
    ZV = 3  #: vehicle j → its neighbours: (z^j, v^j)
    U = 4  #: vehicle i → world: u^i
    STOP = 5  #: world → all: the run is over

    @property
    def key(self) -> str:
        return self.name.lower()


def run_hash(run: str) -> int:
    """The header's run field: CRC-32 of the run id."""
    return zlib.crc32(run.encode()) & 0xFFFFFFFF


@dataclass(frozen=True)
class Layouts:
    """The run's message layouts, fixed by r, m, q (true flat derivatives measured) and K
    (member capacity, the vehicle itself included)."""

    r: int
    m: int
    q: int
    K: int

    def dtype(self, kind: Kind, count: int | None = None) -> np.dtype[Any]:
        """The record of ``kind``; a ``mocap`` record carries ``count`` ≤ K members (default K),
        so it costs the members actually sent, not the capacity."""
        r, m, q, K = self.r, self.m, self.q, self.K
        body: list[Any]
        if kind is Kind.MEAS:
            body = [("x", "<f8", (r, m)), ("count", "<u4"), ("pad", "<u4"), ("ids", "<i4", (K,))]
            if q:
                body.insert(1, ("truth", "<f8", (q, m)))
        elif kind is Kind.MOCAP:
            c = K if count is None else count
            body = [("count", "<u4"), ("pad", "<u4"), ("ids", "<i4", (c,)), ("x", "<f8", (c, r, m))]
        elif kind is Kind.ZV:
            body = [("z", "<f8", (r, m)), ("v", "<f8", (m,))]
        elif kind is Kind.U:
            body = [("u", "<f8", (m,))]
        else:
            body = []
        return np.dtype(HEADER + body)

    def size(self, kind: Kind, count: int | None = None) -> int:
        """Bytes of one message of this kind (a ``mocap`` one with ``count`` members)."""
        return int(self.dtype(kind, count).itemsize)

    def describe(self) -> dict[str, Any]:
        """Every layout as {kind: {"bytes": n, "fields": [(name, type, shape), ...]}}."""
        out = {}
        for kind in Kind:
            dt = self.dtype(kind)
            fields = []
            assert dt.names is not None
            for name in dt.names:
                sub = dt.fields[name][0] if dt.fields else None
                assert sub is not None
                base = sub.base.str if sub.shape else sub.str
                fields.append([name, base, list(sub.shape)])
            out[kind.key] = {"bytes": int(dt.itemsize), "fields": fields}
        return out


def encode(layouts: Layouts, kind: Kind, run: int, sender: int, tick: int, **body: Any) -> bytes:
    """One message as bytes (a ``mocap`` one sized by its ``count``)."""
    count = int(body["count"]) if kind is Kind.MOCAP and "count" in body else None
    rec = np.zeros((), layouts.dtype(kind, count))
    rec["magic"], rec["ver"], rec["kind"] = MAGIC, VERSION, int(kind)
    rec["run"], rec["sender"], rec["tick"] = run, sender, tick
    for name, value in body.items():
        rec[name] = value
    return rec.tobytes()


def batch(layouts: Layouts, kind: Kind, run: int, sender: int, tick: int, n: int) -> np.ndarray:
    """n records of one kind with their headers filled: fill the bodies, then slice
    ``tobytes()`` into messages (one allocation for a whole tick's publications)."""
    rec = np.zeros(n, layouts.dtype(kind))
    rec["magic"], rec["ver"], rec["kind"] = MAGIC, VERSION, int(kind)
    rec["run"], rec["sender"], rec["tick"] = run, sender, tick
    return rec


class Rejected(Exception):
    """A message failed a check; ``reason`` is one of ``REJECT_REASONS``."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def decode(
    layouts: Layouts,
    kind: Kind,
    data: bytes,
    *,
    run: int,
    senders: range | tuple[int, ...],
    expect_sender: int | None,
    n: int,
) -> np.void:
    """The record in ``data``, or :class:`Rejected`.

    Args:
        senders: the ids allowed to send this kind (the roster, or ``(WORLD,)``).
        expect_sender: the id the key names (a vehicle may speak only under its own key), or
            None when the key names the subject rather than the sender (world messages).
        n: the roster size, for member ids.
    """
    count = None
    if kind is Kind.MOCAP:  # the one variable layout: its count says its size
        if len(data) < HEADER_BYTES + 8:
            raise Rejected("size")
        count = int.from_bytes(data[HEADER_BYTES : HEADER_BYTES + 4], "little")
        if count > layouts.K:
            raise Rejected("members")
    dt = layouts.dtype(kind, count)
    if len(data) != dt.itemsize:
        raise Rejected("size")
    rec = np.frombuffer(data, dt)[0]
    if int(rec["magic"]) != MAGIC or int(rec["ver"]) != VERSION or int(rec["kind"]) != kind:
        raise Rejected("layout")
    if int(rec["run"]) != run:
        raise Rejected("run")
    sender = int(rec["sender"])
    if sender not in senders or (expect_sender is not None and sender != expect_sender):
        raise Rejected("sender")
    assert dt.names is not None
    for name in dt.names[len(HEADER) :]:
        v = rec[name]
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            raise Rejected("nonfinite")
    if kind in (Kind.MEAS, Kind.MOCAP):
        ids = rec["ids"]
        count = int(rec["count"])
        if count > layouts.K or np.any((ids[:count] < 0) | (ids[:count] >= n)):
            raise Rejected("members")
    return rec
