"""The parser and the entry point: every command's options, and the exit codes of the package
docstring."""

from __future__ import annotations

import argparse
import sys

from .._errors import FlatswarmError
from .._extras import missing_extra
from ._common import (
    DEMO_MAX_VEHICLES,
    _demo_vehicles,
    _finite,
    _Parser,
    _q,
    _reason,
    _robust_streams,
    _say,
    _silence,
    _stdout_broken,
    _StdoutError,
)
from ._simulate import _cmd_demo, _cmd_simulate
from ._studies import _cmd_compare, _cmd_reproduce, _cmd_study


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``flatswarm`` command."""
    ap = _Parser(prog="flatswarm", description="Distributed flatness-based control of swarms.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser("reproduce", help="the paper's table, sweep, figures and animations")
    rep.add_argument("--out", default="results", help="output folder (default: results/)")
    rep.add_argument("--quick", action="store_true", help="fewer sweep points (for tests)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    rep.add_argument(
        "--all", action="store_true",
        help="also the NMPC comparison (with its cost against N, quick form) and the gains and "
        "robustness studies (minutes)",
    )  # fmt: skip
    rep.set_defaults(run=_cmd_reproduce)

    sim = sub.add_parser("simulate", help="one closed-loop run: the crossing scenario or --setup")
    sim.add_argument("--vehicles", type=int, help="number of vehicles N (default 4)")
    sim.add_argument("--controller", choices=("exact", "approximate", "nominal"),
                     help="coupling model of the controller (default exact)")  # fmt: skip
    sim.add_argument("--cutoff", nargs=2, type=_finite, metavar=("DX", "DY"),
                     help="approximate cut-off box δ̄ [m] (default 0.5 2.5)")  # fmt: skip
    sim.add_argument("--speed", type=_finite, help="speed v [m/s] (default 1)")
    sim.add_argument("--duration", type=_finite, help="duration T [s] (default 5)")
    sim.add_argument("--rho", type=_finite, help="air density [kg/m^3] (default 1.0)")
    sim.add_argument("--measurement", choices=("model", "sensor"),
                     help="flat-state measurement (default model)")  # fmt: skip
    sim.add_argument("--torque", action="store_true", help="apply the downwash drag torque")
    sim.add_argument("--columns", type=int, help="columns C of the formation (default 1)")
    sim.add_argument("--spacing", type=_finite, help="layer spacing [m] (default 1)")
    sim.add_argument("--column-spacing", type=_finite, help="column spacing [m] (default 1)")
    sim.add_argument("--stagger", type=_finite,
                     help="altitude step between columns [m] (default 0.01)")  # fmt: skip
    sim.add_argument("--plant-reach", nargs="+", metavar="RX_RY",
                     help="plant downwash range: all, auto (default: all up to 256 vehicles, "
                          "else far; 3D: truncated), far (near lists + particle-mesh far field), "
                          "truncated (near lists only), or RX RY [m]")  # fmt: skip
    sim.add_argument(
        "--capacity",
        type=int,
        help="fixed neighbour-list capacity (default: sized, rerun on overflow)",
    )
    sim.add_argument("--ordering", choices=("index", "altitude"),
                     help="exact model's order: fixed index (default) or re-derived by altitude "
                     "at every step")  # fmt: skip
    sim.add_argument("--record", action="store_true",
                     help="keep the full time series (default: only when small)")  # fmt: skip
    sim.add_argument("--out", help="folder for result.json (and result.png with series)")
    sim.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    sim.add_argument("--scenario", help="TOML file with the same fields (options override it)")
    sim.add_argument("--system", choices=("planar", "quadrotor3d"),
                     help="planar quadrotors (default, the paper's) or 3D quadrotors")  # fmt: skip
    from ._source import add_observer_option, add_setup_options

    add_observer_option(sim)
    add_setup_options(sim)
    sim.set_defaults(run=_cmd_simulate)

    from ._flight import add_commands

    add_commands(sub, sim)
    from ._processes import add_process_options, cmd_simulate

    add_process_options(sim)  # after fly borrows the scenario options: these are simulate's
    sim.set_defaults(run=cmd_simulate)

    cmp = sub.add_parser(
        "compare", help="flatness Nominal/Approximate/Exact against CasADi NMPC, side by side"
    )
    cmp.add_argument("--vehicles", type=int, help="number of vehicles N (default 4)")
    cmp.add_argument("--columns", type=int, help="columns C (default 1)")
    cmp.add_argument("--horizon", type=int, default=30, help="NMPC horizon H [steps] (default 30)")
    from ..baselines.nmpc import DEFAULT_SOLVER, SOLVERS

    cmp.add_argument("--solver", choices=SOLVERS, default=DEFAULT_SOLVER,
                     help=f"NMPC solver (default {DEFAULT_SOLVER}, the fastest within 2x of "
                     "converged IPOPT; see docs/comparisons.md)")  # fmt: skip
    cmp.add_argument("--duration", type=_finite, help="duration T [s] (default 5)")
    add_setup_options(cmp)
    cmp.add_argument("--quiet", action="store_true", help="no progress on stderr")
    cmp.add_argument("--out", help="folder for compare.json and compare.png")
    cmp.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    cmp.set_defaults(run=_cmd_compare)

    stu = sub.add_parser("study", help="the gain trade-off or the robustness Monte Carlo")
    stu.add_argument("study", choices=("gains", "robustness"), help="which study")
    stu.add_argument("--quick", action="store_true", help="fewer grid points")
    stu.add_argument("--q", nargs="+", type=_finite, help="gains: LQR weights q (Q = q·I, R = I)")
    stu.add_argument("--loss", nargs="+", type=_finite, help="robustness: loss rates in [0, 1)")
    stu.add_argument("--sigma", nargs="+", type=_finite, help="robustness: noise σ (SI units)")
    stu.add_argument("--seeds", type=int, default=64, help="robustness: seeds per point (64)")
    stu.add_argument("--quiet", action="store_true", help="no progress on stderr")
    stu.add_argument("--out", help="folder for results.json and the figures")
    stu.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    add_setup_options(stu)
    add_observer_option(stu)
    stu.set_defaults(run=_cmd_study)

    demo = sub.add_parser("demo", help="evaluate the joint flat map on a quadrotor formation")
    demo.add_argument("--vehicles", type=_demo_vehicles, default=4,
                      help=f"vehicles N, 1 to {DEMO_MAX_VEHICLES} (default 4)")  # fmt: skip
    demo.set_defaults(run=_cmd_demo)
    return ap


def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what --processes repeats
    return int(args.run(args))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flatswarm`` console script; returns the exit code (see module)."""
    _robust_streams()
    stdout_error: BaseException | None = None
    try:
        code = _run(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, already reported)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt:
        _say("flatswarm: interrupted")
        code = 130
    except _StdoutError as exc:
        stdout_error, code = exc, 2
    except FlatswarmError as exc:
        _say(f"flatswarm: error: {exc}")
        code = 2
    except OSError as exc:  # from the environment: a full disk under --out, stdout closed, ...
        stdout_error = exc if isinstance(exc, BrokenPipeError) else _stdout_broken()
        if stdout_error is None:
            where = f": {_q(str(exc.filename))}" if exc.filename else ""
            _say(f"flatswarm: error: OS error: {_reason(exc)}{where}")
        code = 2
    except Exception as exc:
        extra = missing_extra(exc)  # an optional dependency: its extra, in one line
        if extra is not None:
            _say(f"flatswarm: error: {extra}")
            code = 2
        else:
            _say(f"flatswarm: internal error: {type(exc).__name__}: {_reason(exc)}")
            code = 4
    if stdout_error is None:
        stdout_error = _stdout_broken()
    if stdout_error is not None:
        _silence(sys.stdout)
        _say(f"flatswarm: error: cannot write to standard output: {_reason(stdout_error)}")
        if code == 0:
            code = 2
    return code
