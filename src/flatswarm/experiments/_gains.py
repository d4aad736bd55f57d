"""The gain trade-off (issue 9, §3): how much of Exact's lead over Nominal is the gains?

The flat LQR weight q (Q = q·I, R = r·I) is swept for Nominal, Approximate and Exact on the same
scenario. The gains are computed on the host by :func:`~flatswarm.control.flat_lqr_gain` (where
their stability is checked), stacked, and the closed loop is vmapped over the stack: one compiled
call per controller, however many q. Each run is then checked by
:func:`flatswarm.simulation._finish.finish` exactly as :func:`simulate` checks it, so a run that
left the region or diverged is reported as failed, with the message, never dropped.

Control effort is ∫‖u‖² dt over the run, summed over vehicles: Σ_i Σ_k ‖u^i_k‖² τ, with u the
plant's input (T̈ [N/s²], τ [N m]) held over each step. The two components have different units;
the sum is the raw quantity the issue asks for (T̈ dominates it by orders of magnitude), and the
peaks of |T̈| and |τ| are reported apart.

With a :class:`~flatswarm.Setup` (e.g. a user's factory) the study sweeps q on the Setup's own
:class:`~flatswarm.FlatnessController` (its model and measurement kept, only its gain rebuilt) on
the Setup's plant, x0, reference, t1 and dt; u is then whatever the plant's input is, so the peaks
are reported per input component (``peak_u``). The NMPC rows stay with the planar crossing.

The findings, the table and the figure are the report's (``_gain_report``, re-exported here).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, NonFiniteError, SingularityError
from .._types import Array
from ..control import FlatnessController, LQRWeights, flat_lqr_gain
from ..model._network import Network
from ..simulation._setup import Setup
from ..simulation._simulator import Record, Reference, finish, rollout
from ._gain_report import (  # noqa: F401 (re-exported)
    GAIN_CONTROLLERS,
    PAPER_Q,
    _at,
    _curve,
    _match,
    format_gains,
    gain_findings,
    plot_gains,
)
from ._scenario import Scenario
from ._setups import flatness_controller
from ._simulation import controller, initial_state, plant_network, reference, size_capacities


def default_q_values(quick: bool = False) -> list[float]:
    """10^0..10^5: every half decade (11 points), or every decade with ``quick`` (6 points)."""
    per = 1 if quick else 2
    return [10.0 ** (e / per) for e in range(5 * per + 1)]


def _q_grid(q_values: Sequence[float] | None, quick: bool) -> list[float]:
    qs = default_q_values(quick) if q_values is None else list(q_values)
    for q in qs:
        if isinstance(q, bool) or not isinstance(q, (int, float, np.floating, np.integer)):
            raise FlatswarmError(f"q must be a number, got {q!r}")
        if not math.isfinite(q) or q <= 0:
            raise FlatswarmError(f"q must be a positive finite number, got {q!r}")
    return sorted({float(q) for q in qs} | {PAPER_Q})


def _point(U: np.ndarray, dt: float, planar: bool = True) -> dict[str, Any]:
    """Peaks and effort of one run's inputs U (K, N, m): the planar quadrotor's peaks by name
    (T̈, τ), any other plant's per input component (``peak_u``)."""
    per_vehicle = np.sum(U**2, axis=(0, 2)) * dt
    peaks = np.max(np.abs(U), axis=(0, 1))
    named = (
        {"peak_Tddot": float(peaks[0]), "peak_tau": float(peaks[1])}
        if planar
        else {"peak_u": [float(v) for v in peaks]}
    )
    return {**named, "effort": float(np.sum(per_vehicle)),
            "effort_per_vehicle": [float(v) for v in per_vehicle]}  # fmt: skip


