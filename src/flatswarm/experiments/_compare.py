"""``flatswarm compare``: Algorithm 1 against a centralized NMPC, side by side on one machine.

Five controllers on one crossing scenario and one plant, in one process: flatness Nominal,
Approximate and Exact, and the CasADi NMPC with the exact and with the nominal model. Each runs
closed loop through ``flatswarm.simulate``, so e_pos is computed identically.

Compute time is measured as each controller runs:

* ``ms_per_step``: flatness: the controller step alone inside a compiled ``lax.scan`` over the
  run's own observations, amortized over its steps (median and p95 over ``repeats`` scans);
  NMPC: the solve time of each step of the closed loop (median and p95 over the steps).
* ``ms_per_call``: flatness: one vehicle's jitted calls from Python, the way its process calls
  them in ``flatswarm fly`` (its flat state and virtual input, then u^i = Ψ^i), median over
  vehicles and repeats; NMPC: the solve time again (a solve is one call).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from ..baselines.nmpc import DEFAULT_SOLVER
from ..control import AgentView, FlatnessController, Observation
from ..simulation._setup import Setup
from ..simulation._simulator import simulate as run_simulation
from . import _simulation as crossing
from ._scenario import Scenario
from ._setups import FACTORY, scenario_of, scenario_setup

#: Closed-loop scans timed per flatness controller (median and p95 over them).
REPEATS = 21
#: Per-vehicle calls timed per vehicle for ``ms_per_call``.
CALLS = 50
#: The acceptance bounds (issue 19): the NMPC's e_pos and flatness Exact's within 10× of it. The
#: speed ratio is quoted, not bounded: it is a measurement, and moves with the machine's load.
NMPC_EXACT_MAX = 2e-5
ERROR_RATIO_MAX = 10.0

FLATNESS = ("nominal", "approximate", "exact")
NMPC_MODELS = ("exact", "nominal")


@dataclass(frozen=True)
class CompareSettings:
    """What ``compare`` runs.

    Attributes:
        vehicles, columns: the crossing's N and C (``Scenario``).
        horizon: NMPC horizon H [steps] ≥ 1 (default 30: 0.3 s).
        solver: NMPC solver, one of ``flatswarm.baselines.nmpc.SOLVERS`` (default
            :data:`~flatswarm.baselines.nmpc.DEFAULT_SOLVER`, the Gauss–Newton RTI with HPIPM).
        duration: scenario duration [s] (default the paper's 5 s).
        repeats: timed scans per flatness controller.
    """

    vehicles: int = 4
    columns: int = 1
    horizon: int = 30
    solver: str = DEFAULT_SOLVER
    duration: float = 5.0
    repeats: int = REPEATS

    def scenario(self, controller: str = "exact") -> Scenario:
        return Scenario(
            vehicles=self.vehicles, columns=self.columns, duration=self.duration,
            controller=controller,  # type: ignore[arg-type]
        )  # fmt: skip


def _step_cost(ctl: FlatnessController, ref: Any, dt: float, states: np.ndarray,
               repeats: int) -> Any:  # fmt: skip
    """ms per step of ``ctl.step`` inside one compiled scan over the run's own states."""
    if ctl.truth_orders:
        raise FlatswarmError("compare times the model measurement (no sensor derivatives)")
    Xs = jnp.asarray(states)
    K = Xs.shape[0]

    def loop(Xs: Any) -> Any:
        c0 = ctl.init(Observation(Xs[0]), dt)

        def body(c: Any, k: Any) -> Any:
            U, c, _ = ctl.step(c, k * dt, Observation(Xs[k]), ref(k * dt))
            return c, U

        return jax.lax.scan(body, c0, jnp.arange(K))[1]

    run = jax.jit(loop).lower(Xs).compile()
    jax.block_until_ready(run(Xs))
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(Xs))
        per.append(1e3 * (time.perf_counter() - t0) / K)
    return np.asarray(per)


