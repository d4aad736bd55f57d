"""Robustness Monte Carlo (issue 9, §4): sensor noise, plant/model mismatch, lost messages.

Each (axis, measurement, controller) is one compiled call: the closed loop
(:func:`flatswarm.simulation._simulator.rollout`) vmapped over every (grid point, seed) pair,
then each run checked by :func:`~flatswarm.simulation._finish.finish`. The study is
compile-bound: a batch of 64 runs takes about a second, its compilation several. A run that left
the valid region or diverged is a *failure*: counted in its row, never dropped silently; the
quantiles of e_pos are over the runs that did not fail. Everything is a pure function of the base
seed: ``PRNGKey(seed)`` is folded with the axis and split per grid point, then per seed, and
every controller sees the same keys (common random numbers, so the controllers are compared on
the same draws).

With a :class:`~flatswarm.Setup` the study runs the Setup's own FlatnessController on its plant,
x0, reference, t1 and dt (see :func:`run_robustness`): noise on what its measurement measures,
lost messages around it, and a mismatched plant whose parameters (``Network.params``, data) are
drawn around the Setup's while the controller keeps its model.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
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
from ._scenario import ALL_PAIRS_MAX, Scenario
from ._setups import flatness_controller
from ._simulation import controller, initial_state, plant_network, reference

#: The controllers compared, in table order.
KINDS: tuple[str, ...] = ("nominal", "approximate", "exact")
#: σ [m, m/s, m/s²], the same on p, v and a: 0 (the clean sensor run), then half decades.
NOISE_GRID: tuple[float, ...] = (0.0, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
NOISE_GRID_QUICK: tuple[float, ...] = (0.0, 1e-4, 1e-3, 1e-2)
#: Relative half-width of the uniform mismatch draws: mass per vehicle, C_D and ρ per run.
MISMATCH_RANGE: dict[str, float] = {"mass": 0.10, "CD": 0.20, "rho": 0.20}
#: Which parameters each mismatch point perturbs ("none": the nominal plant, for reference).
MISMATCH_CASES: dict[str, tuple[bool, bool, bool]] = {
    "none": (False, False, False),
    "mass": (True, False, False),
    "CD": (False, True, False),
    "rho": (False, False, True),
    "all": (True, True, True),
}
MISMATCH_QUICK: tuple[str, ...] = ("none", "all")
#: Probability that one (z^j, v^j) message is lost.
LOSS_GRID: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3)
LOSS_GRID_QUICK: tuple[float, ...] = (0.0, 0.3)
#: Fewest seeds per point of the study (the issue's figure); tests may ask for fewer.
MIN_SEEDS = 64
#: The study's axes, in output order.
AXES: tuple[str, ...] = ("noise", "mismatch", "loss")
_VALUE_KEY = {"noise": "sigma", "mismatch": "mismatch", "loss": "loss"}
#: The measurements each axis runs under: noise needs measured p, v, a; the model measurement
#: rebuilds Z through the controller's own model, so with a mismatched plant it also mis-measures
#: (a = T/m_nominal − g), which the sensor does not: mismatch is shown under both.
MEASUREMENT_OF: dict[str, tuple[str, ...]] = {
    "noise": ("sensor",),
    "mismatch": ("model", "sensor"),
    "loss": ("model",),
}

Run = Callable[[Array, Array], dict[str, Array]]


def _keys(seed: int, axis: str, points: int, seeds: int) -> Array:
    """(points, seeds, 2) keys: the axis's key split per grid point, then per seed."""
    base = jax.random.fold_in(jax.random.PRNGKey(seed), AXES.index(axis))
    per_point = jax.random.split(base, points)
    return jnp.stack([jax.random.split(k, seeds) for k in per_point])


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
#: Relative half-width of the draws of a parameter named in no ``MISMATCH_RANGE`` entry (a
#: Setup whose parameters have none of those names gets every float leaf perturbed by it).
MISMATCH_OTHER = 0.10
#: The mismatch case that perturbs every float parameter leaf of such a Setup.
ALL_FLOAT = "all float parameters"
#: The measurement substituted for the noise axis when the Setup's measures no derivative
#: (model-based): every flat derivative measured (q = r), so it is the clean model-free reading
#: the noise corrupts; label of its rows.
SUBSTITUTED = "sensor"
#: Label of the rows run under the Setup's own measurement.
OWN = "setup"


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


