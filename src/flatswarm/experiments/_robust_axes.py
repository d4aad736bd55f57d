"""The robustness study's axes: their grids, the measurements they run under, their keys, and
the mismatch cases of a Setup's plant.

Everything the study draws is a pure function of the base seed (:func:`_keys`): ``PRNGKey(seed)``
folded with the axis, split per grid point, then per seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ..model._network import Network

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


def _keys(seed: int, axis: str, points: int, seeds: int) -> Array:
    """(points, seeds, 2) keys: the axis's key split per grid point, then per seed."""
    base = jax.random.fold_in(jax.random.PRNGKey(seed), AXES.index(axis))
    per_point = jax.random.split(base, points)
    return jnp.stack([jax.random.split(k, seeds) for k in per_point])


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


def _grids(
    quick: bool, sigmas: Sequence[float] | None, losses: Sequence[float] | None
) -> dict[str, Sequence[Any]]:
    """Each axis's grid: the default (``*_QUICK`` with ``quick``), or the σ and loss values given
    (checked: σ >= 0 and finite, loss in [0, 1))."""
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
    return grids
