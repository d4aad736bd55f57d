"""Trajectories as an MCAP log, readable in Foxglove (``simulate --out``, ``fly --out``).

Topics, one message per recorded step, JSON-encoded with JSON schemas (Foxglove reads both):

* ``/poses``: ``foxglove.PosesInFrame``, one pose per vehicle: its flat output as a position
  (m = 1: (y, 0, 0); m = 2: (y₁, y₂, 0); m ≥ 3: the first three), orientation identity;
* ``/references``: the same for the references;
* ``/state``: the arrays by vehicle: ``outputs``, ``references``, ``inputs``, ``errors`` and
  each recorded channel (e.g. the downwash), for Foxglove's plots (``/state.errors[3]``).

The ``mcap`` package writes it (pure Python, the format's reference reader and writer): a log
needs no Foxglove SDK, and the tests read it back with the same package.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

#: Largest log, in vehicle-steps, that ``--out`` writes (JSON of about 0.3 kB per vehicle-step).
MAX_LOG_VEHICLE_STEPS = 2_000_000

_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyz"},
}
_POSES_SCHEMA = {
    "title": "foxglove.PosesInFrame",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "poses": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "position": _VEC3,
                    "orientation": {
                        "type": "object",
                        "properties": {k: {"type": "number"} for k in "xyzw"},
                    },
                },
            },
        },
    },
}
_STATE_SCHEMA = {
    "title": "flatswarm.State",
    "type": "object",
    "properties": {"t": {"type": "number"}},
    "additionalProperties": {"type": "array"},
}


def positions(Y: np.ndarray) -> np.ndarray:
    """(..., m) flat outputs as (..., 3) positions: padded with zeros, or their first three."""
    Y = np.asarray(Y, float)
    m = Y.shape[-1]
    if m >= 3:
        return Y[..., :3]
    return np.concatenate([Y, np.zeros((*Y.shape[:-1], 3 - m))], axis=-1)


def _finite_list(v: np.ndarray) -> Any:
    """``v.tolist()`` with null for a non-finite value (a dead vehicle's), as JSON allows."""
    if np.isfinite(v).all():
        return v.tolist()
    return [_finite_list(x) if np.ndim(x) else (float(x) if np.isfinite(x) else None) for x in v]


def _poses(t: float, P: np.ndarray, frame: str) -> bytes:
    sec = int(np.floor(t))
    msg = {
        "timestamp": {"sec": sec, "nsec": round((t - sec) * 1e9)},
        "frame_id": frame,
        "poses": [
            {
                "position": dict(zip("xyz", _finite_list(p), strict=True)),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            }
            for p in P
        ],
    }
    return json.dumps(msg).encode()


def write_mcap(
    path: str | Path,
    t: np.ndarray,
    outputs: np.ndarray,
    *,
    references: np.ndarray | None = None,
    inputs: np.ndarray | None = None,
    errors: np.ndarray | None = None,
    channels: dict[str, np.ndarray] | None = None,
    frame: str = "world",
) -> Path:
    """Write a run's series (t (K,), outputs (K, N, m), the rest (K, N, ...)) as an MCAP log."""
    from mcap.writer import Writer

    t = np.asarray(t, float)
    Y = np.asarray(outputs, float)
    if Y.ndim != 3 or Y.shape[0] != t.shape[0]:
        raise ValueError(f"outputs must be (K, N, m) with K = {t.shape[0]}, got {Y.shape}")
    arrays: dict[str, np.ndarray] = {"outputs": Y}
    for name, v in (("references", references), ("inputs", inputs), ("errors", errors)):
        if v is not None:
            arrays[name] = np.asarray(v, float)
    for name, v in (channels or {}).items():
        arrays[name] = np.asarray(v, float)
    out = Path(path)
    with out.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="flatswarm")
        poses = w.register_schema(
            name="foxglove.PosesInFrame", encoding="jsonschema",
            data=json.dumps(_POSES_SCHEMA).encode(),
        )  # fmt: skip
        state = w.register_schema(
            name="flatswarm.State", encoding="jsonschema", data=json.dumps(_STATE_SCHEMA).encode()
        )
        ids = {"/poses": w.register_channel("/poses", "json", poses)}
        if references is not None:
            ids["/references"] = w.register_channel("/references", "json", poses)
        ids["/state"] = w.register_channel("/state", "json", state)
        P = positions(Y)
        R = None if references is None else positions(arrays["references"])
        for k, tk in enumerate(t):
            ns = round(float(tk) * 1e9)
            w.add_message(ids["/poses"], log_time=ns, publish_time=ns, data=_poses(tk, P[k], frame))
            if R is not None:
                w.add_message(
                    ids["/references"], log_time=ns, publish_time=ns, data=_poses(tk, R[k], frame)
                )
            row: dict[str, Any] = {"t": float(tk)}
            row.update({name: _finite_list(v[k]) for name, v in arrays.items()})
            w.add_message(
                ids["/state"], log_time=ns, publish_time=ns, data=json.dumps(row).encode()
            )
        w.finish()
    return out


def read_mcap(path: str | Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Every message of a log written by :func:`write_mcap`: ``{topic: [(log_time_ns, msg)]}``."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with Path(path).open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(
                (int(message.log_time), json.loads(message.data))
            )
    return out
