"""The robustness study's batches: each (axis, measurement, controller) one compiled call.

The closed loop (:func:`flatswarm.simulation._simulator.rollout`) is vmapped over every
(grid point, seed) pair and lowered; the batches are compiled, run, and each run checked by
:func:`~flatswarm.simulation._finish.finish` (a failure is counted in its row, never dropped).
On the crossing a batch runs one of its controllers; on a Setup, the Setup's own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ..control import AccelerometerObserver, FlatnessController, LossyLinks, NoisySensor
from ..model._network import Network
from ..simulation._setup import Reference, Setup
from ..simulation._simulator import Record, finish, rollout
from ..systems import downwash_coupling, load_quadrotor_params, planar_quadrotor, vehicle_params
from ._robust_axes import (
    KINDS,
    MEASUREMENT_OF,
    MISMATCH_CASES,
    MISMATCH_RANGE,
    OWN,
    SUBSTITUTED,
    _keys,
)
from ._scenario import Scenario
from ._setups import flatness_controller
from ._simulation import controller, initial_state, reference

Run = Callable[[Array, Array], dict[str, Array]]


@dataclass
class _Batch:
    """One (axis, measurement, controller): its loop lowered over every (point, seed) pair."""

    axis: str
    measurement: str
    kind: str
    values: Sequence[Any]
    ref: Reference
    dt: float
    tracked: tuple[int, ...] | None
    base: FlatnessController
    args: tuple[Array, Array]
    lowered: Any
    compiled: Any = None

    @property
    def name(self) -> str:
        return f"{self.axis}, {self.kind}, {self.measurement} measurement"

    def run(self) -> dict[str, np.ndarray]:
        """The series of every run, as (points, seeds, ...)."""
        P = len(self.values)
        raw = self.compiled(*self.args)
        return {k: np.asarray(v).reshape(P, -1, *np.shape(v)[1:]) for k, v in raw.items()}


def _lower(run: Run, values: Array, keys: Array) -> tuple[tuple[Array, Array], Any]:
    """``run`` vmapped over every (point, seed) pair, lowered for one compiled call."""
    P, S = keys.shape[:2]
    args = (jnp.repeat(values, S, axis=0), keys.reshape(P * S, *keys.shape[2:]))
    return args, jax.jit(jax.vmap(run)).lower(*args)


def _compile_all(batches: list[_Batch]) -> None:
    """Compile the batches one after the other (on this 2-core machine, compiling them on
    parallel threads was measured no faster)."""
    for b in batches:
        b.compiled = b.lowered.compile()


def _evaluate(
    raw: dict[str, np.ndarray], plant: Network, b: _Batch
) -> tuple[np.ndarray, list[list[str]]]:
    """(P, S) e_pos (NaN where a run failed) and, per point, the failures' messages."""
    ctrl, ref = b.base, b.ref
    P, S = raw["messages"].shape[:2]
    e = np.full((P, S), np.nan)
    failed: list[list[str]] = [[] for _ in range(P)]
    for p in range(P):
        for s in range(S):
            series = {k: v[p, s] for k, v in raw.items()}
            try:
                res = finish(plant, ctrl, ref, series, b.dt, [], tracked=b.tracked)
            except FlatswarmError as exc:
                failed[p].append(f"{type(exc).__name__}: {exc}")
                continue
            val = res.e_pos
            if np.isfinite(val):
                e[p, s] = val
            else:
                failed[p].append("NonFiniteError: e_pos is not finite")
    return e, failed


def _row(
    kind: str, measurement: str, key: str, value: Any, e: np.ndarray, failed: list[str]
) -> dict[str, Any]:
    ok = e[np.isfinite(e)]
    q1, med, q3 = (float(v) for v in np.percentile(ok, [25, 50, 75])) if ok.size else (None,) * 3
    return {
        "controller": kind, "measurement": measurement, key: value, "e_pos_median": med,
        "e_pos_q1": q1, "e_pos_q3": q3, "failures": len(failed), "seeds": int(e.size),
        "failure_example": failed[0] if failed else None,
    }  # fmt: skip


