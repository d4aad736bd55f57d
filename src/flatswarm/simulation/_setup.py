"""One description of a closed-loop run, read by every driver: ``simulate``, ``fly`` and the rest.

A :class:`Setup` is a frozen value: the plant, the controller, the initial state, the reference,
the duration and period, and optionally named channels and the tracked coordinates. A Setup made
by a *factory* (:func:`load_setup`) also carries its :class:`SetupSource`, the factory's reference
and keyword arguments, so that another process (a vehicle, on another host) can rebuild the very
same Setup, and :meth:`Setup.digest` lets the two compare what they built.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, NonFiniteError, ShapeError
from .._types import Array, JointInput, JointState
from ..control import AbstractController, ReferenceValue
from ..model._network import Network

#: reference(t) -> (Z_ref (N, r, m), V_ref (N, m)), a pure jax function of the time t [s].
Reference = Callable[[Array], ReferenceValue]
#: A named channel: channel(X (N, r, m), U (N, m)) -> (N,) recorded after each step.
Channel = Callable[[JointState, JointInput], Array]
#: Largest number of steps one run may take (a guard against a duration or dt typed wrong).
MAX_STEPS = 10_000_000
#: Relative and absolute tolerance of a digest's float fingerprints: far above the last-bit
#: differences of one computation under other XLA settings, far below any parameter change.
DIGEST_RTOL = 1e-9
DIGEST_ATOL = 1e-12
#: Reference instants a digest samples, as fractions of t1.
DIGEST_TIMES = (0.0, 0.25, 0.5, 1.0)


def step_count(t1: float, dt: float) -> int:
    """t1/dt as an integer, or a :class:`FlatswarmError` naming the fields."""
    for name, v in (("t1", t1), ("dt", dt)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise FlatswarmError(f"{name} must be a positive finite number, got {v!r}")
    steps = round(t1 / dt)
    if steps < 1 or abs(steps * dt - t1) > 1e-9 * t1:
        raise FlatswarmError(
            f"dt = {dt:g} s must divide t1 = {t1:g} s into a whole number of steps "
            f"(t1/dt = {t1 / dt:.6g}); e_pos averages over t1"
        )
    if steps > MAX_STEPS:
        raise FlatswarmError(f"t1/dt = {steps} steps exceeds the limit of {MAX_STEPS}")
    return steps


def tracked_axes(tracked: Sequence[int] | None, m: int) -> tuple[int, ...] | None:
    """``tracked`` checked against y's m coordinates (None: all)."""
    if tracked is None:
        return None
    try:
        ax = tuple(tracked)
    except TypeError:
        ax = ()
    if (
        not ax
        or len(set(ax)) != len(ax)
        or not all(isinstance(a, (int, np.integer)) and not isinstance(a, bool) for a in ax)
        or not all(0 <= a < m for a in ax)
    ):
        raise FlatswarmError(
            f"tracked must be distinct coordinate indices of y in [0, {m}), got {tracked!r}"
        )
    return tuple(int(a) for a in ax)


def check_reference(reference: Reference, n: int, r: int, m: int) -> None:
    """Raise unless ``reference(t)`` is pure jax and returns (Z (n, r, m), V (n, m))."""
    try:
        shapes = jax.eval_shape(reference, jnp.asarray(0.0))
    except jax.errors.TracerArrayConversionError:
        raise ShapeError(
            "reference(t) must be a pure jax function of t (it converted a traced value to "
            "numpy; use jax.numpy)"
        ) from None
    got = jax.tree_util.tree_map(lambda a: tuple(a.shape), shapes)
    if (
        not isinstance(shapes, (tuple, list))
        or len(shapes) != 2
        or shapes[0].shape != (n, r, m)
        or shapes[1].shape != (n, m)
    ):
        raise ShapeError(
            f"reference(t) must return (Z_ref (N, r, m), V_ref (N, m)) = ({(n, r, m)}, {(n, m)}),"
            f" got {got}"
        )


@dataclass(frozen=True)
class SetupSource:
    """Where a Setup comes from: ``factory`` (``path/to/file.py:NAME`` or ``package.module:NAME``)
    called with ``kwargs`` (JSON values). Another process rebuilds the Setup from it."""

    factory: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"factory": self.factory, "kwargs": dict(self.kwargs)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SetupSource:
        return cls(str(d["factory"]), dict(d.get("kwargs", {})))

    def load(self) -> Setup:
        """The Setup this source describes (the factory called again)."""
        from ._factory import load_setup

        return load_setup(self.factory, **dict(self.kwargs))


