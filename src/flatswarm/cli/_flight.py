"""The commands that fly: ``fly`` (one host), ``world``, ``vehicle`` and ``router`` (any number of
hosts). Each process rebuilds the flight's Setup from its source (:mod:`._source`) and compares
its digest.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError
from . import _common as _c
from ._source import SCENARIO_OPTIONS, load, setup_source

#: The files ``fly --out`` and ``world --out`` write.
FLY_OUTPUTS = ("flight.json", "trajectories.npz", "trajectories.mcap")


# -- fly and world ----------------------------------------------------------------------------
def add_flight_options(p: argparse.ArgumentParser) -> None:
    """How a flight runs: lockstep or real time, the faults, the world's endpoint."""
    p.add_argument(
        "--lockstep", action="store_true", help="advance when every input has arrived (the default)"
    )
    p.add_argument("--rate", type=_c._finite, metavar="HZ", help="real time at HZ ticks per second")
    p.add_argument(
        "--loss",
        type=_c._finite,
        default=0.0,
        metavar="P",
        help="drop each received (z, v) message with probability P (seeded)",
    )
    p.add_argument("--delay", type=_c._finite, default=0.0, metavar="MS",
                   help="(z, v) messages arrive MS milliseconds late")  # fmt: skip
    p.add_argument("--kill", action="append", metavar="I@T",
                   help="kill vehicle I at simulated time T [s] (repeatable)")  # fmt: skip
    p.add_argument(
        "--on-missing",
        choices=("hold", "drop"),
        default="hold",
        help="a missing neighbour: its last (z, v), or left out (default hold)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the loss (default 0)")
    p.add_argument("--router", action="store_true",
                   help="the world as a Zenoh router (default above 16 vehicles)")  # fmt: skip
    p.add_argument(
        "--tick-timeout",
        type=_c._finite,
        default=2.0,
        metavar="S",
        help="lockstep: most seconds a tick waits for its inputs (default 2)",
    )
    p.add_argument("--run-id", help="the run's key segment (default: random)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--out", help="folder for flight.json, trajectories.npz and .mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object on the last line")


def _options(args: argparse.Namespace, listen: str | None, router: bool | None) -> Any:
    from ..runtime import FlightOptions, parse_kill
    from ..runtime._transport import check_endpoint, check_run_id

    if args.lockstep and args.rate is not None:
        raise FlatswarmError("arguments --lockstep and --rate exclude each other")
    if listen is not None:
        check_endpoint(listen)
    if args.run_id is not None:
        check_run_id(args.run_id)
    return FlightOptions(
        rate=args.rate, loss=args.loss, delay_ms=args.delay, on_missing=args.on_missing,
        kills=tuple(parse_kill(k) for k in args.kill or ()), seed=args.seed,
        listen=listen, router=router, tick_timeout=args.tick_timeout, run_id=args.run_id,
        capacity=getattr(args, "capacity", None),
    )  # fmt: skip


def _report(args: argparse.Namespace, fly_it: Any, label: str) -> int:
    """Run a flight (``fly_it()``), print its outcome and write ``--out``."""
    from ..runtime import FlightError

    out = _c._output_folder(args.out, FLY_OUTPUTS) if args.out is not None else None
    try:
        res = fly_it()
    except FlightError as exc:
        if args.json:
            _c._out(json.dumps({"error": str(exc), **(exc.summary or {})}))
        _c._say(f"flatswarm: run failed: {exc}")
        return 3
    summary = res.summary()
    if out is not None:
        res.save(out)
    if args.json:
        _c._out(json.dumps(summary))
    else:
        lat = summary["tick_latency_ms"]
        p99 = "n/a" if lat["p99"] is None else f"{lat['p99']:.2f} ms"
        _c._out(
            f"{label}, N={summary['vehicles']}, {summary['mode']}: "
            f"e_pos = {res.e_pos:.6g}, {summary['ticks']} ticks at "
            f"{summary['ticks_per_s']:.0f} ticks/s, p99 tick {p99}, "
            f"{summary['bytes_per_vehicle_tick']:.0f} B per vehicle-tick, "
            f"{summary['missed_deadlines']} missed deadlines, dead: "
            + (", ".join(_c._dead_text(d) for d in summary["dead"]) or "none")
        )
    unplanned = summary["failed"]
    if unplanned:
        _c._say(f"flatswarm: run failed: vehicles {unplanned} died or exited unasked")
        return 3
    return 0