def _mismatched_plant(sc: Scenario, on: Array, key: Array) -> Network:
    """The plant with its mass (per vehicle), C_D and ρ drawn uniformly within
    ``MISMATCH_RANGE`` where ``on`` says so; traced, for a vmapped study."""
    p0 = load_quadrotor_params(rho=sc.rho)
    km, kc, kr = jax.random.split(key, 3)
    n = sc.vehicles

    def factor(k: Array, shape: tuple[int, ...], name: str, flag: Array) -> Array:
        d = jax.random.uniform(k, shape, jnp.float64, -1.0, 1.0)
        return 1.0 + jnp.where(flag, MISMATCH_RANGE[name] * d, 0.0)

    mass = p0.mass * factor(km, (n,), "mass", on[0])
    CD = p0.CD * factor(kc, (), "CD", on[1])
    rho = p0.rho * factor(kr, (), "rho", on[2])
    # Traced C_D and ρ enter the downwash through C3 only (QuadrotorParams takes them unchecked).
    pp = replace(p0, CD=cast(float, CD), rho=cast(float, rho))
    cpl = downwash_coupling(pp, mode="exact", torque=sc.torque)
    params = {**vehicle_params(p0, n), "mass": mass}
    return Network(planar_quadrotor(p0), n=n, coupling=cpl, params=params, validate=False)


def _runner(axis: str, sc: Scenario, plant: Network, x0: Array, base: FlatnessController) -> Run:
    """One run of ``axis`` as a pure function of (grid value, key), reductions only."""
    steps, dt, ref, rec = sc.steps, sc.dt, reference(sc), Record(series=False)

    def noise(s: Array, k: Array) -> dict[str, Array]:
        noisy = replace(base, measurement=NoisySensor(base.meas, (s, s, s), k))
        return rollout(plant, noisy, x0, ref, steps=steps, dt=dt, record=rec)

    def loss(q: Array, k: Array) -> dict[str, Array]:
        return rollout(plant, LossyLinks(base, q, k), x0, ref, steps=steps, dt=dt, record=rec)

    def mismatch(on: Array, k: Array) -> dict[str, Array]:
        true = _mismatched_plant(sc, on, k)
        return rollout(true, base, initial_state(sc, true), ref, steps=steps, dt=dt, record=rec)

    return {"noise": noise, "loss": loss, "mismatch": mismatch}[axis]


def _batches(
    axis: str,
    sc: Scenario,
    plant: Network,
    x0: Array,
    values: Sequence[Any],
    seeds: int,
    seed: int,
    kinds: Sequence[str],
) -> list[_Batch]:
    """Every (measurement, controller) of one axis, lowered (one compiled call each)."""
    keys = _keys(seed, axis, len(values), seeds)
    if axis == "mismatch":
        vals = jnp.asarray([MISMATCH_CASES[v] for v in values], bool)
    else:
        vals = jnp.asarray(values, jnp.float64)
    out = []
    for measurement in MEASUREMENT_OF[axis]:
        for kind in (k for k in KINDS if k in kinds):
            sk = sc.with_(controller=kind, measurement=measurement)
            base = controller(sk)
            args, lowered = _lower(_runner(axis, sk, plant, x0, base), vals, keys)
            out.append(_Batch(axis, measurement, kind, values, reference(sk), sk.dt, None, base,
                              args, lowered))  # fmt: skip
    return out


# -- a Setup ---------------------------------------------------------------------------------


def _setup_controller(setup: Any) -> FlatnessController:
    return flatness_controller(  # type: ignore[no-any-return]
        setup, "run_robustness", "the study wraps it in NoisySensor and LossyLinks"
    )