def _param_name(path: tuple[Any, ...]) -> str | None:
    """The top-level name of a parameter leaf (a dict key or NamedTuple field), if any."""
    if not path:
        return None
    k = path[0]
    name = getattr(k, "key", getattr(k, "name", None))
    return name if isinstance(name, str) else None


def mismatch_plan(plant: Network) -> tuple[dict[str, tuple[bool, ...]], tuple[float, ...], str]:
    """The mismatch cases of a Setup's plant: {case: which parameter leaves it perturbs}, the
    relative half-width per leaf, and a sentence on what is perturbed.

    Leaves named as in ``MISMATCH_RANGE`` (a dict key or NamedTuple field ``mass``, ``CD``,
    ``rho``) get one case each and their range; with none of those names, one case perturbs
    every float leaf by ``MISMATCH_OTHER``. Non-float leaves (indices, flags) are left alone.
    """
    flat, _ = jax.tree_util.tree_flatten_with_path(plant.params)
    if not flat:
        raise FlatswarmError(
            "run_robustness: Setup.plant.params is empty: the mismatch axis has no parameter to "
            "perturb (leave 'mismatch' out of axes)"
        )
    names = [_param_name(path) for path, _ in flat]
    floats = [np.issubdtype(np.asarray(leaf).dtype, np.floating) for _, leaf in flat]
    for (path, leaf), name, ok in zip(flat, names, floats, strict=True):
        if name in MISMATCH_RANGE and not ok:
            raise FlatswarmError(
                f"run_robustness: Setup.plant.params{jax.tree_util.keystr(path)} must be a float "
                f"array to be perturbed, got dtype {np.asarray(leaf).dtype}"
            )
    named = [n for n in MISMATCH_RANGE if n in names]
    cases: dict[str, tuple[bool, ...]] = {"none": (False,) * len(flat)}
    if named:
        for n in named:
            cases[n] = tuple(x == n for x in names)
        if len(named) > 1:
            cases["all"] = tuple(x in named for x in names)
        ranges = tuple(MISMATCH_RANGE.get(x or "", 0.0) for x in names)
        what = ", ".join(f"{n} +-{100 * MISMATCH_RANGE[n]:g} %" for n in named)
        note = f"the plant's parameters {what} (per element, uniform); other leaves kept"
    else:
        if not any(floats):
            raise FlatswarmError(
                "run_robustness: Setup.plant.params has no float leaf: the mismatch axis has no "
                "parameter to perturb (leave 'mismatch' out of axes)"
            )
        cases[ALL_FLOAT] = tuple(floats)
        ranges = tuple(MISMATCH_OTHER if f else 0.0 for f in floats)
        note = (
            f"no parameter is named {', '.join(MISMATCH_RANGE)}: every float leaf of the "
            f"plant's parameters +-{100 * MISMATCH_OTHER:g} % (per element, uniform)"
        )
    return cases, ranges, note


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