def _call_cost(ctl: FlatnessController, ref: Any, X: np.ndarray, t: float,
               calls: int) -> np.ndarray:  # fmt: skip
    """ms of one vehicle's jitted calls from Python at state X: Λ^i and v^i from its members'
    states, then Ψ^i from their (z, v), as a vehicle's process calls them each tick."""
    ids, masks = (np.asarray(a) for a in ctl.members(jnp.asarray(X)))
    m = ctl.model.m

    @jax.jit
    def measure(i: Any, ids: Any, mask: Any, xs: Any, t: Any) -> tuple[Any, Any]:
        z = ctl.agent_flat_state(AgentView(i, ids, mask, xs, jnp.zeros((xs.shape[0], m))))
        Zr, Vr = ref(t)
        return z, ctl.agent_virtual_input(z, Zr[i], Vr[i])

    control = jax.jit(ctl.agent_input)
    n, tt = ctl.model.n, np.float64(t)
    zv = [measure(np.int32(i), ids[i], masks[i], X[ids[i]], tt) for i in range(n)]
    Z = np.stack([np.asarray(z) for z, _ in zv])
    V = np.stack([np.asarray(v) for _, v in zv])
    per = []
    for _ in range(calls):
        for i in range(n):
            t0 = time.perf_counter()
            z, v = measure(np.int32(i), ids[i], masks[i], X[ids[i]], tt)
            u = control(AgentView(jnp.int32(i), ids[i], masks[i], Z[ids[i]], V[ids[i]]))
            jax.block_until_ready((z, v, u))
            per.append(1e3 * (time.perf_counter() - t0))
    return np.asarray(per)