@dataclass(frozen=True)
class Setup:
    """A closed-loop run: what :func:`~flatswarm.simulate` runs and :func:`~flatswarm.fly` flies.

    Attributes:
        plant: the true network (its coupling and per-subsystem parameters).
        controller: any :class:`~flatswarm.control.AbstractController`; ``fly`` needs a
            :class:`~flatswarm.FlatnessController` (its per-agent step is what a vehicle runs).
        x0: initial state (N, r, m).
        reference: ``reference(t) -> (Z_ref (N, r, m), V_ref (N, m))``, pure jax.
        t1: duration [s]; dt: RK4 step and control period [s] (dt must divide t1).
        channels: named per-agent signals ``fn(X, U) -> (N,)`` recorded with the run.
        tracked: the coordinates of y that the tracking error measures (None: all of them).
        source: the factory that made it (set by :func:`load_setup`), so that another process
            can rebuild it; None for a Setup built by hand (which ``simulate`` runs, but which
            no other process can fly).
        name: a label for results and logs.
    """

    plant: Network
    controller: AbstractController
    x0: Any
    reference: Reference
    t1: float = field(kw_only=True)
    dt: float = field(kw_only=True)
    channels: Mapping[str, Channel] | None = field(default=None, kw_only=True)
    tracked: tuple[int, ...] | None = field(default=None, kw_only=True)
    source: SetupSource | None = field(default=None, kw_only=True, compare=False)
    name: str = field(default="setup", kw_only=True, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, Network):
            raise ShapeError(f"Setup.plant must be a flatswarm Network, got {_kind(self.plant)}")
        if not isinstance(self.controller, AbstractController):
            raise ShapeError(
                "Setup.controller must be an AbstractController (e.g. FlatnessController), got "
                f"{_kind(self.controller)}"
            )
        step_count(self.t1, self.dt)
        N, r, m = self.plant.state_shape
        X0 = jnp.asarray(self.x0, dtype=jnp.float64)
        if X0.shape != (N, r, m):
            raise ShapeError(
                f"Setup.x0 must have shape (N, r, m) = {(N, r, m)}, got {tuple(X0.shape)}"
            )
        if not np.all(np.isfinite(np.asarray(X0))):
            raise NonFiniteError("Setup.x0 has non-finite values")
        object.__setattr__(self, "x0", X0)
        model = getattr(self.controller, "model", None)
        if isinstance(model, Network) and model.state_shape != self.plant.state_shape:
            raise ShapeError(
                f"the controller's model has state shape (N, r, m) = {model.state_shape}, but "
                f"the plant has {self.plant.state_shape}"
            )
        check_reference(self.reference, N, r, m)
        object.__setattr__(self, "tracked", tracked_axes(self.tracked, m))
        if self.channels is not None:
            object.__setattr__(self, "channels", dict(self.channels))
        if self.source is not None and not isinstance(self.source, SetupSource):
            raise FlatswarmError("Setup.source must be a SetupSource or None")

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def r(self) -> int:
        return self.plant.r

    @property
    def m(self) -> int:
        return self.plant.m

    @property
    def steps(self) -> int:
        return step_count(self.t1, self.dt)

    def with_(self, **changes: Any) -> Setup:
        return replace(self, **changes)

    def digest(self) -> dict[str, dict[str, Any]]:
        """What the run is made of, part by part: two processes that built the same Setup agree
        on every part (:func:`digest_mismatch`), and a part that differs names what differs.

        Parts: ``version`` (flatswarm's), ``shape`` (N, r, m, steps, dt), ``x0``, ``plant`` (its
        coupling's name and the per-subsystem parameters), ``controller`` (its type, its model's
        coupling and parameters, its gain), ``reference`` (sampled at ``DIGEST_TIMES`` of t1),
        ``source`` (the factory's keyword arguments, not its path, which differs by host).

        Each part is ``{"hash": ..., "numbers": [...]}``: a hash of everything exact (names,
        shapes, integers, strings) and, for each float array, a fingerprint (its norm and two
        fixed random projections) compared to ``DIGEST_RTOL``. Processes whose XLA differs in
        threads or vector width compute the same floats to the last bits, not beyond; a rounded
        hash would still split on a value that straddles a rounding boundary.
        """
        from .. import __version__

        ctl = self.controller
        model = getattr(ctl, "model", None)
        ts = [f * self.t1 for f in DIGEST_TIMES]
        refs = [self.reference(jnp.asarray(t)) for t in ts]
        parts: dict[str, Any] = {
            "version": __version__,
            "shape": [self.n, self.r, self.m, self.steps, repr(float(self.dt)), self.tracked],
            "x0": self.x0,
            "plant": [_coupling_name(self.plant), self.plant.params],
            "controller": [
                type(ctl).__name__,
                None if model is None else _coupling_name(model),
                None if model is None else model.params,
                getattr(ctl, "K", None),
                type(getattr(ctl, "meas", None)).__name__,
                _meas_numbers(getattr(ctl, "meas", None)),
            ],
            "reference": refs,
            "source": None if self.source is None else _jsonable(dict(self.source.kwargs)),
        }
        return {k: _fingerprint(v) for k, v in parts.items()}

    def describe(self) -> dict[str, Any]:
        """What a result's JSON says of its Setup: name, shape, source and digest."""
        return {
            "name": self.name,
            "n": self.n,
            "r": self.r,
            "m": self.m,
            "t1": float(self.t1),
            "dt": float(self.dt),
            "steps": self.steps,
            "source": None if self.source is None else self.source.to_dict(),
            "digest": self.digest(),
        }


