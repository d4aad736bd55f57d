"""Vehicle parameters kept as data: the checks, the TOML loader and the per-vehicle table shared
by the planar and the 3D quadrotor."""

from __future__ import annotations

import tomllib
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import jax
import numpy as np

from .._errors import FlatswarmError

P = TypeVar("P")


def check_fields(params: Any) -> None:
    """Every field of a frozen parameter dataclass a finite positive float (ρ ≥ 0: ρ = 0 switches
    downwash off), set in place. A concrete jax scalar is checked like a float; a traced one (a
    vmapped study) is taken unchecked, since its values exist only inside the trace."""
    for f in fields(params):
        v = getattr(params, f.name)
        if isinstance(v, jax.core.Tracer):
            continue
        if isinstance(v, jax.Array) and v.shape == ():
            v = float(v)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise FlatswarmError(f"parameter {f.name} must be a number, got {v!r}")
        v = float(v)
        if not (v == v and abs(v) != float("inf")):
            raise FlatswarmError(f"parameter {f.name} must be finite, got {v}")
        if v < 0 or (v == 0 and f.name != "rho"):
            raise FlatswarmError(f"parameter {f.name} must be positive, got {v}")
        object.__setattr__(params, f.name, v)


def load_params(
    cls: type[P], packaged: str, path: str | Path | None, overrides: dict[str, Any], what: str
) -> P:
    """``cls`` from the ``[vehicle]`` and ``[downwash]`` tables of a TOML file (default: the
    packaged ``data/<packaged>``), then ``overrides``; an unknown key is named."""
    if path is None:
        text = resources.files("flatswarm.systems").joinpath(f"data/{packaged}").read_text()
    else:
        text = Path(path).read_text()
    data = tomllib.loads(text)
    flat = {**data.get("vehicle", {}), **data.get("downwash", {})}
    flat.update(overrides)
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(flat) - known)
    if unknown:
        raise FlatswarmError(f"unknown {what} parameter(s): {', '.join(unknown)}")
    return cls(**flat)


def per_vehicle_table(
    params: Any, names: tuple[str, ...], n: int | None, per_vehicle: dict[str, Any]
) -> dict[str, Any]:
    """``{name: value}`` for ``Network(params=...)``: the shared default of each name, or the
    (n,) array given for it (checked positive and finite, the vehicle named)."""
    unknown = sorted(set(per_vehicle) - set(names))
    if unknown:
        raise FlatswarmError(
            f"unknown per-vehicle parameter(s): {', '.join(unknown)}; known: {', '.join(names)}"
        )
    out: dict[str, Any] = {}
    for name in names:
        if name in per_vehicle:
            arr = np.asarray(per_vehicle[name], dtype=np.float64)
            if n is not None and arr.shape != (n,):
                raise FlatswarmError(
                    f"per-vehicle parameter {name} must have shape ({n},), got {arr.shape}"
                )
            ok = np.isfinite(arr) & (arr > 0)
            if not np.all(ok):
                bad = int(np.flatnonzero(~ok.reshape(-1))[0])
                raise FlatswarmError(
                    f"per-vehicle parameter {name} must be positive and finite (vehicle {bad})"
                )
            out[name] = arr
        else:
            v = float(getattr(params, name))
            out[name] = np.float64(v) if n is None else np.full((n,), v)
    return out
