"""The downwash plant's far field (near lists + particle mesh): accuracy, effect and cost.

Measures, on the scale runs' formation (C = ceil(√N) columns, 2 m apart both ways):
- the per-vehicle force error of near + far against the direct all-pairs sum at N = 4096
  (relative to the largest force; t = 0 and t = 1.7 s of the crossing), and the far field's
  evaluation time (median of 5);
- approximate e_pos at N = 256 (16 x 16) with the plant "all", "far" and "truncated";
- the far field as a disturbance for the exact model at N = 1024 (32 columns): its max and RMS
  force relative to hover thrust at the initial state, and exact e_pos with the far and the
  truncated plant;
- the wall time of 500 approximate steps with the far field at N = 10^4 (``--big 100000`` for
  10^5), all-in in a fresh ``flatswarm simulate`` process;
- with ``--sampled N C`` (repeatable), the force error at N vehicles in C columns at the default
  options (the cell widened to fit ``max_cells``), on 1500 sampled receivers.

Writes ``benchmarks/results/farfield.json``. Run:
``.venv/bin/python benchmarks/bench_farfield.py [--quick] [--big N]`` (quick: N = 1024 force,
64-vehicle runs, no big run). About ten minutes in all on a quiet two-core machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import flatswarm as fs
from flatswarm.experiments import Scenario, simulate
from flatswarm.experiments import _simulation as sim
from flatswarm.experiments._reach import DEFAULT_REACH, run_extent
from flatswarm.systems import downwash_coupling, load_quadrotor_params
from flatswarm.systems._farfield import FAR_TAPER, direct_force, far_field, full_kernel

ROOT = Path(__file__).resolve().parent.parent
PARAMS = load_quadrotor_params()
HOVER = PARAMS.mass * PARAMS.gravity


def formation(n: int, **kw: Any) -> Scenario:
    return Scenario(vehicles=n, columns=min(100, math.ceil(math.sqrt(n))), spacing=2.0,
                    column_spacing=2.0, **kw)  # fmt: skip


def force_error(n: int, t: float) -> dict[str, float]:
    """Near + far against the direct sum at the formation at time t, thrusts hover ±10 %."""
    sc = formation(n)
    Z, _ = sim.reference(sc)(jnp.asarray(t))
    X = np.zeros((n, 4, 2))
    X[:, 0] = np.asarray(Z[:, 0])
    X[:, 2, 0] = HOVER * (1.0 + 0.1 * np.sin(np.arange(n)))
    P = fs.systems.vehicle_params(PARAMS, n)
    pos, T = X[:, 0], X[:, 2, 0]
    extent = tuple(float(v) for v in pos.max(axis=0) - pos.min(axis=0))
    near = downwash_coupling(PARAMS, reach=DEFAULT_REACH, taper=FAR_TAPER, capacity=64)
    near_f = np.asarray(near.eval(jnp.asarray(X), P))[:, 1, 1] * PARAMS.mass
    ff = far_field(PARAMS, DEFAULT_REACH, extent)  # type: ignore[arg-type]
    fn = jax.jit(ff.force)
    far_f = np.asarray(fn(jnp.asarray(pos), jnp.asarray(T)))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        fn(jnp.asarray(pos), jnp.asarray(T)).block_until_ready()
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    full = np.asarray(direct_force(pos, T, PARAMS))
    direct_s = time.perf_counter() - t0
    big = float(np.max(np.abs(full)))
    return {
        "n": n, "t": t, "error_rel_max_force": float(np.max(np.abs(near_f + far_f - full)) / big),
        "max_force_N": big, "far_max_N": float(np.max(np.abs(far_f))),
        "mesh": list(ff.shape), "padded": list(ff.padded),
        "far_eval_median_s": float(np.median(times)), "direct_s": direct_s,
    }  # fmt: skip


def sampled_error(n: int, columns: int, receivers: int = 1500) -> dict[str, Any]:
    """Near + far at the default options (the cell fitted to ``max_cells``) against the direct
    all-pairs force on sampled receivers: a direct sum over all N for each, O(N) a receiver,
    where the whole direct sum would be O(N²). The receivers are random, plus the top and
    bottom layers' first columns and a run in the middle (stagger 0.0015 m, hover ±10 %)."""
    sc = Scenario(vehicles=n, columns=columns, spacing=2.0, column_spacing=2.0, stagger=0.0015)
    Z, _ = sim.reference(sc)(jnp.asarray(0.0))
    X = np.zeros((n, 4, 2))
    X[:, 0] = np.asarray(Z[:, 0])
    X[:, 2, 0] = HOVER * (1.0 + 0.1 * np.sin(np.arange(n)))
    P = fs.systems.vehicle_params(PARAMS, n)
    pos, T = jnp.asarray(X[:, 0]), jnp.asarray(X[:, 2, 0])
    rng = np.random.default_rng(0)
    edge = min(50, columns)
    picked = [rng.choice(n, min(n, receivers - 3 * edge), replace=False), np.arange(edge),
              np.arange(n - edge, n), np.arange(n // 2, n // 2 + edge)]  # fmt: skip
    recv = np.unique(np.concatenate(picked))
    t0 = time.perf_counter()
    direct = jax.jit(
        lambda r: jax.lax.map(lambda q: jnp.sum(full_kernel(pos - q[None], PARAMS) * T), r)
    )
    full = np.asarray(direct(pos[recv]))
    direct_s = time.perf_counter() - t0
    near = downwash_coupling(PARAMS, reach=DEFAULT_REACH, taper=FAR_TAPER, capacity=64)
    near_f = np.asarray(jax.jit(near.eval)(jnp.asarray(X), P))[recv, 1, 1] * PARAMS.mass
    ff = far_field(PARAMS, DEFAULT_REACH, run_extent(sc))
    far_f = np.asarray(jax.jit(ff.force)(pos, T))[recv]
    big = float(np.max(np.abs(full)))
    err = np.abs(near_f + far_f - full) / big
    return {
        "n": n, "columns": columns, "receivers": int(recv.size), "cell_m": list(ff.options.cell),
        "mesh": list(ff.shape), "max_force_N": big, "error_rel_max_force": float(err.max()),
        "error_rms_rel_max_force": float(np.sqrt(np.mean(err**2))),
        "near_alone_error_rel_max_force": float(np.max(np.abs(near_f - full)) / big),
        "direct_s": direct_s,
    }  # fmt: skip


def e_pos(sc: Scenario) -> dict[str, float]:
    t0 = time.perf_counter()
    res = simulate(sc)
    return {"e_pos": res.e_pos, "e_max": res.e_max, "wall_s": time.perf_counter() - t0}


def disturbance(n: int, columns: int) -> dict[str, Any]:
    """The far field's force at the exact run's initial state, relative to hover, and exact
    e_pos under the far and the truncated plant."""
    sc = Scenario(vehicles=n, columns=columns, spacing=2.0, column_spacing=2.0,
                  controller="exact", plant_reach="far")  # fmt: skip
    plant = sim.plant_network(sc, sim.size_capacities(sc))
    X0 = sim.initial_state(sc, plant)
    rem = plant.remainder  # type: ignore[attr-defined]
    F = np.asarray(rem(X0, plant.params))[:, 1, 1] * PARAMS.mass / HOVER
    out: dict[str, Any] = {
        "n": n, "columns": columns, "far_max_rel_hover": float(np.max(np.abs(F))),
        "far_rms_rel_hover": float(np.sqrt(np.mean(F**2))),
    }  # fmt: skip
    for reach in ("far", "truncated"):
        out[reach] = e_pos(sc.with_(plant_reach=reach))
    return out


def big_run(n: int, steps: int = 500) -> dict[str, Any]:
    """All-in wall time of ``flatswarm simulate`` with the far field, in a fresh process."""
    sc = formation(n)
    cmd = [
        sys.executable, "-m", "flatswarm", "simulate", "--vehicles", str(n),
        "--columns", str(sc.columns), "--spacing", "2", "--column-spacing", "2",
        "--controller", "approximate", "--duration", str(steps * 0.01), "--plant-reach", "far",
        "--json",
    ]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    text = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed")
    res = json.loads(text.strip().splitlines()[-1])
    return {
        "n": n, "steps": steps, "wall_s": wall, "e_pos": res["e_pos"],
        "peak_rss_gib": usage.ru_maxrss / 2**20,
        "us_per_vehicle_step_all_in": wall / (n * steps) * 1e6,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, no big run")
    ap.add_argument("--big", type=int, default=10_000, help="N of the timed far-field run")
    ap.add_argument("--sampled", type=int, nargs=2, action="append", metavar=("N", "C"),
                    help="also the force error at N vehicles in C columns on sampled receivers "
                         "(repeatable; e.g. 1000000 1000)")  # fmt: skip
    args = ap.parse_args()
    q = args.quick
    out: dict[str, Any] = {"uptime_start": os.getloadavg()}
    n_force = 1024 if q else 4096
    out["force"] = [force_error(n_force, t) for t in (0.0, 1.7)]
    print(json.dumps(out["force"]), flush=True)
    n_loop = 64 if q else 256
    out["e_pos_256"] = {r: e_pos(formation(n_loop, controller="approximate", plant_reach=r))
                        for r in ("all", "far", "truncated")}  # fmt: skip
    out["e_pos_256"]["n"] = n_loop
    print(json.dumps(out["e_pos_256"]), flush=True)
    for n, c in args.sampled or []:
        out.setdefault("sampled", []).append(sampled_error(n, c))
        print(json.dumps(out["sampled"][-1]), flush=True)
    out["exact_1024"] = disturbance(64, 8) if q else disturbance(1024, 32)
    print(json.dumps(out["exact_1024"]), flush=True)
    if not q:
        out["big"] = big_run(args.big)
        print(json.dumps(out["big"]), flush=True)
    out["uptime_end"] = os.getloadavg()
    # --quick (the smoke test) never overwrites the measured file
    path = ROOT / "benchmarks" / "results" / ("farfield_quick.json" if q else "farfield.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"== far field (N = {n_force} force, N = {n_loop} closed loop) ==")
    for f in out["force"]:
        print(f"t = {f['t']} s: force error {f['error_rel_max_force']:.3g} of the largest force")
    e = {r: out["e_pos_256"][r]["e_pos"] for r in ("all", "far", "truncated")}
    print(
        f"approximate e_pos: all {e['all']:.6g}, far {e['far']:.6g}, truncated {e['truncated']:.6g}"
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