def digest_mismatch(mine: Mapping[str, Any], theirs: Mapping[str, Any]) -> list[str]:
    """The parts on which two digests differ (in the order of ``theirs``): another hash, or a
    fingerprint number off by more than ``DIGEST_RTOL`` of its array's scale."""
    keys = list(theirs) + [k for k in mine if k not in theirs]
    return [k for k in keys if not _same(mine.get(k), theirs.get(k))]


def _same(a: Any, b: Any) -> bool:
    if not isinstance(a, Mapping) or not isinstance(b, Mapping):
        return False
    if a.get("hash") != b.get("hash"):
        return False
    x, y = a.get("numbers"), b.get("numbers")
    if not isinstance(x, list) or not isinstance(y, list) or len(x) != len(y):
        return False
    for (nx, *px), (ny, *py) in zip(x, y, strict=True):
        tol = DIGEST_RTOL * max(abs(nx), abs(ny)) + DIGEST_ATOL
        if abs(nx - ny) > tol or any(abs(p - q) > 2 * tol for p, q in zip(px, py, strict=True)):
            return False
    return True


def _kind(v: Any) -> str:
    return type(v).__name__


def _coupling_name(net: Network) -> str | None:
    return None if net.coupling is None else str(net.coupling.name)


def _meas_numbers(meas: Any) -> list[float]:
    out = []
    for name in ("bandwidth", "measured"):
        v = getattr(meas, name, None)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(float(v))
    return out


def _fingerprint(part: Any) -> dict[str, Any]:
    """A digest part: the hash of its exact content and each float array's fingerprint."""
    exact: list[Any] = []
    numbers: list[list[float]] = []
    leaves, treedef = jax.tree_util.tree_flatten(part, is_leaf=lambda v: v is None)
    for leaf in leaves:
        a = np.asarray(leaf) if leaf is not None else None
        if a is not None and a.dtype.kind in "fc" and a.size:
            v = a.real.astype(np.float64).reshape(-1)
            # fixed weights of unit rows: a projection moves by at most the norm's change
            W = np.random.default_rng(v.size).standard_normal((2, v.size))
            W /= np.linalg.norm(W, axis=1, keepdims=True)
            numbers.append([float(np.linalg.norm(v)), *(float(p) for p in W @ v)])
            exact.append(["f", list(a.shape)])
        elif a is not None and a.dtype.kind in "biu":
            exact.append(["i", list(a.shape), a.reshape(-1).tolist()])
        else:
            exact.append(leaf if isinstance(leaf, (str, int, bool, type(None))) else str(leaf))
    return {"hash": _hash([str(treedef), exact]), "numbers": numbers}


def _jsonable(v: Any) -> Any:
    return json.loads(json.dumps(v, sort_keys=True, default=str))


def _hash(v: Any) -> str:
    text = json.dumps(v, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
