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

The axes and their grids are ``_robust_axes``, the batches ``_robust_batches``, the tables and
figures ``_robust_report`` (their names re-exported here).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from .._errors import FlatswarmError
from ..simulation._setup import Setup
from ._robust_axes import (  # noqa: F401 (re-exported)
    _VALUE_KEY,
    ALL_FLOAT,
    AXES,
    KINDS,
    LOSS_GRID,
    LOSS_GRID_QUICK,
    MEASUREMENT_OF,
    MIN_SEEDS,
    MISMATCH_CASES,
    MISMATCH_OTHER,
    MISMATCH_QUICK,
    MISMATCH_RANGE,
    NOISE_GRID,
    NOISE_GRID_QUICK,
    OWN,
    SUBSTITUTED,
    _grids,
    _keys,
    mismatch_plan,
)
from ._robust_batches import (  # noqa: F401 (re-exported)
    Run,
    _Batch,
    _batches,
    _compile_all,
    _evaluate,
    _on_reference,
    _row,
    _setup_batches,
    _setup_controller,
    noise_controller,
)
from ._robust_report import format_robustness, plot_robustness  # noqa: F401 (re-exported)
from ._scenario import ALL_PAIRS_MAX, Scenario
from ._simulation import initial_state, plant_network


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
    grids = _grids(quick, sigmas, losses)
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
