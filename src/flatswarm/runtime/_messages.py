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
count of members (≤ K) that fixes its length. A ``mocap`` record travels in the same Zenoh put as
its tick's ``meas`` record, right after it (one message per vehicle and tick from the world);
each record is checked and counted as its own message. :func:`decode` checks the size, the
layout (magic, version, kind), the run, the sender (in the roster and matching the key), that
every number is finite and the member ids; the receiver then checks the tick; a message failing
any check is dropped and counted under that reason, never trusted. :class:`Codec` makes the same
checks in the same order on the per-tick paths, without building a record.
"""

from __future__ import annotations

import enum
import functools
import math
import struct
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
#: The header as a struct (the same 16 bytes as ``HEADER``).
_HEAD = struct.Struct("<HBBIII")
_COUNT = struct.Struct("<II")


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


@functools.lru_cache(maxsize=1024)
def _dtype(r: int, m: int, q: int, K: int, kind: Kind, count: int | None) -> np.dtype[Any]:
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
        return _dtype(self.r, self.m, self.q, self.K, Kind(kind), count)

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


def header(kind: Kind, run: int, sender: int, tick: int) -> bytes:
    """The 16-byte header of a message."""
    return _HEAD.pack(MAGIC, VERSION, int(kind), run, sender, tick)


def encode(layouts: Layouts, kind: Kind, run: int, sender: int, tick: int, **body: Any) -> bytes:
    """One message as bytes (a ``mocap`` one sized by its ``count``)."""
    count = int(body["count"]) if kind is Kind.MOCAP and "count" in body else None
    rec = np.zeros((), layouts.dtype(kind, count))
    rec["magic"], rec["ver"], rec["kind"] = MAGIC, VERSION, int(kind)
    rec["run"], rec["sender"], rec["tick"] = run, sender, tick
    for name, value in body.items():
        rec[name] = value
    return rec.tobytes()


def count_pad(count: int) -> bytes:
    """A ``mocap`` body's first 8 bytes: its count and the padding."""
    return _COUNT.pack(count, 0)


def encode_mocap(run: int, tick: int, ids: np.ndarray, x: np.ndarray) -> bytes:
    """A ``mocap`` message of ``len(ids)`` members with states x (c, r, m): the bytes
    :func:`encode` makes, without a record."""
    return (
        _HEAD.pack(MAGIC, VERSION, Kind.MOCAP, run, WORLD, tick)
        + _COUNT.pack(len(ids), 0)
        + np.ascontiguousarray(ids, "<i4").tobytes()
        + np.ascontiguousarray(x, "<f8").tobytes()
    )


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


def _finite(data: bytes, offset: int, count: int) -> bool:
    """Whether the ``count`` float64 numbers at ``offset`` are all finite."""
    if count == 0:
        return True
    f = np.frombuffer(data, "<f8", count, offset)
    return bool(np.isfinite(f).all())


def _mocap_count(layouts: Layouts, data: bytes) -> int:
    """A ``mocap`` message's count, checked before its size (the one variable layout)."""
    if len(data) < HEADER_BYTES + 8:
        raise Rejected("size")
    count = int.from_bytes(data[HEADER_BYTES : HEADER_BYTES + 4], "little")
    if count > layouts.K:
        raise Rejected("members")
    return count


def _check(
    data: bytes, size: int, kind: Kind, run: int, senders: range | tuple[int, ...],
    expect_sender: int | None,
) -> int:  # fmt: skip
    """Size, layout, run and sender of one message; its tick."""
    if len(data) != size:
        raise Rejected("size")
    magic, ver, k, rh, sender, tick = _HEAD.unpack_from(data)
    if magic != MAGIC or ver != VERSION or k != kind:
        raise Rejected("layout")
    if rh != run:
        raise Rejected("run")
    if sender not in senders or (expect_sender is not None and sender != expect_sender):
        raise Rejected("sender")
    return int(tick)


def _ids_ok(ids: np.ndarray, count: int, K: int, n: int) -> bool:
    if count > K:
        return False
    if count == 0:
        return True
    head = ids[:count]
    return bool(head.min() >= 0 and head.max() < n)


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
    count = _mocap_count(layouts, data) if kind is Kind.MOCAP else None
    dt = layouts.dtype(kind, count)
    _check(data, dt.itemsize, kind, run, senders, expect_sender)
    rec = np.frombuffer(data, dt)[0]
    assert dt.names is not None
    for name in dt.names[len(HEADER) :]:
        v = rec[name]
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            raise Rejected("nonfinite")
    if kind in (Kind.MEAS, Kind.MOCAP):
        if not _ids_ok(rec["ids"], int(rec["count"]), layouts.K, n):
            raise Rejected("members")
    return rec


