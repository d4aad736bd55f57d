"""Runtime benchmark: ``flatswarm fly`` (one OS process per vehicle over Zenoh) against N.

For N = 4, 8, 16 in 4 layers of N/4 columns (the same layer density: each vehicle has the same
neighbours), exact and approximate, lockstep, T = 2 s (200 ticks): ticks per second, tick
latency p50/p99 (world's measurement out → last input in), bytes and messages per vehicle-tick
(as received, every kind), start-up time, and the CPU a vehicle and the world spend per tick.
Then real time: one column of N = 10 at ``--rate 100`` for T = 10 s, exact and approximate (p99
tick and missed deadlines); N = 32 approximate in lockstep (ticks per second and the peak
resident memory of a vehicle and of the world); approximate N = 4 at ``--rate 100`` for T = 5 s.
And the vectorized simulator on the same scenarios (``simulate --json``, its loop's µs per
vehicle-step), so the table prints the runtime's per-tick cost as a ratio of the simulator's.

Acceptance (runtime issues): N = 16 approximate lockstep ≥ 100 ticks per second; N = 10 at
``--rate 100``, exact and approximate: no missed deadline and p99 tick ≤ 10 ms; N = 32
approximate flies to its end; N = 4, --rate 100, approximate: p99 tick ≤ 10 ms and no missed
deadline; approximate bytes per vehicle-tick do not grow from N = 4 to N = 16. The last is
checked on hovering stacks (``--speed 0``), where every vehicle keeps the same neighbours: in the
crossing, each vehicle passes under all C columns of the other layers, so its communication set
grows with C in ``simulate`` too; there the check is that fly's (z, v) messages per vehicle-tick
equal simulate's communication set (within 10 %).

Run: ``.venv/bin/python benchmarks/bench_runtime.py [--quick] [--repeat R] [--goals]`` (quick:
N = 3 approximate for 0.5 s, no rate run; goals: only the three goal points, each run R times
side by side, with every run's figures printed). Each point is a fresh ``fly`` command; with
``--repeat`` the median of R runs is printed (and the spread: min and max). Writes
``benchmarks/results/runtime.json`` (not with --quick).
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


def fly(n: int, controller: str, duration: float, *extra: str, columns: int | None = None
        ) -> dict[str, Any]:  # fmt: skip
    cols = max(1, n // 4) if columns is None else columns
    cmd = [
        sys.executable, "-m", "flatswarm", "fly", "--vehicles", str(n),
        "--columns", str(cols), "--controller", controller,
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


def median_run(repeat: int, *args: Any, **kw: Any) -> dict[str, Any]:
    runs = [fly(*args, **kw) for _ in range(repeat)]
    runs.sort(key=lambda r: r["ticks_per_s"])
    return runs[len(runs) // 2]


def load() -> float:
    """The machine's 1-minute load average (the runs share it with whatever else runs)."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")


def brief(r: dict[str, Any]) -> dict[str, Any]:
    """The figures of one run that the goals are about."""
    lat, w = r["tick_latency_ms"], r["world"]
    return {
        "ticks_per_s": r["ticks_per_s"], "ticks": r["ticks"], "p50_ms": lat["p50"],
        "p99_ms": lat["p99"], "missed_deadlines": r["missed_deadlines"],
        "vehicle_cpu_ms_per_tick": r["vehicle_cpu_ms_per_tick"]["mean"],
        "world_cpu_ms_per_tick": w["cpu_ms_per_tick"], "vehicle_phases_ms": r["vehicle_phases_ms"],
        "vehicle_rss_mib": r["vehicle_rss_mib"]["max"], "world_rss_mib": w.get("rss_mib"),
        "lockstep_complete": r["lockstep_complete"], "dead": len(r["dead"]),
    }  # fmt: skip


def spread(runs: list[dict[str, Any]], key: str) -> dict[str, float | None]:
    vals = [x[key] for x in runs if x[key] is not None]
    if not vals:
        return {"median": None, "min": None, "max": None}
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}


#: The goal points: (name, N, controller, duration, extra fly arguments, columns).
GOALS: list[tuple[str, int, str, float, tuple[str, ...], int | None]] = [
    ("n16_approximate_lockstep", 16, "approximate", 2.0, (), 4),
    ("n10_exact_rate100", 10, "exact", 10.0, ("--rate", "100"), 1),
    ("n10_approximate_rate100", 10, "approximate", 10.0, ("--rate", "100"), 1),
    ("n32_approximate_lockstep", 32, "approximate", 2.0, (), 4),
]


def goals(repeat: int) -> dict[str, Any]:
    """Each goal point ``repeat`` times, the points interleaved (round after round), so that
    the machine's load falls on all of them alike."""
    runs: dict[str, list[dict[str, Any]]] = {g[0]: [] for g in GOALS}
    for k in range(repeat):
        for name, n, controller, duration, extra, cols in GOALS:
            before = load()
            x = brief(fly(n, controller, duration, *extra, columns=cols))
            x["load_before"] = before
            runs[name].append(x)
            print(f"round {k + 1} {name}: " + json.dumps(
                {key: (round(v, 2) if isinstance(v, float) else v) for key, v in x.items()}
            ), flush=True)  # fmt: skip
    out: dict[str, Any] = {}
    for name, xs in runs.items():
        out[name] = {
            "runs": xs,
            **{key: spread(xs, key) for key in ("ticks_per_s", "p99_ms", "missed_deadlines",
                                                "vehicle_cpu_ms_per_tick", "vehicle_rss_mib",
                                                "world_rss_mib")},
        }  # fmt: skip
    t16 = out["n16_approximate_lockstep"]["ticks_per_s"]["median"]
    out["acceptance"] = {
        "n16_median_ge_100_ticks_per_s": t16 is not None and t16 >= 100.0,
        **{
            f"{name}_no_missed_and_p99_le_10ms_every_run": all(
                x["missed_deadlines"] == 0 and x["p99_ms"] is not None and x["p99_ms"] <= 10.0
                for x in out[name]["runs"]
            )
            for name in ("n10_exact_rate100", "n10_approximate_rate100")
        },
        "n32_flies_to_the_end_every_run": all(
            x["ticks"] == 200 and x["dead"] == 0 for x in out["n32_approximate_lockstep"]["runs"]
        ),
    }
    out["median_of"] = repeat
    return out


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
    ap.add_argument("--goals", action="store_true", help="only the goal points, --repeat times")
    args = ap.parse_args()
    if args.goals:
        res = goals(args.repeat)
        print("== goals: median [min, max] over", args.repeat, "runs")
        for name, _, _, _, _, _ in GOALS:
            g = res[name]
            print(name, {k: g[k] for k in ("ticks_per_s", "p99_ms", "missed_deadlines",
                                           "vehicle_rss_mib", "world_rss_mib")})  # fmt: skip
        for k, v in res["acceptance"].items():
            print(f"{k}: {'pass' if v else 'FAIL'}")
        out = ROOT / "benchmarks" / "results" / "runtime_goals.json"
        out.write_text(json.dumps(res, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")
        return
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
        print("== goal points (N = 16 lockstep, N = 10 at --rate 100, N = 32 lockstep)")
        result["goals"] = goals(args.repeat)
        by = {(x["controller"], x["n"]): x for x in rows}
        acc = {
            **result["goals"]["acceptance"],
            "rate100_p99_le_10ms": rt["tick_latency_ms"]["p99"] <= 10.0,
            "rate100_no_missed": rt["missed_deadlines"] == 0,
            "n16_ge_100_ticks_per_s": by[("approximate", 16)]["ticks_per_s"] >= 100.0,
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