def run_robustness(
    sc: Scenario | None = None,
    *,
    quick: bool = False,
    seeds: int = MIN_SEEDS,
    seed: int = 0,
    axes: Sequence[str] = AXES,
    controllers: Sequence[str] = KINDS,
    progress: Callable[[str], None] | None = None,
    sigmas: Sequence[float] | None = None,
    losses: Sequence[float] | None = None,
    setup: Setup | None = None,
) -> dict[str, Any]:
    """The robustness Monte Carlo of Nominal, Approximate and Exact on the crossing ``sc``, or of
    the FlatnessController of ``setup``.

    Axes: sensor noise (σ on ``NOISE_GRID``, the same on p, v, a, under the ``sensor``
    measurement; σ = 0 is the clean sensor run), mismatch (``MISMATCH_CASES``: the plant's mass
    per vehicle ±10 %, C_D ±20 %, ρ ±20 %, uniform, while the controller keeps the nominal
    values; under both measurements, see ``MEASUREMENT_OF``; the run starts on the true plant's
    hover), and message loss (``LOSS_GRID``, :class:`~flatswarm.control.LossyLinks`, the
    ``model`` measurement). Nominal sends no messages, so loss leaves it unchanged.

    Args:
        sc: the scenario (default ``Scenario()``: N = 4 crossing); its controller and
            measurement are overridden. All pairs only (N ≤ 256).
        quick: fewer grid points (``*_QUICK``), the same seeds per point.
        seeds: seeds per point (≥ 64 for a study; fewer only for tests).
        seed: the base seed; the result is a pure function of it (and of ``seeds``).
        axes, controllers: a subset of ``AXES`` and ``KINDS`` to run (default: all); the rows of
            one (axis, controller, measurement) do not depend on which others ran.
        progress: called with one line before the compilation and before each batch runs.
        sigmas, losses: the noise σ and loss grids instead of the defaults (σ ≥ 0; loss in
            [0, 1)).
        setup: a :class:`~flatswarm.Setup` instead of ``sc``; its controller (a
            FlatnessController) runs alone, rows labelled with the Setup's name. Noise: σ on
            every flat derivative its measurement measures (a model-based one is replaced by
            :func:`noise_controller`'s sensor, rows ``measurement="sensor"``); loss: around
            its controller; mismatch (:func:`mismatch_plan`): the plant's parameters drawn
            around the Setup's, the controller keeping its model, under the Setup's own
            measurement; a Setup that starts on its reference starts the perturbed plant on
            its Φ of it. Parameters the plant does not hold as data (the downwash's C_D and ρ
            live in its coupling) cannot be perturbed: ``settings["mismatch_note"]`` says
            what was. ``controllers`` must be left at its default.

    Returns:
        JSON-able ``{"settings", "noise", "mismatch", "loss"}``; rows ``{"controller",
        "measurement", "sigma" | "mismatch" | "loss", "e_pos_median", "e_pos_q1", "e_pos_q3",
        "failures", "seeds", "failure_example"}`` (quantiles over the runs that did not fail;
        None if all failed; ``failure_example``: the first failed run's error, or None).
    """
    if setup is not None:
        if sc is not None:
            raise FlatswarmError("run_robustness: pass either a Scenario (sc) or a Setup, not both")
        if tuple(controllers) != KINDS:
            raise FlatswarmError(
                "run_robustness 'controllers' picks the crossing's models; a Setup runs its own "
                "controller (leave 'controllers' out)"
            )
        _setup_controller(setup)
    sc = Scenario() if sc is None and setup is None else sc
    if setup is None and not isinstance(sc, Scenario):
        raise FlatswarmError(f"run_robustness: sc must be a Scenario, got {type(sc).__name__}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise FlatswarmError(f"run_robustness 'seeds' must be an integer >= 1, got {seeds!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise FlatswarmError(f"run_robustness 'seed' must be an integer in [0, 2^32), got {seed!r}")
    if sc is not None and (sc.reach() is not None or sc.vehicles > ALL_PAIRS_MAX):
        raise FlatswarmError(
            f"run_robustness sums the downwash over all pairs: it needs vehicles <= "
            f"{ALL_PAIRS_MAX} and plant_reach 'all'/'auto', got {sc.vehicles} vehicles"
        )
    for name, got, known in (("axes", axes, AXES), ("controllers", controllers, KINDS)):
        bad = [a for a in got if a not in known] if isinstance(got, (tuple, list)) else [got]
        if bad or not got:
            raise FlatswarmError(
                f"run_robustness '{name}' must be a non-empty list of {', '.join(known)}, "
                f"got {got!r}"
            )
    grids: dict[str, Sequence[Any]] = {
        "noise": NOISE_GRID_QUICK if quick else NOISE_GRID,
        "mismatch": MISMATCH_QUICK if quick else tuple(MISMATCH_CASES),
        "loss": LOSS_GRID_QUICK if quick else LOSS_GRID,
    }
    for name, axis, given, ok, allowed in (
        ("sigmas", "noise", sigmas, lambda v: 0.0 <= v < np.inf, ">= 0 and finite"),
        ("losses", "loss", losses, lambda v: 0.0 <= v < 1.0, "in [0, 1)"),
    ):
        if given is None:
            continue
        vals = [float(v) for v in given]
        bad = [v for v in vals if not ok(v)]
        if not vals or bad:
            raise FlatswarmError(
                f"run_robustness '{name}' must be a non-empty list of values {allowed}, got "
                f"{bad[0] if bad else vals!r}"
            )
        grids[axis] = tuple(vals)
    say = progress or (lambda line: None)
    t0 = time.perf_counter()
    batches: list[_Batch] = []
    extra: dict[str, Any] = {}
    if setup is not None:
        plant = setup.plant
        cases, ranges, note = mismatch_plan(plant) if "mismatch" in axes else ({}, (), "")
        names = tuple(cases)  # quick: the nominal plant and the case that perturbs the most
        if names:
            grids["mismatch"] = (names[0], names[-1]) if quick else names
        rederive = "mismatch" in axes and _on_reference(setup)
        for axis in (a for a in AXES if a in axes):
            batches += _setup_batches(axis, setup, grids[axis], seeds, seed, cases, ranges,
                                      rederive)  # fmt: skip
        extra = {
            "setup": setup.describe(), "vehicles": setup.n,
            "measurement_noise": batches[0].measurement if "noise" in axes else None,
            "mismatch_note": note or None,
            "mismatch_x0": None if "mismatch" not in axes else (
                "the perturbed plant's flat map of the reference at t = 0 (the Setup starts on "
                "its reference)" if rederive else "the Setup's x0 (it does not start on its "
                "reference)"),
        }  # fmt: skip
    else:
        assert sc is not None
        plant = plant_network(sc)  # the nominal plant: it does not depend on the controller
        x0 = initial_state(sc, plant)
        for axis in (a for a in AXES if a in axes):
            batches += _batches(axis, sc, plant, x0, grids[axis], seeds, seed, controllers)
    lower_s = time.perf_counter() - t0
    say(f"robustness: compiling {len(batches)} batches of {seeds} seeds per point")
    _compile_all(batches)
    compile_s = time.perf_counter() - t0 - lower_s
    out: dict[str, Any] = {axis: [] for axis in AXES}
    run_s: dict[str, float] = {}
    for b in batches:
        say(f"robustness: {b.name}: {len(b.values)} points x {seeds} seeds")
        t1 = time.perf_counter()
        e, failed = _evaluate(b.run(), plant, b)
        run_s[b.name] = time.perf_counter() - t1
        for p, v in enumerate(b.values):
            out[b.axis].append(_row(b.kind, b.measurement, _VALUE_KEY[b.axis], v, e[p], failed[p]))
    own = {b.axis: b.measurement for b in batches}
    settings = {
        **({"scenario": sc.to_dict()} if sc is not None else {}),
        **extra,
        "quick": quick,
        "seeds": seeds,
        "seed": seed,
        "controllers": [k for k in KINDS if k in controllers] if setup is None else [setup.name],
        "axes": [a for a in AXES if a in axes],
        "grids": {k: list(v) for k, v in grids.items() if k in axes},
        "measurement": {a: list(MEASUREMENT_OF[a]) if setup is None else [own[a]]
                        for a in AXES if a in axes},
        "noise_units": "the same sigma on p [m], v [m/s], a [m/s^2]" if setup is None else
        "the same sigma on every measured flat derivative, in its units",
        "mismatch_range": dict(MISMATCH_RANGE),
        "mismatch_draws": "uniform within +-range; mass per vehicle, CD and rho per run"
        if setup is None else "uniform within +-range, per element of each parameter leaf",
    }  # fmt: skip
    settings |= {
        "quantiles": "over the runs that did not fail (numpy linear percentiles)",
        "wall_s": time.perf_counter() - t0,
        "trace_s": lower_s,
        "compile_s": compile_s,
        "run_s": run_s,
    }
    return {"settings": settings, **out}


def _what(s: dict[str, Any]) -> str:
    """N and, for a Setup, its name."""
    if "scenario" in s:
        return f"N = {s['scenario']['vehicles']}"
    return f"{s['setup']['name']}, N = {s['setup']['n']}"


def _value_text(axis: str, v: Any) -> str:
    if axis == "noise":
        return f"{v:.0e}" if v else "0"
    if axis == "loss":
        return f"{100 * v:.0f} %"
    return str(v)


def _num(v: float | None) -> str:
    return "—" if v is None else f"{v:.3e}"


def format_robustness(result: dict[str, Any]) -> str:
    """The result's rows as plain-text tables, one per axis."""
    s = result["settings"]
    lines = [
        f"robustness Monte Carlo: {_what(s)}, {s['seeds']} seeds per point, "
        f"seed {s['seed']}{', quick' if s['quick'] else ''}, {s['wall_s']:.1f} s"
    ]
    for axis in AXES:
        if not result.get(axis):
            continue
        key = _VALUE_KEY[axis]
        lines.append("")
        lines.append(f"{axis}: e_pos [m], quantiles over the runs that did not fail")
        w = max([12, *(len(r["controller"]) for r in result[axis])])  # a Setup's name
        lines.append(
            f"  {'controller':<{w}} {'meas.':<7} {key:>9} {'median':>10} {'q1':>10} {'q3':>10} "
            f"{'failed':>9}"
        )
        for r in result[axis]:
            lines.append(
                f"  {r['controller']:<{w}} {r['measurement']:<7} {_value_text(axis, r[key]):>9} "
                f"{_num(r['e_pos_median']):>10} {_num(r['e_pos_q1']):>10} "
                f"{_num(r['e_pos_q3']):>10} {r['failures']:>4}/{r['seeds']:<4}"
            )
    return "\n".join(lines)


def _column(rows: list[dict[str, Any]], name: str) -> np.ndarray:
    return np.array([np.nan if r[name] is None else r[name] for r in rows], float)


def plot_robustness(result: dict[str, Any], out: Path) -> list[Path]:
    """One PNG per axis in ``out`` (one panel per measurement): the median e_pos of each
    controller with its IQR, as a band (or bars, for the mismatch cases).

    Noise is drawn against σ on log axes, σ = 0 as a dotted line (the clean run); the failures
    are written beside every point that had any.
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    colors = dict(zip(KINDS, ("tab:red", "tab:orange", "tab:blue"), strict=True))
    s = result["settings"]
    kinds = list(s.get("controllers", KINDS))
    for axis in AXES:
        if not result.get(axis):
            continue
        key = _VALUE_KEY[axis]
        meas = list(dict.fromkeys(r["measurement"] for r in result[axis]))
        fig = Figure(figsize=(6.4 * len(meas), 4.2))
        axs = fig.subplots(1, len(meas), squeeze=False)
        for ax, me in zip(axs[0], meas, strict=True):
            mine = [r for r in result[axis] if r["measurement"] == me]
            values = list(dict.fromkeys(r[key] for r in mine))
            for kind in kinds:
                rows = [r for r in mine if r["controller"] == kind]
                if not rows:
                    continue
                c = colors.get(kind, "tab:green")
                shift = kinds.index(kind) - (len(kinds) - 1) / 2
                med, lo, hi = (_column(rows, n) for n in ("e_pos_median", "e_pos_q1", "e_pos_q3"))
                if axis == "mismatch":
                    x = np.array([values.index(r[key]) for r in rows]) + 0.15 * shift
                    ax.errorbar(x, med, yerr=[med - lo, hi - med], fmt="o", color=c, capsize=3,
                                label=kind)  # fmt: skip
                else:
                    x = np.array([r[key] for r in rows], float)
                    on = x > 0 if axis == "noise" else np.ones(len(x), bool)
                    ax.plot(x[on], med[on], "o-", color=c, label=kind)
                    ax.fill_between(x[on], lo[on], hi[on], color=c, alpha=0.2)
                    if not on.all() and np.isfinite(med[~on][0]):
                        ax.axhline(med[~on][0], color=c, ls=":", lw=1)
                for xi, r, m in zip(x, rows, med, strict=True):
                    if r["failures"] and np.isfinite(m) and xi > (0 if axis == "noise" else -1):
                        ax.annotate(f"{r['failures']}/{r['seeds']} failed", (xi, m),
                                    xytext=(0, -14 - 9 * kinds.index(kind)), ha="center",
                                    textcoords="offset points", fontsize=7, color=c)  # fmt: skip
            if axis == "noise":
                ax.set_xscale("log")
                what = "p [m], v [m/s], a [m/s²]" if "scenario" in s else "each measured derivative"
                ax.set_xlabel(f"σ on {what} (dotted: σ = 0)")
            elif axis == "loss":
                ax.set_xlabel("message loss probability")
            else:
                ax.set_xticks(np.arange(len(values)), [str(v) for v in values])
                ax.set_xlabel("mismatched plant parameters")
            ax.set_yscale("log")
            ax.set_ylabel("e_pos [m] (median, IQR)")
            sep = " " if "scenario" in s else "\n"  # a Setup's name may be long
            ax.set_title(f"{axis}, {me} measurement:{sep}{_what(s)}, {s['seeds']} seeds per point")
            ax.legend()
        fig.tight_layout()
        p = out / f"robustness_{axis}.png"
        fig.savefig(p, dpi=110)
        paths.append(p)
    return paths
