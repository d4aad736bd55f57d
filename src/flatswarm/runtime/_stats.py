"""Message counters: what a process sent, received, dropped (injected), rejected and saw late."""

from __future__ import annotations

import threading
from typing import Any

from ._messages import REJECT_REASONS, Kind


class Counters:
    """Per-kind message counts of one process; thread-safe (Zenoh calls back on its threads)."""

    FIELDS = ("sent", "received", "dropped", "rejected", "late", "bytes_sent", "bytes_received")

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.c: dict[str, dict[str, Any]] = {
            k.key: {**{f: 0 for f in self.FIELDS}, "rejected_by": {}} for k in Kind
        }
        self._of = {k: self.c[k.key] for k in Kind}  # by Kind, without its name per call

    def add(self, kind: Kind, what: str, nbytes: int = 0) -> None:
        with self._lock:
            d = self._of[kind]
            d[what] += 1
            if what == "sent":
                d["bytes_sent"] += nbytes
            elif nbytes:
                d["bytes_received"] += nbytes

    def add_many(self, kind: Kind, what: str, count: int, nbytes_each: int) -> None:
        """``count`` messages of ``nbytes_each`` bytes."""
        with self._lock:
            d = self._of[kind]
            d[what] += count
            d["bytes_sent" if what == "sent" else "bytes_received"] += count * nbytes_each

    def add_bytes(self, kind: Kind, what: str, nbytes: int) -> None:
        """``nbytes`` more bytes sent (``what`` "sent") or received, no message more."""
        with self._lock:
            self._of[kind]["bytes_sent" if what == "sent" else "bytes_received"] += nbytes

    def reject(self, kind: Kind, reason: str, nbytes: int) -> None:
        assert reason in REJECT_REASONS
        with self._lock:
            d = self._of[kind]
            d["rejected"] += 1
            d["bytes_received"] += nbytes
            d["rejected_by"][reason] = d["rejected_by"].get(reason, 0) + 1

    def snapshot(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return {k: {**v, "rejected_by": dict(v["rejected_by"])} for k, v in self.c.items()}


def merge(parts: list[dict[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Sum of several processes' snapshots."""
    out: dict[str, dict[str, Any]] = {}
    for snap in parts:
        for kind, d in snap.items():
            o = out.setdefault(kind, {**{f: 0 for f in Counters.FIELDS}, "rejected_by": {}})
            for f in Counters.FIELDS:
                o[f] += int(d.get(f, 0))
            for r, n in d.get("rejected_by", {}).items():
                o["rejected_by"][r] = o["rejected_by"].get(r, 0) + int(n)
    return out


def percentiles(values: list[float]) -> dict[str, float | None]:
    """p50, p99 and max of ``values`` [s] in ms (None when empty)."""
    if not values:
        return {"p50": None, "p99": None, "max": None}
    v = sorted(values)

    def at(p: float) -> float:
        return 1e3 * v[min(len(v) - 1, round(p * (len(v) - 1)))]

    return {"p50": at(0.5), "p99": at(0.99), "max": 1e3 * v[-1]}


def peak_rss_mib() -> float | None:
    """This process's peak resident memory [MiB] (Linux's ru_maxrss; None where there is
    none)."""
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except (ImportError, OSError):
        return None
