"""The ``flatswarm`` command: a thin stateful shell over the pure library.

Exit codes: 0 success; 1 ``reproduce`` ran but missed an acceptance bound; 2 bad input (one line
on stderr naming the field, no traceback); 3 a run left the model's valid region (thrust ≤ 0,
vehicles meeting in altitude, divergence), reported the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ._errors import FlatswarmError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"flatswarm: error: {message}\n")
        raise SystemExit(2)


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .experiments import reproduce

    res = reproduce(Path(args.out), quick=args.quick, progress=not args.no_progress)
    return 0 if all(res["acceptance"].values()) else 1


_SIM_FIELDS = {
    "vehicles": "vehicles",
    "controller": "controller",
    "cutoff": "cutoff",
    "speed": "speed",
    "duration": "duration",
    "rho": "rho",
    "measurement": "measurement",
    "torque": "torque",
}


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .experiments import Scenario, simulate

    given: dict[str, Any] = {}
    for opt, fld in _SIM_FIELDS.items():
        v = getattr(args, opt)
        if v is not None and v is not False:
            given[fld] = tuple(v) if opt == "cutoff" else v
    sc = Scenario.from_toml(args.scenario, **given) if args.scenario else Scenario(**given)
    try:
        res = simulate(sc)
    except FlatswarmError as exc:  # valid input, but the run left the model's domain
        if args.json:
            print(json.dumps({"error": str(exc), "scenario": sc.to_dict()}))
        sys.stderr.write(f"flatswarm: run failed: {exc}\n")
        return 3
    summary = res.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{sc.controller} controller, N={sc.vehicles}, measurement={sc.measurement}: "
            f"e_pos = {res.e_pos:.6f} m, e_max = {res.e_max:.6f} m, "
            f"mean communication set = {res.mean_comm_set:.2f}"
        )
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp

    from . import Network
    from .systems import downwash_coupling, planar_quadrotor

    n = args.vehicles
    net = Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    X = downwash_coupling().sampler(jax.random.PRNGKey(0), n)  # type: ignore[misc]
    Z = net.state_to_flat(X)
    X2, _ = net.flat_to_state(Z, jnp.zeros((n, 2)))
    print(f"planar quadrotors under exact downwash, N={n}: stages {net.stages}")
    print(f"round trip |Φ(Λ(X)) − X| = {float(jnp.max(jnp.abs(X2 - X))):.2e}")
    for i in range(n):
        print(f"  vehicle {i}: information set of Ψ = {net.information_set(i, 5, X)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``flatswarm`` command."""
    ap = _Parser(prog="flatswarm", description="Distributed flatness-based control of swarms.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser("reproduce", help="the paper's table, sweep, figures and animations")
    rep.add_argument("--out", default="results", help="output folder (default: results/)")
    rep.add_argument("--quick", action="store_true", help="fewer sweep points (for tests)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    rep.set_defaults(run=_cmd_reproduce)

    sim = sub.add_parser("simulate", help="one closed-loop run of the crossing scenario")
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
    sim.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    sim.add_argument("--scenario", help="TOML file with the same fields (options override it)")
    sim.set_defaults(run=_cmd_simulate)

    demo = sub.add_parser("demo", help="evaluate the joint flat map on a quadrotor formation")
    demo.add_argument("--vehicles", type=int, default=4, help="number of vehicles N (default 4)")
    demo.set_defaults(run=_cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flatswarm`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except FlatswarmError as exc:
        sys.stderr.write(f"flatswarm: error: {exc}\n")
        return 2