def _evaluate(
    plant: Network, ctrl: FlatnessController, ref: Reference, series: dict[str, np.ndarray],
    dt: float, kind: str, q: float, tracked: tuple[int, ...] | None = None, planar: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """One row: the run checked as :func:`simulate` checks it; a failed check is reported in
    ``failed`` (its message) with every measure None, since they mean nothing past it."""
    row: dict[str, Any] = {"controller": kind, "q": q}
    try:
        res = finish(plant, ctrl, ref, series, dt, [], comm=False, tracked=tracked)
    except (SingularityError, NonFiniteError) as exc:
        peaks = ("peak_Tddot", "peak_tau") if planar else ("peak_u",)
        keys = ("e_pos", "e_max", *peaks, "effort", "effort_per_vehicle")
        return {**row, **{k: None for k in keys}, "failed": str(exc)}
    return {**row, "e_pos": res.e_pos, "e_max": res.e_max, **_point(series["U"], dt, planar),
            "failed": None}  # fmt: skip


def run_gains(
    sc: Scenario | None = None,
    q_values: Sequence[float] | None = None,
    *,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
    nmpc: bool | None = None,
    setup: Setup | None = None,
) -> dict[str, Any]:
    """Sweep the flat LQR weight q for Nominal, Approximate and Exact on ``sc``, or for the
    FlatnessController of ``setup``.

    Args:
        sc: the scenario (default: the paper's N = 4 crossing, model-based measurement); its
            ``controller`` and ``lqr_q`` are overridden, its ``lqr_r`` is R's weight.
        q_values: the weights q (default :func:`default_q_values`); ``PAPER_Q`` is always added.
        quick: the coarser default grid (ignored when ``q_values`` is given).
        progress: called with one line per stage.
        nmpc: also sweep the nominal-model NMPC's position weight (``NMPC_W_POS``, rows in
            ``nmpc_rows``); default: unless ``quick``. Planar crossing only.
        setup: a :class:`~flatswarm.Setup` instead of ``sc`` (see :func:`_setup_sweep`): one
            curve, labelled with the Setup's name; no NMPC rows (``settings["nmpc"]`` says why).

    Returns:
        A JSON-able dict: ``settings``, ``rows`` (one per controller and q: e_pos, e_max [m],
        peak_Tddot [N/s²], peak_tau [N m], effort and effort_per_vehicle, ``failed``: None or
        the check's message), ``findings`` (:func:`gain_findings`) and ``timing`` [s].

    Raises:
        FlatswarmError: a bad q, or no stabilizing gain for it. A neighbour-list overflow
            (:class:`~flatswarm.CapacityError`, only above ``ALL_PAIRS_MAX`` vehicles) is raised
            too: it invalidates a run rather than describing the controller.
    """
    if setup is not None:
        if sc is not None:
            raise FlatswarmError("run_gains: pass either a Scenario (sc) or a Setup, not both")
        if nmpc:
            raise FlatswarmError(
                "run_gains: the NMPC sweep runs on the planar crossing only (nmpc=True needs sc, "
                "not a Setup)"
            )
        return _setup_sweep(setup, q_values, quick, progress or (lambda _msg: None))
    sc = sc if sc is not None else Scenario()
    qs = _q_grid(q_values, quick)
    say = progress or (lambda _msg: None)
    caps = size_capacities(sc)
    plant = plant_network(sc, caps)
    x0, ref = initial_state(sc, plant), reference(sc)
    r, m = plant.r, plant.m
    gains = np.stack([flat_lqr_gain(r, m, LQRWeights(q, sc.lqr_r)) for q in qs])
    rec = Record(series=True, states=False, comm=False)
    rows: list[dict[str, Any]] = []
    timing: dict[str, dict[str, float]] = {}
    for kind in GAIN_CONTROLLERS:
        sk = sc.with_(controller=kind)

        def run(K: Array, sk: Scenario = sk) -> dict[str, Array]:
            ctrl = controller(sk, caps=caps, gain=K)  # K is traced: one compile for every q
            return rollout(plant, ctrl, x0, ref, steps=sk.steps, dt=sk.dt, record=rec)

        raw, timing[kind] = _vmapped(run, gains, kind, say)
        for b, q in enumerate(qs):
            ctrl = controller(sk, caps=caps, gain=gains[b])
            series = {k: v[b] for k, v in raw.items()}
            rows.append(_evaluate(plant, ctrl, ref, series, sk.dt, kind, q))
    nmpc_rows = (
        _nmpc_sweep(sc, plant, x0, ref, say) if (nmpc if nmpc is not None else not quick) else []
    )
    settings = {
        "vehicles": sc.vehicles, "duration": sc.duration, "dt": sc.dt,
        "measurement": sc.measurement, "r_weight": sc.lqr_r, "q_values": qs, "paper_q": PAPER_Q,
        "controllers": list(GAIN_CONTROLLERS), "quick": quick, "scenario": sc.to_dict(),
        "effort": "sum over vehicles of sum_k |u_k|^2 dt, u = (Tddot [N/s^2], tau [N m])",
    }  # fmt: skip
    settings["nmpc_w_pos"] = [r["q"] for r in nmpc_rows]
    return {"settings": settings, "rows": rows, "findings": gain_findings(rows), "timing": timing,
            "nmpc_rows": nmpc_rows}  # fmt: skip


#: Why a Setup's sweep has no NMPC rows (``settings["nmpc"]``).
SETUP_NMPC = (
    "left out: the NMPC baseline models the planar crossing only (run the study without a Setup "
    "for its rows)"
)


def _vmapped(
    run: Callable[[Array], dict[str, Array]], gains: Any, label: str, say: Callable[[str], None]
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``run`` over the stacked gains in one compiled, vmapped call; its series and timings."""
    say(f"{label}: compiling the loop vmapped over {len(gains)} gains")
    t0 = time.perf_counter()
    Ks = jnp.asarray(gains)
    exe = jax.jit(jax.vmap(run)).lower(Ks).compile()
    t1 = time.perf_counter()
    raw = {k: np.asarray(v) for k, v in exe(Ks).items()}
    t2 = time.perf_counter()
    say(f"{label}: {len(gains)} runs in {t2 - t1:.1f} s (compile {t1 - t0:.1f} s)")
    return raw, {"compile_s": t1 - t0, "run_s": t2 - t1}


def _setup_controller(setup: Setup) -> tuple[FlatnessController, float, float | None]:
    """The Setup's controller, R's weight and the q of its own gain (None: a gain matrix, which
    no q reproduces); a FlatswarmError naming the field otherwise."""
    ctl = flatness_controller(setup, "run_gains", "the study sweeps its LQR gain")
    if ctl.gain is None:
        return ctl, 1.0, LQRWeights().q
    if isinstance(ctl.gain, LQRWeights):
        return ctl, ctl.gain.r, ctl.gain.q
    return ctl, 1.0, None


def _setup_sweep(
    setup: Setup, q_values: Sequence[float] | None, quick: bool, say: Callable[[str], None]
) -> dict[str, Any]:
    """The sweep on a Setup: its controller with K = flat_lqr_gain(q, R) (R's weight its own,
    1 for a gain matrix), vmapped over the stacked gains; its own q is always on the grid, so
    that one row is ``simulate(setup)``."""
    base, r_weight, own_q = _setup_controller(setup)
    qs = _q_grid(q_values, quick)
    if own_q is not None:
        qs = sorted(set(qs) | {float(own_q)})
    plant, x0, ref, label = setup.plant, setup.x0, setup.reference, setup.name
    gains = np.stack([flat_lqr_gain(setup.r, setup.m, LQRWeights(q, r_weight)) for q in qs])
    rec = Record(series=True, states=False, comm=False)

    def run(K: Array) -> dict[str, Array]:
        # replace() reruns __post_init__: the model and measurement are kept, K is traced.
        ctl = replace(base, gain=K)
        return rollout(plant, ctl, x0, ref, steps=setup.steps, dt=setup.dt, record=rec,
                       tracked=setup.tracked)  # fmt: skip

    raw, times = _vmapped(run, gains, label, say)
    rows = []
    for b, q in enumerate(qs):
        series = {k: v[b] for k, v in raw.items()}
        ctl = replace(base, gain=gains[b])
        rows.append(_evaluate(plant, ctl, ref, series, setup.dt, label, q, setup.tracked, False))
    settings = {
        "vehicles": setup.n, "duration": float(setup.t1), "dt": float(setup.dt),
        "measurement": type(base.meas).__name__, "r_weight": r_weight, "q_values": qs,
        "paper_q": PAPER_Q, "setup_q": own_q, "controllers": [label], "quick": quick,
        "setup": setup.describe(),
        "gain": "the Setup's controller with K = flat_lqr_gain(r, m, LQRWeights(q, r_weight))"
        + ("" if own_q is not None else "; its own gain is a matrix, not on the q grid"),
        "effort": "sum over agents of sum_k |u_k|^2 dt, u the plant's input (peaks per "
        "component in peak_u)",
        "nmpc": SETUP_NMPC, "nmpc_w_pos": [],
    }  # fmt: skip
    timing = {label: times}
    return {"settings": settings, "rows": rows, "findings": gain_findings(rows, (label,)),
            "timing": timing, "nmpc_rows": []}  # fmt: skip


#: Position weights of the NMPC sweep (nominal model; w_vel = w_pos / 100, as the defaults).
NMPC_W_POS = (1e1, 1e2, 1e3, 1e4, 1e5)


def _nmpc_sweep(
    sc: Scenario, plant: Network, x0: Array, ref: Reference, say: Callable[[str], None]
) -> list[dict[str, Any]]:
    """The nominal-model NMPC over its position weight: its stiffness is its gain (cheap: the
    nominal NLP solves in a few ms). Rows as the flatness rows, ``q`` holding w_pos."""
    from ..baselines import NMPC, NMPCOptions
    from ..simulation._simulator import simulate

    out = []
    for w in NMPC_W_POS:
        t0 = time.perf_counter()
        ctl = NMPC(sc.vehicles, ref, sc.dt, model="nominal",
                   options=NMPCOptions(w_pos=w, w_vel=w / 100.0))  # fmt: skip
        row: dict[str, Any] = {"controller": "nmpc-nominal", "q": w}
        try:
            res = simulate(plant, ctl, x0, ref, t1=sc.steps * sc.dt, dt=sc.dt, record=True)
        except (SingularityError, NonFiniteError) as exc:
            keys = ("e_pos", "e_max", "peak_Tddot", "peak_tau", "effort", "effort_per_vehicle")
            out.append({**row, **{k: None for k in keys}, "failed": str(exc)})
            continue
        assert res.inputs is not None
        fails = int(np.sum(res.diagnostics["success"] == 0))
        ms = float(np.median(res.diagnostics["solve_ms"]))
        row.update(e_pos=res.e_pos, e_max=res.e_max, **_point(res.inputs, sc.dt), failed=None)
        out.append({**row, "solver_failures": fails, "ms_per_step_median": ms})
        took = time.perf_counter() - t0
        say(f"nmpc nominal w_pos = {w:g}: e_pos {res.e_pos:.3g} m ({took:.1f} s)")
    return out
