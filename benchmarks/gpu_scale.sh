#!/usr/bin/env bash
# One prepared swarm-scale run for a GPU machine (the `device` tool, or any CUDA host).
#
#   bash benchmarks/gpu_scale.sh            # from the repository root
#
# Installs flatswarm with JAX's CUDA 12 wheels into .venv-gpu, then times the approximate
# controller (500 steps, spacing 2 x 2 m, 100 columns) at N = 10^4, 10^5 and 10^6, and exact at
# N = 1024, each in a fresh process (compile included). Prints one JSON line per run and a
# summary table; writes benchmarks/results/gpu_scale.json. Needs no network beyond pip.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv-gpu}
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --upgrade pip
    "$VENV/bin/pip" install --quiet -e . "jax[cuda12]>=0.4.30"
fi
"$VENV/bin/python" - <<'PY'
import json, subprocess, sys, time
from pathlib import Path
import jax
print("devices:", jax.devices(), flush=True)
runs = [("approximate", n, 100) for n in (10_000, 100_000, 1_000_000)] + [("exact", 1024, 32)]
rows = []
for ctrl, n, c in runs:
    cmd = [sys.executable, "-m", "flatswarm", "simulate", "--vehicles", str(n), "--columns",
           str(c), "--spacing", "2", "--column-spacing", "2", "--controller", ctrl, "--json"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=580)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        print(ctrl, n, "failed:", out.stderr.strip().splitlines()[-1:], flush=True)
        continue
    res = json.loads(out.stdout.strip().splitlines()[-1])
    row = {"controller": ctrl, "n": n, "wall_s": wall, "compile_s": res["wall_s"]["compile"],
           "run_s": res["wall_s"]["run"], "us_per_vehicle_step": res["us_per_vehicle_step"],
           "us_all_in": 1e6 * wall / (n * res["steps"]), "e_pos": res["e_pos"]}
    rows.append(row)
    print(json.dumps(row), flush=True)
Path("benchmarks/results").mkdir(parents=True, exist_ok=True)
Path("benchmarks/results/gpu_scale.json").write_text(json.dumps(rows, indent=1))
print("== gpu scale ==")
for r in rows:
    print(f"{r['controller']:12s} N={r['n']:8d} wall {r['wall_s']:7.1f} s  run {r['run_s']:7.1f} s"
          f"  {r['us_per_vehicle_step']:.4f} us/vehicle-step  e_pos {r['e_pos']:.3g}")
PY