def noise_controller(setup: Setup) -> tuple[FlatnessController, str]:
    """The controller the noise axis corrupts, and its rows' measurement label: the Setup's own
    if its measurement measures flat derivatives (noise on each of them), else the Setup's with
    ``AccelerometerObserver(measured=r)`` (σ = 0 is then that sensor's clean run, not the
    model-based one)."""
    ctl = _setup_controller(setup)
    if ctl.meas.truth_orders(setup.r) >= 1:
        return ctl, OWN
    # measured = r leaves the observer nothing to estimate; the bandwidth only has to pass
    # the explicit-Euler check (ω·dt <= 1).
    sensor = AccelerometerObserver(bandwidth=min(20.0, 1.0 / setup.dt), measured=setup.r)
    return replace(ctl, measurement=sensor), SUBSTITUTED


def _on_reference(setup: Setup) -> bool:
    """Whether the Setup starts on its reference (x0 = Φ of the plant at Z_ref(0)): then a
    mismatched plant starts on *its* Φ of it, as the crossing starts on the true hover."""
    Z0, V0 = setup.reference(jnp.asarray(0.0))
    X, _ = setup.plant.pure_flat_to_state(Z0, V0)
    x0 = np.asarray(setup.x0)
    return bool(np.allclose(np.asarray(X), x0, rtol=1e-9, atol=1e-12))


def _setup_runner(
    axis: str, setup: Setup, base: FlatnessController, ranges: tuple[float, ...], rederive: bool
) -> Run:
    """One run of ``axis`` on the Setup as a pure function of (grid value, key)."""
    plant, x0, ref, rec = setup.plant, setup.x0, setup.reference, Record(series=False)
    kw: dict[str, Any] = {"steps": setup.steps, "dt": setup.dt, "record": rec,
                          "tracked": setup.tracked}  # fmt: skip
    q = base.meas.truth_orders(setup.r)

    def noise(s: Array, k: Array) -> dict[str, Array]:
        noisy = replace(base, measurement=NoisySensor(base.meas, (s,) * q, k))
        return rollout(plant, noisy, x0, ref, **kw)

    def loss(p: Array, k: Array) -> dict[str, Array]:
        return rollout(plant, LossyLinks(base, p, k), x0, ref, **kw)

    def mismatch(on: Array, k: Array) -> dict[str, Array]:
        leaves, tree = jax.tree_util.tree_flatten(plant.params)
        ks = jax.random.split(k, len(leaves))
        new = [
            leaf
            if w == 0.0
            else leaf
            * (1.0 + jnp.where(on[i], w * jax.random.uniform(ks[i], jnp.shape(leaf),
                                                             jnp.float64, -1.0, 1.0), 0.0))
            for i, (leaf, w) in enumerate(zip(leaves, ranges, strict=True))
        ]  # fmt: skip
        true = replace(plant, params=jax.tree_util.tree_unflatten(tree, new), validate=False)
        start = x0
        if rederive:  # the unperturbed case keeps the Setup's x0 bit for bit
            Z0, V0 = ref(jnp.asarray(0.0))
            start = jnp.where(jnp.any(on), true.pure_flat_to_state(Z0, V0)[0], x0)
        return rollout(true, base, start, ref, **kw)

    return {"noise": noise, "loss": loss, "mismatch": mismatch}[axis]


def _setup_batches(
    axis: str, setup: Setup, values: Sequence[Any], seeds: int, seed: int,
    cases: dict[str, tuple[bool, ...]], ranges: tuple[float, ...], rederive: bool,
) -> list[_Batch]:  # fmt: skip
    """The one batch of an axis on a Setup (its own controller, one measurement)."""
    keys = _keys(seed, axis, len(values), seeds)
    if axis == "mismatch":
        vals = jnp.asarray([cases[v] for v in values], bool)
    else:
        vals = jnp.asarray(values, jnp.float64)
    base, meas = noise_controller(setup) if axis == "noise" else (_setup_controller(setup), OWN)
    run = _setup_runner(axis, setup, base, ranges, rederive)
    args, lowered = _lower(run, vals, keys)
    return [_Batch(axis, meas, setup.name, values, setup.reference, setup.dt, setup.tracked,
                   base, args, lowered)]  # fmt: skip
