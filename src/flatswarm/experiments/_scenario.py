"""The experiment's scenario (paper §6): typed, validated, readable from TOML.

Every field is checked on construction; a bad one raises :class:`FlatswarmError` naming it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

from .._errors import FlatswarmError

ControllerKind = Literal["exact", "approximate", "nominal"]
MeasurementKind = Literal["model", "sensor"]
CONTROLLERS: tuple[str, ...] = ("exact", "approximate", "nominal")
MEASUREMENTS: tuple[str, ...] = ("model", "sensor")


def _number(name: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FlatswarmError(f"scenario field '{name}' must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise FlatswarmError(f"scenario field '{name}' must be finite, got {v!r}")
    if positive and x <= 0:
        raise FlatswarmError(f"scenario field '{name}' must be > 0, got {v!r}")
    if nonneg and x < 0:
        raise FlatswarmError(f"scenario field '{name}' must be >= 0, got {v!r}")
    return x


@dataclass(frozen=True)
class Scenario:
    """Crossing formations of planar quadrotors under downwash.

    Attributes:
        vehicles: N ≥ 1. Vehicle i (0-based) flies at altitude ``spacing·(N − i)`` [m]; odd and even
            (1-based) indices form the two groups that cross at x = 0, t = duration/2.
        controller: "exact", "approximate" or "nominal" (Algorithm 1 with that coupling model).
        measurement: "model" (flat state rebuilt through the controller's own coupling model, the
            paper's reading) or "sensor" (true acceleration plus a Luenberger observer for jerk).
        cutoff: δ̄ = (δ̄x, δ̄y) [m] of the approximate model.
        speed: v [m/s]; duration: T [s]; dt: RK4 step τ and control period [s].
        rho: air density [kg/m³] (default 1.0, see README); torque: apply the drag torque τ_D.
        spacing: vertical spacing [m]; altitudes: explicit altitudes [m], one per vehicle.
        observer_bandwidth: double pole of the jerk observer [rad/s] (sensor measurement).
        lqr_q, lqr_r: flat-space LQR weights, Q = q·I, R = r·I.
    """

    vehicles: int = 4
    controller: ControllerKind = "exact"
    measurement: MeasurementKind = "model"
    cutoff: tuple[float, float] = (0.5, 2.5)
    speed: float = 1.0
    duration: float = 5.0
    dt: float = 0.01
    rho: float = 1.0
    torque: bool = False
    spacing: float = 1.0
    altitudes: tuple[float, ...] | None = None
    observer_bandwidth: float = 20.0
    lqr_q: float = 100.0
    lqr_r: float = 1.0

    def __post_init__(self) -> None:
        n = self.vehicles
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise FlatswarmError(f"scenario field 'vehicles' must be an integer >= 1, got {n!r}")
        if self.controller not in CONTROLLERS:
            raise FlatswarmError(
                f"scenario field 'controller' must be one of {', '.join(CONTROLLERS)}, "
                f"got {self.controller!r}"
            )
        if self.measurement not in MEASUREMENTS:
            raise FlatswarmError(
                f"scenario field 'measurement' must be one of {', '.join(MEASUREMENTS)}, "
                f"got {self.measurement!r}"
            )
        if not isinstance(self.cutoff, (tuple, list)) or len(self.cutoff) != 2:
            raise FlatswarmError(
                f"scenario field 'cutoff' must be two numbers, got {self.cutoff!r}"
            )
        cut = tuple(_number("cutoff", c, positive=True) for c in self.cutoff)
        object.__setattr__(self, "cutoff", cut)
        for name, kw in (
            ("speed", {"nonneg": True}),
            ("duration", {"positive": True}),
            ("dt", {"positive": True}),
            ("rho", {"nonneg": True}),
            ("spacing", {"nonneg": True}),
            ("observer_bandwidth", {"positive": True}),
            ("lqr_q", {"positive": True}),
            ("lqr_r", {"positive": True}),
        ):
            object.__setattr__(self, name, _number(name, getattr(self, name), **kw))
        if not isinstance(self.torque, bool):
            raise FlatswarmError(
                f"scenario field 'torque' must be true or false, got {self.torque!r}"
            )
        if self.dt > self.duration:
            raise FlatswarmError(f"scenario field 'dt' ({self.dt}) exceeds 'duration'")
        if self.altitudes is not None:
            if not isinstance(self.altitudes, (tuple, list)):
                raise FlatswarmError(
                    f"scenario field 'altitudes' must be a list of numbers, got {self.altitudes!r}"
                )
            alts = tuple(_number("altitudes", a) for a in self.altitudes)
            if len(alts) != n:
                raise FlatswarmError(
                    f"scenario field 'altitudes' needs {n} values (one per vehicle), "
                    f"got {len(alts)}"
                )
            object.__setattr__(self, "altitudes", alts)
        self._check_altitudes()

    def _check_altitudes(self) -> None:
        alts = self.altitude_list()
        field = "altitudes" if self.altitudes is not None else "spacing"
        for i in range(1, len(alts)):
            if alts[i] == alts[i - 1]:
                raise FlatswarmError(
                    f"scenario field '{field}': vehicles {i - 1} and {i} fly at the same altitude "
                    f"{alts[i]:g} m; downwash F_D is singular there (δy → 0)"
                )
            if alts[i] > alts[i - 1]:
                raise FlatswarmError(
                    f"scenario field '{field}': vehicle {i} is above vehicle {i - 1}; index order "
                    "must be the altitude order (highest first) for the lower-triangular coupling"
                )

    def altitude_list(self) -> list[float]:
        """Reference altitude of each vehicle [m]."""
        if self.altitudes is not None:
            return list(self.altitudes)
        n = self.vehicles
        return [self.spacing * (n - i) for i in range(n)]

    @property
    def steps(self) -> int:
        """⌊T/τ⌋ (with a tolerance for floating point)."""
        return math.floor(self.duration / self.dt + 1e-9)

    def with_(self, **changes: Any) -> Scenario:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON."""
        d = asdict(self)
        d["cutoff"] = list(self.cutoff)
        if self.altitudes is not None:
            d["altitudes"] = list(self.altitudes)
        return d

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> Scenario:
        """Read a scenario file; its keys are the field names. Unknown keys are errors."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise FlatswarmError(f"scenario file '{p}' does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise FlatswarmError(f"scenario file '{p}' cannot be read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise FlatswarmError(f"scenario file '{p}' is not valid TOML: {exc}") from None
        table = data.get("scenario", {})
        if not isinstance(table, dict):
            raise FlatswarmError(f"scenario file '{p}': 'scenario' must be a table, got {table!r}")
        data = {**table, **{k: v for k, v in data.items() if k != "scenario"}}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise FlatswarmError(
                f"scenario file '{p}': unknown field(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        for key in ("cutoff", "altitudes"):
            if key in data and isinstance(data[key], list):
                data[key] = tuple(data[key])
        data.update(overrides)
        return cls(**data)
