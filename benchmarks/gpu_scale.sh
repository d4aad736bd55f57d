#!/usr/bin/env bash
# One prepared swarm-scale run for a GPU machine (the `device` tool, or any CUDA host).
#
#   bash benchmarks/gpu_scale.sh            # from the repository root
#
# Installs flatswarm with JAX's CUDA 12 wheels into .venv-gpu, then times the approximate
# controller (500 steps, spacing 2 x 2 m, stagger 0.0015 m, 0.0005 m at 10^7) on the truncated
# plant at N = 10^4, 10^5, 10^6 (1000 columns) and 10^7 (2500 columns; its estimate, 38 GiB,
# needs a host of 48 GiB or more: the budget is 80 % of the host's memory), on the far-field
# plant (near lists plus the particle mesh, the default "auto" above 256 vehicles) at N = 10^4,
# 10^5 and 10^6, and exact (truncated) at N = 1024, each in a fresh process (compile included).
# RUNS=quick keeps 10^5 truncated, 10^5 far and 10^6 truncated only. Prints one JSON line per
# run and a summary table; writes benchmarks/results/gpu_scale.json. Needs no network beyond
# pip.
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
import os
big = ((10_000, 100), (100_000, 100), (1_000_000, 1000), (10_000_000, 2500))
# a layer's columns must span less than its spacing: stagger·(C − 1) < 2 m
stagger = {100: "0.0015", 1000: "0.0015", 2500: "0.0005", 32: "0.0015"}
runs = [("approximate", n, c, "truncated") for n, c in big]
runs += [("approximate", n, c, "far") for n, c in big[:3]] + [("exact", 1024, 32, "truncated")]
if os.environ.get("RUNS") == "quick":
    runs = [r for r in runs if (r[1], r[3]) in ((100_000, "truncated"), (100_000, "far"),
                                                (1_000_000, "truncated"))]
rows = []
for ctrl, n, c, reach in runs:
    cmd = [sys.executable, "-m", "flatswarm", "simulate", "--vehicles", str(n), "--columns",
           str(c), "--spacing", "2", "--column-spacing", "2", "--stagger", stagger[c],
           "--plant-reach", reach, "--controller", ctrl, "--json"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=580)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        print(ctrl, reach, n, "failed:", out.stderr.strip().splitlines()[-1:], flush=True)
        continue
    res = json.loads(out.stdout.strip().splitlines()[-1])
    row = {"controller": ctrl, "n": n, "plant_reach": reach, "wall_s": wall, "compile_s": res["wall_s"]["compile"],
           "run_s": res["wall_s"]["run"], "us_per_vehicle_step": res["us_per_vehicle_step"],
           "us_all_in": 1e6 * wall / (n * res["steps"]), "e_pos": res["e_pos"]}
    rows.append(row)
    print(json.dumps(row), flush=True)
Path("benchmarks/results").mkdir(parents=True, exist_ok=True)
Path("benchmarks/results/gpu_scale.json").write_text(json.dumps(rows, indent=1))
print("== gpu scale ==")
for r in rows:
    print(f"{r['controller']:12s} {r['plant_reach']:9s} N={r['n']:9d} wall {r['wall_s']:7.1f} s  run {r['run_s']:7.1f} s"
          f"  {r['us_per_vehicle_step']:.4f} us/vehicle-step  e_pos {r['e_pos']:.3g}")
PY
