"""Runtime benchmark: ``flatswarm fly`` (one OS process per vehicle over Zenoh) against N.

For N = 4, 8, 16 in 4 layers of N/4 columns (the same layer density: each vehicle has the same
neighbours), exact and approximate, lockstep, T = 2 s (200 ticks): ticks per second, tick
latency p50/p99 (world's measurement out → last input in), bytes and messages per vehicle-tick
(as received, every kind), start-up time, and the CPU a vehicle and the world spend per tick.
Then real time: approximate N = 4 at ``--rate 100`` for T = 5 s (p99 tick and missed deadlines).
And the vectorized simulator on the same scenarios (``simulate --json``, its loop's µs per
vehicle-step), so the table prints the runtime's per-tick cost as a ratio of the simulator's.

Acceptance (runtime issue): N = 4, --rate 100, approximate: p99 tick ≤ 10 ms and no missed
deadline over 5 s; N = 16 lockstep ≥ 50 ticks per second; approximate bytes per vehicle-tick do
not grow from N = 4 to N = 16. The last is checked on hovering stacks (``--speed 0``), where every
vehicle keeps the same neighbours: in the crossing, each vehicle passes under all C columns of
the other layers, so its communication set grows with C in ``simulate`` too; there the check is
that fly's (z, v) messages per vehicle-tick equal simulate's communication set (within 10 %).

Run: ``.venv/bin/python benchmarks/bench_runtime.py [--quick] [--repeat R]`` (quick: N = 3
approximate for 0.5 s, no rate run). Each point is a fresh ``fly`` command; with ``--repeat``
the median of R runs is printed. Writes ``benchmarks/results/runtime.json`` (not with --quick).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def fly(n: int, controller: str, duration: float, *extra: str) -> dict[str, Any]:
    cmd = [
        sys.executable, "-m", "flatswarm", "fly", "--vehicles", str(n),
        "--columns", str(max(1, n // 4)), "--controller", controller,
        "--duration", str(duration), "--json", "--quiet", *extra,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {proc.stderr[-800:]}")
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def simulate(n: int, controller: str, duration: float, *extra: str) -> tuple[float, float]:
    """The simulator on the same scenario: (µs per vehicle-step of its loop, messages per
    vehicle-step of Algorithm 1, i.e. the model's mean communication set)."""
    cmd = [
        sys.executable, "-m", "flatswarm", "simulate", "--vehicles", str(n),
        "--columns", str(max(1, n // 4)), "--controller", controller,
        "--duration", str(duration), "--json", *extra,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=True)
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    return float(d["us_per_vehicle_step"]), float(d["messages_per_step"]) / n


def median_run(repeat: int, *args: Any) -> dict[str, Any]:
    runs = [fly(*args) for _ in range(repeat)]
    runs.sort(key=lambda r: r["ticks_per_s"])
    return runs[len(runs) // 2]


def row(
    n: int, controller: str, r: dict[str, Any], sim: tuple[float, float] | None
) -> dict[str, Any]:
    sim_us = None if sim is None else sim[0]
    per_vt_us = 1e6 / (r["ticks_per_s"] * n)
    return {
        "n": n,
        "controller": controller,
        "ticks_per_s": r["ticks_per_s"],
        "p50_ms": r["tick_latency_ms"]["p50"],
        "p99_ms": r["tick_latency_ms"]["p99"],
        "bytes_per_vehicle_tick": r["bytes_per_vehicle_tick"],
        "messages_per_vehicle_tick": r["messages_per_vehicle_tick"],
        "zv_bytes_per_vehicle_tick": r["per_vehicle_tick"]["zv"]["bytes"],
        "zv_messages_per_vehicle_tick": r["per_vehicle_tick"]["zv"]["messages"],
        "simulate_messages_per_vehicle_step": None if sim is None else sim[1],
        "startup_s": r["wall_s"]["startup"],
        "vehicle_cpu_ms_per_tick": r["vehicle_cpu_ms_per_tick"]["mean"],
        "world_cpu_ms_per_tick": r["world"]["cpu_ms_per_tick"],
        "us_per_vehicle_tick": per_vt_us,
        "simulate_us_per_vehicle_step": sim_us,
        "ratio_vs_simulate": None if not sim_us else per_vt_us / sim_us,
        "e_pos": r["e_pos"],
        "missed_deadlines": r["missed_deadlines"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 3 approximate, 0.5 s (smoke test)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per point (median printed)")
    args = ap.parse_args()
    sizes = [3] if args.quick else [4, 8, 16]
    controllers = ["approximate"] if args.quick else ["approximate", "exact"]
    duration = 0.5 if args.quick else 2.0
    rows = []
    for controller in controllers:
        for n in sizes:
            r = median_run(args.repeat, n, controller, duration)
            sim = None if args.quick else simulate(n, controller, duration)
            rows.append(row(n, controller, r, sim))
    print(f"== lockstep, 4 layers of N/4 columns, T = {duration:g} s")
    head = (
        f"{'ctrl':<12}{'N':>4}{'ticks/s':>9}{'p50 ms':>8}{'p99 ms':>8}{'B/v-tick':>10}"
        f"{'msg/v-t':>9}{'start s':>9}{'veh CPU':>9}{'world CPU':>10}{'us/v-tick':>10}"
        f"{'sim us':>8}{'ratio':>8}{'zv/v-t':>8}{'sim/v':>7}"
    )
    print(head)
    for x in rows:
        sim = (
            "-"
            if x["simulate_us_per_vehicle_step"] is None
            else (f"{x['simulate_us_per_vehicle_step']:.1f}")
        )
        ratio = "-" if x["ratio_vs_simulate"] is None else f"{x['ratio_vs_simulate']:.0f}"
        print(
            f"{x['controller']:<12}{x['n']:>4}{x['ticks_per_s']:>9.1f}{x['p50_ms']:>8.2f}"
            f"{x['p99_ms']:>8.2f}{x['bytes_per_vehicle_tick']:>10.0f}"
            f"{x['messages_per_vehicle_tick']:>9.2f}{x['startup_s']:>9.1f}"
            f"{x['vehicle_cpu_ms_per_tick']:>9.2f}{x['world_cpu_ms_per_tick']:>10.2f}"
            f"{x['us_per_vehicle_tick']:>10.0f}{sim:>8}{ratio:>8}"
            f"{x['zv_messages_per_vehicle_tick']:>8.2f}"
            + ("" if x["simulate_messages_per_vehicle_step"] is None else
               f"{x['simulate_messages_per_vehicle_step']:>7.2f}")
        )  # fmt: skip
    result: dict[str, Any] = {"lockstep": rows}
    if not args.quick:
        rt = median_run(args.repeat, 4, "approximate", 5.0, "--rate", "100")
        result["rate_100"] = {
            "p50_ms": rt["tick_latency_ms"]["p50"], "p99_ms": rt["tick_latency_ms"]["p99"],
            "max_ms": rt["tick_latency_ms"]["max"], "missed_deadlines": rt["missed_deadlines"],
            "ticks": rt["ticks"], "ticks_per_s": rt["ticks_per_s"],
        }  # fmt: skip
        print("== real time: approximate, N = 4, --rate 100, T = 5 s")
        print(json.dumps(result["rate_100"]))
        # Bytes where every vehicle keeps the same neighbourhood: hovering stacks (--speed 0;
        # the crossing makes each vehicle pass under all C columns of the other layers, so its
        # communication set grows with C, in simulate as in fly).
        hover = {}
        for n in (4, 16):
            h = median_run(args.repeat, n, "approximate", 1.0, "--speed", "0")
            hover[n] = {
                "bytes_per_vehicle_tick": h["bytes_per_vehicle_tick"],
                "zv_messages_per_vehicle_tick": h["per_vehicle_tick"]["zv"]["messages"],
                "simulate_messages_per_vehicle_step": simulate(n, "approximate", 1.0,
                                                               "--speed", "0")[1],
            }  # fmt: skip
        result["hover"] = hover
        print("== approximate, hovering stacks (--speed 0), T = 1 s: bytes per vehicle-tick")
        print(json.dumps(hover))
        by = {(x["controller"], x["n"]): x for x in rows}
        acc = {
            "rate100_p99_le_10ms": rt["tick_latency_ms"]["p99"] <= 10.0,
            "rate100_no_missed": rt["missed_deadlines"] == 0,
            "n16_ge_50_ticks_per_s": by[("approximate", 16)]["ticks_per_s"] >= 50.0,
            "approx_bytes_flat_4_to_16_hover": hover[16]["bytes_per_vehicle_tick"]
            <= hover[4]["bytes_per_vehicle_tick"] * 1.05,
            "approx_bytes_follow_comm_set_crossing": all(
                abs(x["zv_messages_per_vehicle_tick"] - x["simulate_messages_per_vehicle_step"])
                <= 0.1 * x["simulate_messages_per_vehicle_step"] + 0.05
                for x in rows
                if x["controller"] == "approximate"
            ),
        }
        result["acceptance"] = acc
        result["median_of"] = args.repeat
        print("== acceptance")
        for k, v in acc.items():
            print(f"{k}: {'pass' if v else 'FAIL'}")
        out = ROOT / "benchmarks" / "results" / "runtime.json"
        out.write_text(json.dumps(result, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")
    print(
        f"== median ticks/s of all points: {statistics.median(x['ticks_per_s'] for x in rows):.1f}"
    )


if __name__ == "__main__":
    main()