class Codec:
    """The hot paths of one process's messages for one run: the same checks as
    :func:`decode`, in the same order, without building a record (numbers unpacked with
    ``struct``, arrays viewing the received bytes), and the encoders of the per-tick
    messages."""

    def __init__(self, layouts: Layouts, run: int, n: int) -> None:
        self.lay, self.run, self.n = layouts, run, n
        r, m, q, K = layouts.r, layouts.m, layouts.q, layouts.K
        self.r, self.m, self.q, self.K = r, m, q, K
        self.rm = r * m
        self.roster = range(n)
        self.world = (WORLD,)
        self.meas_size = layouts.size(Kind.MEAS)
        self.zv_size = layouts.size(Kind.ZV)
        self.u_size = layouts.size(Kind.U)
        self.stop_size = layouts.size(Kind.STOP)
        self._zv_f = struct.Struct(f"<{self.rm + m}d")
        self._u_f = struct.Struct(f"<{m}d")
        # MEAS: x (r, m) [, truth (q, m)], count, pad, ids (K,)
        self._meas_nf = (r + q) * m
        self._meas_f = struct.Struct(f"<{self._meas_nf}dII{K}i")

    def zv(self, data: bytes, sender: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(tick, z (r, m), v (m,)) of a (z, v) message that ``sender``'s key carried."""
        tick = _check(data, self.zv_size, Kind.ZV, self.run, self.roster, sender)
        if not all(map(math.isfinite, self._zv_f.unpack_from(data, HEADER_BYTES))):
            raise Rejected("nonfinite")
        f = np.frombuffer(data, "<f8", self.rm + self.m, HEADER_BYTES)
        return tick, f[: self.rm].reshape(self.r, self.m), f[self.rm :]

    def u(self, data: bytes, sender: int) -> tuple[int, tuple[float, ...]]:
        """(tick, u (m numbers)) of an input message that ``sender``'s key carried."""
        tick = _check(data, self.u_size, Kind.U, self.run, self.roster, sender)
        u = self._u_f.unpack_from(data, HEADER_BYTES)
        if not all(map(math.isfinite, u)):
            raise Rejected("nonfinite")
        return tick, u

    def meas(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray | None, int, list[int]]:
        """(tick, x (r, m), truth (q, m) or None, count, the count member ids) of a
        measurement."""
        tick = _check(data, self.meas_size, Kind.MEAS, self.run, self.world, None)
        vals = self._meas_f.unpack_from(data, HEADER_BYTES)
        nf = self._meas_nf
        if not all(map(math.isfinite, vals[:nf])):
            raise Rejected("nonfinite")
        count = vals[nf]
        ids = vals[nf + 2 : nf + 2 + count]
        if count > self.K or (count and (min(ids) < 0 or max(ids) >= self.n)):
            raise Rejected("members")
        f = np.frombuffer(data, "<f8", nf, HEADER_BYTES)
        x = f[: self.rm].reshape(self.r, self.m)
        truth = f[self.rm :].reshape(self.q, self.m) if self.q else None
        return tick, x, truth, count, list(ids)

    def mocap(self, data: bytes) -> tuple[int, list[int], np.ndarray]:
        """(tick, ids (c,), x (c, r, m)) of a motion-capture message."""
        c = _mocap_count(self.lay, data)
        size = HEADER_BYTES + 8 + 4 * c + 8 * c * self.rm
        tick = _check(data, size, Kind.MOCAP, self.run, self.world, None)
        at = HEADER_BYTES + 8 + 4 * c
        if not all(map(math.isfinite, struct.unpack_from(f"<{c * self.rm}d", data, at))):
            raise Rejected("nonfinite")
        ids = struct.unpack_from(f"<{c}i", data, HEADER_BYTES + 8)
        if c and (min(ids) < 0 or max(ids) >= self.n):
            raise Rejected("members")
        x = np.frombuffer(data, "<f8", c * self.rm, at).reshape(c, self.r, self.m)
        return tick, list(ids), x

    def stop(self, data: bytes) -> int:
        """The tick of a stop message."""
        return _check(data, self.stop_size, Kind.STOP, self.run, self.world, None)

    def encode_zv(self, sender: int, tick: int, zv: np.ndarray) -> bytes:
        """A (z, v) message from z and v flattened into one (r·m + m,) array."""
        body = np.ascontiguousarray(zv, "<f8").tobytes()
        return _HEAD.pack(MAGIC, VERSION, Kind.ZV, self.run, sender, tick) + body

    def encode_u(self, sender: int, tick: int, u: np.ndarray) -> bytes:
        body = np.ascontiguousarray(u, "<f8").tobytes()
        return _HEAD.pack(MAGIC, VERSION, Kind.U, self.run, sender, tick) + body