def cmd_fly(args: argparse.Namespace) -> int:
    from ..runtime import fly
    from ..runtime._world import prepare

    opts = _options(args, args.listen, True if args.router else None)
    setup = load(args)
    prepare(setup, opts, local=setup.n)  # bad input exits 2 before anything starts
    say = None if args.quiet else _c._say
    return _report(args, lambda: fly(setup, opts, progress=say), setup.name)


def cmd_world(args: argparse.Namespace) -> int:
    from ..runtime import run_world
    from ..runtime._world import prepare

    opts = _options(args, args.listen, True)
    setup = load(args)
    prepare(setup, opts, local=0)
    say = None if args.quiet else _c._say
    return _report(args, lambda: run_world(setup, opts, expect=args.expect, progress=say),
                   setup.name)  # fmt: skip


def cmd_vehicle(args: argparse.Namespace) -> int:
    """One OS process per ``--id``: in this process for one id, children for several."""
    from ..runtime import run_vehicle, vehicle_command
    from ..runtime._launcher import vehicle_env
    from ..runtime._transport import check_endpoint, check_run_id

    check_endpoint(args.connect, "--connect")
    if args.flight is not None:
        check_run_id(args.flight)
    ids = list(dict.fromkeys(args.id))
    if any(i < 0 for i in ids):
        raise FlatswarmError(f"argument --id: vehicle ids are >= 0, got {min(ids)}")
    source = setup_source(args)
    say = (lambda text: None) if args.quiet else _c._say
    if len(ids) == 1:
        return run_vehicle(source, ids[0], args.connect, run=args.flight, say=say)
    with tempfile.TemporaryDirectory(prefix="flatswarm-vehicles-") as tmp:
        src = Path(tmp) / "source.json"
        src.write_text(json.dumps(source.to_dict()))
        procs = [
            subprocess.Popen(
                vehicle_command(src, i, args.connect, run=args.flight),
                env=vehicle_env(),
                stdin=subprocess.DEVNULL,
            )
            for i in ids
        ]
        try:
            codes = [p.wait() for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    bad = [c for c in codes if c != 0]
    return max(bad, key=lambda c: (c == 3, c)) if bad else 0


def cmd_router(args: argparse.Namespace) -> int:
    from ..runtime import run_router

    return run_router(list(args.listen), list(args.connect or ()), say=_c._say)


def add_commands(sub: Any, sim: argparse.ArgumentParser) -> None:
    """``fly``, ``world``, ``vehicle`` and ``router``; ``sim`` lends its scenario options."""
    dests = (*SCENARIO_OPTIONS, "scenario", "system", "setup", "set", "disturbance_observer")
    source_opts = [a for a in sim._actions if a.dest in dests]

    def command(name: str, help: str, flight: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help)
        for a in source_opts:
            p._add_action(a)
        if flight:
            add_flight_options(p)
        return p

    fl = command("fly", "one process per vehicle over Zenoh, on this host: Algorithm 1 for real")
    fl.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="the world's Zenoh endpoint (default tcp/127.0.0.1:<free port>)",
    )
    fl.set_defaults(run=cmd_fly)

    wo = command("world", "the plant of a flight; vehicles connect from any host")
    wo.add_argument("--listen", metavar="ENDPOINT", required=True,
                    help="the world's Zenoh router endpoint, e.g. tcp/0.0.0.0:7447")  # fmt: skip
    wo.add_argument(
        "--expect",
        type=int,
        metavar="N",
        help="vehicles tick 0 waits for (default all; the rest are absent)",
    )
    wo.set_defaults(run=cmd_world)

    ve = command("vehicle", "one vehicle's process per --id, connecting to a world", flight=False)
    ve.add_argument("--id", type=int, action="append", required=True, metavar="I",
                    help="the vehicle's id (repeatable: one process each)")  # fmt: skip
    ve.add_argument("--connect", required=True, metavar="ENDPOINT",
                    help="a Zenoh router: the world's or this host's")  # fmt: skip
    ve.add_argument("--run", dest="flight", metavar="RUN",
                    help="the flight's run id (default: the one world that answers)")  # fmt: skip
    ve.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ve.set_defaults(run=cmd_vehicle)

    ro = sub.add_parser("router", help="a Zenoh router for this host's vehicles")
    ro.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                    help="endpoint to listen on (repeatable)")  # fmt: skip
    ro.add_argument("--connect", action="append", metavar="ENDPOINT",
                    help="another router to join, e.g. the world's (repeatable)")  # fmt: skip
    ro.set_defaults(run=cmd_router)