def _row(controller: str, model: str, res: Any, per_step: np.ndarray, per_call: np.ndarray,
         failures: int, extra: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    return {
        "controller": controller,
        "model": model,
        "e_pos": float(res.e_pos),
        "e_max": float(res.e_max),
        "ms_per_step_median": float(np.median(per_step)),
        "ms_per_step_p95": float(np.percentile(per_step, 95)),
        "ms_per_call_median": float(np.median(per_call)),
        "solver_failures": int(failures),
        **extra,
    }


def _flatness(setup: Setup, label: str, repeats: int) -> tuple[dict[str, Any], Any]:
    """One flatness row of a Setup: its closed loop, ms per step and per call; and the run."""
    ctl = setup.controller
    if not isinstance(ctl, FlatnessController):
        raise FlatswarmError(
            f"compare times a FlatnessController; the Setup's is {type(ctl).__name__}"
        )
    res = run_simulation(setup.with_(channels=None), record=True)
    assert res.states is not None
    states = np.concatenate([np.asarray(setup.x0)[None], res.states[:-1]], axis=0)
    per_step = _step_cost(ctl, setup.reference, setup.dt, states, repeats)
    mid = len(states) // 2
    per_call = _call_cost(ctl, setup.reference, states[mid], mid * setup.dt, CALLS)
    return _row("flatness", label, res, per_step, per_call, 0, {}), res


def _crossing_of(setup: Setup) -> Scenario | None:
    """The planar crossing a Setup was made from (the NMPC models planar quadrotors only)."""
    src = setup.source
    if src is None or src.factory != FACTORY or src.kwargs.get("system", "planar") != "planar":
        return None
    sc = scenario_of(**dict(src.kwargs))
    return sc if isinstance(sc, Scenario) else None


def compare(
    settings: CompareSettings | None = None,
    *,
    setup: Setup | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the five controllers (see module); ``{"rows": [...], "settings": {...}}``.

    Each row: controller ("flatness" | "nmpc"), model ("exact" | "approximate" | "nominal"),
    e_pos and e_max [m], ms_per_step_median / _p95, ms_per_call_median, solver_failures, the
    speed ratio against flatness Exact (``speed_ratio``: this row's ms per step over Exact's),
    and for NMPC the solver, horizon, steps, build time, solve-time maximum and iteration counts.
    ``nmpc_exact_over_flatness_exact``: the exact-model NMPC's ms per step over flatness Exact's
    per step and per call (None without NMPC rows).

    ``setup``: a Setup (e.g. a user's factory) whose FlatnessController is timed in place of
    the three crossing ones (its row's model is the Setup's name); the NMPC rows run too when
    the Setup is a planar crossing (the baseline models planar quadrotors only), else they are
    left out and ``settings["nmpc"]`` says why.
    """
    from ..baselines import NMPCOptions

    st = settings or CompareSettings()
    say = log or (lambda s: None)
    options = NMPCOptions(horizon=st.horizon, solver=st.solver)  # type: ignore[arg-type]
    rows: list[dict[str, Any]] = []
    wall0 = time.perf_counter()
    setups = (
        {name: scenario_setup(st.scenario(name)) for name in FLATNESS}
        if setup is None
        else {setup.name: setup}
    )
    crossing_sc = st.scenario("exact") if setup is None else _crossing_of(setup)
    for name, stp in setups.items():
        t0 = time.perf_counter()
        row, res = _flatness(stp, name, st.repeats)
        rows.append(row)
        us = row["ms_per_step_median"] * 1e3
        say(f"flatness {name:11s} e_pos {res.e_pos:.3g}, {us:.1f} µs/step, "
            f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    for model in NMPC_MODELS if crossing_sc is not None else ():
        assert crossing_sc is not None
        rows.append(nmpc_row(crossing_sc, model, options, log=log))
    flat = [r for r in rows if r["controller"] == "flatness"]
    exact = next((r for r in flat if r["model"] == "exact"), flat[0])
    for r in rows:
        r["speed_ratio"] = r["ms_per_step_median"] / exact["ms_per_step_median"]
    nm = next((r for r in rows if r["controller"] == "nmpc" and r["model"] == "exact"), None)
    checks = {}
    if nm is not None and setup is None:
        checks = {
            "nmpc_exact_e_pos_below_2e-5": nm["e_pos"] <= NMPC_EXACT_MAX,
            "nmpc_exact_no_failed_solve": nm["solver_failures"] == 0,
            "flatness_exact_error_within_10x": exact["e_pos"] <= ERROR_RATIO_MAX * nm["e_pos"],
        }
    first = next(iter(setups.values()))
    settings_out = {
        "vehicles": first.n, "columns": st.columns if setup is None else None,
        "horizon": st.horizon, "solver": st.solver, "duration": float(first.t1),
        "dt": float(first.dt), "repeats": st.repeats, "calls": CALLS,
        "wall_s": time.perf_counter() - wall0,
        "nmpc_weights": {k: getattr(options, k) for k in
                         ("w_pos", "w_vel", "w_Tddot", "w_tau", "terminal")},
        "nmpc": "ran" if crossing_sc is not None else
        "left out: the NMPC baseline models planar quadrotors only",
        "setup": None if setup is None else setup.describe(),
    }  # fmt: skip
    ratio = None if nm is None else {
        "per_step": nm["ms_per_step_median"] / exact["ms_per_step_median"],
        "per_call": nm["ms_per_step_median"] / exact["ms_per_call_median"],
    }  # fmt: skip
    return {"rows": rows, "settings": settings_out, "acceptance": checks,
            "nmpc_exact_over_flatness_exact": ratio}  # fmt: skip


def nmpc_row(sc: Scenario, model: str, options: Any, *, steps: int | None = None,
             log: Callable[[str], None] | None = None) -> dict[str, Any]:  # fmt: skip
    """One NMPC row: the crossing ``sc`` closed loop under the NMPC with ``model``'s downwash,
    over its first ``steps`` steps (default all), each step's solve timed."""
    from ..baselines import NMPC

    say = log or (lambda s: None)
    sc = sc.with_(controller="exact")
    plant, ref = crossing.plant_network(sc), crossing.reference(sc)
    k = sc.steps if steps is None else min(steps, sc.steps)
    t0 = time.perf_counter()
    nmpc = NMPC(sc.vehicles, ref, sc.dt, model=model, options=options)  # type: ignore[arg-type]
    build_s = time.perf_counter() - t0
    res = run_simulation(
        plant, nmpc, crossing.initial_state(sc, plant), ref, t1=k * sc.dt, dt=sc.dt,
        progress=None if log is None else _progress(say, f"nmpc {model}"),
    )  # fmt: skip
    d = res.diagnostics
    ms = np.asarray(d["solve_ms"])
    fails = int(np.sum(np.asarray(d["success"]) == 0))
    extra = {
        "ms_per_step_max": float(ms.max()),
        "iterations_median": float(np.median(d["iterations"])),
        "iterations_max": int(np.max(d["iterations"])),
        "build_s": build_s,
        "solver": options.solver,
        "horizon": options.horizon,
        "steps": int(ms.size),
    }
    say(f"nmpc {model:7s} e_pos {res.e_pos:.3g} m, {np.median(ms):.1f} ms/step, "
        f"{fails} failed solves, {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return _row("nmpc", model, res, ms, ms, fails, extra)


def _progress(say: Callable[[str], None], what: str) -> Callable[[int, int], None]:
    t0 = time.perf_counter()

    def report(done: int, total: int) -> None:
        if done == total or done * 4 // total != (done - 1) * 4 // total:
            say(f"  {what}: step {done}/{total}, {time.perf_counter() - t0:.0f} s")

    return report


def format_compare(result: dict[str, Any]) -> str:
    """The comparison as a text table."""
    s = result["settings"]
    lines = [
        f"N = {s['vehicles']}, C = {s['columns']}, NMPC H = {s['horizon']} ({s['solver']}"
        + ("" if s.get("nmpc", "ran") == "ran" else f"; {s['nmpc']}")
        + "), "
        f"{s['duration']:g} s at τ = {s['dt']:g} s",
        f"{'controller':10s} {'model':12s} {'e_pos [m]':>11s} {'e_max [m]':>11s} "
        f"{'ms/step med':>12s} {'p95':>10s} {'ms/call med':>12s} {'× exact':>9s} {'fails':>6s}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['controller']:10s} {r['model']:12s} {r['e_pos']:11.3e} {r['e_max']:11.3e} "
            f"{r['ms_per_step_median']:12.4g} {r['ms_per_step_p95']:10.4g} "
            f"{r['ms_per_call_median']:12.4g} {r['speed_ratio']:9.3g} {r['solver_failures']:6d}"
        )
    ratio = result.get("nmpc_exact_over_flatness_exact")
    if ratio:
        lines.append(
            f"NMPC exact ({s['solver']}) / flatness Exact: {ratio['per_step']:.0f}× per step in "
            f"the loop, {ratio['per_call']:.0f}× per call from Python"
        )
    acc = result.get("acceptance", {})
    if acc:
        lines.append("acceptance: " + ", ".join(f"{k} {'ok' if v else 'FAIL'}"
                                                for k, v in acc.items()))  # fmt: skip
    return "\n".join(lines)


def plot_compare(result: dict[str, Any], path: str | Path) -> Path:
    """e_pos against compute time per step (log-log): filled ms/step, hollow ms/call."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    colours = {"nominal": "tab:red", "approximate": "tab:orange", "exact": "tab:green"}
    for r in result["rows"]:
        mark = "o" if r["controller"] == "flatness" else "s"
        c = colours.get(r["model"], "tab:blue")
        label = f"{r['controller']} {r['model']}"
        ax.loglog(r["ms_per_step_median"], r["e_pos"], mark, color=c, ms=8, label=label)
        if r["controller"] == "flatness":
            ax.loglog(r["ms_per_call_median"], r["e_pos"], mark, mfc="none", color=c, ms=8)
            ax.plot([r["ms_per_step_median"], r["ms_per_call_median"]], [r["e_pos"]] * 2, ":",
                    color=c, lw=0.8)  # fmt: skip
    s = result["settings"]
    ax.set_xlabel("compute time per step [ms] (filled: in the compiled loop; hollow: one call)")
    ax.set_ylabel("e_pos [m]")
    ax.set_title(f"N = {s['vehicles']}: flatness (circles) vs NMPC H = {s['horizon']} (squares)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out
