"""The setup source every command shares, and ``simulate --setup``.

A setup source is a factory (``--setup PATH.py:NAME`` or ``package.module:NAME``, with
``--set KEY=VALUE`` keyword arguments) or the library's crossing scenario (``--scenario`` and the
scenario options). Either way a process turns it into a :class:`~flatswarm.SetupSource`, which
every other process of a flight rebuilds, and whose Setup digest they compare.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from .._errors import FlatswarmError
from . import _common as _c

#: The scenario options (their argparse dests).
SCENARIO_OPTIONS = (
    "vehicles", "controller", "cutoff", "speed", "duration", "rho", "measurement", "torque",
    "columns", "spacing", "column_spacing", "stagger", "plant_reach", "capacity", "ordering",
)  # fmt: skip


def add_setup_options(p: argparse.ArgumentParser) -> None:
    """``--setup`` and ``--set``: a user's Setup factory instead of the crossing scenario."""
    p.add_argument(
        "--setup", metavar="PATH.py:NAME",
        help="a factory returning a flatswarm Setup: PATH.py:NAME or package.module:NAME",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="keyword argument of the --setup factory (a TOML literal, else a string; repeatable)",
    )  # fmt: skip


def add_observer_option(p: argparse.ArgumentParser) -> None:
    """``--disturbance-observer BANDWIDTH``: with the scenario or a ``--setup`` factory alike."""
    p.add_argument(
        "--disturbance-observer", type=_c._finite, metavar="BANDWIDTH",
        help="add a flat-space disturbance observer of this bandwidth [rad/s] on every vehicle",
    )  # fmt: skip


def _given(args: argparse.Namespace) -> dict[str, Any]:
    out = {}
    bw = getattr(args, "disturbance_observer", None)
    if bw is not None:
        out["disturbance_observer"] = bw
    for opt in SCENARIO_OPTIONS:
        v = getattr(args, opt, None)
        if v is None or v is False:
            continue
        if opt == "cutoff":
            v = tuple(v)
        elif opt == "plant_reach":
            v = _c._reach(v)
        out[opt] = v
    return out


def setup_source(args: argparse.Namespace) -> Any:
    """The :class:`~flatswarm.SetupSource` the options name (see module); checked, unbuilt."""
    from ..simulation._factory import parse_set
    from ..simulation._setup import SetupSource

    given = _given(args)
    bw = given.pop("disturbance_observer", None)
    system = getattr(args, "system", None) or "planar"
    if getattr(args, "setup", None):
        extra = [f"--{k.replace('_', '-')}" for k in given]
        if getattr(args, "scenario", None):
            extra.insert(0, "--scenario")
        if system != "planar":
            extra.append("--system")
        if extra:
            raise FlatswarmError(
                f"argument --setup: excludes the scenario options ({', '.join(extra)}); pass "
                "the factory's arguments with --set KEY=VALUE"
            )
        if bw is not None:
            from ..experiments._setups import OBSERVED

            kw = {"setup": args.setup, "disturbance_observer": bw, "kwargs": parse_set(args.set)}
            return SetupSource(OBSERVED, kw)
        return SetupSource(args.setup, parse_set(args.set))
    if getattr(args, "set", None):
        raise FlatswarmError("argument --set: needs --setup (the factory it passes arguments to)")
    from ..experiments._setups import FACTORY

    return SetupSource(FACTORY, json.loads(json.dumps(scenario(args).to_dict())))


def scenario(args: argparse.Namespace) -> Any:
    """The crossing scenario the options name: the TOML file, overridden by the options."""
    from ..experiments import Scenario

    given = _given(args)
    if getattr(args, "system", None) is not None:  # absent: the file's system, else planar
        given["system"] = args.system
    if getattr(args, "scenario", None) is not None:
        return Scenario.from_toml(args.scenario, **given)
    return Scenario(**given)


def load(args: argparse.Namespace) -> Any:
    """The Setup the options name, built."""
    return setup_source(args).load()


# -- simulate --setup -------------------------------------------------------------------------
def simulate_setup(args: argparse.Namespace) -> int:
    """``simulate --setup``: a user's Setup through the simulator, the same JSON fields."""
    import time
    import warnings

    from ..simulation._simulator import simulate

    if args.record:
        raise FlatswarmError("argument --record: not available with --setup (a Setup records "
                             "its series when they are small)")  # fmt: skip
    out = _c._output_folder(args.out, _c.SIMULATE_OUTPUTS) if args.out is not None else None
    start = time.perf_counter()
    setup = load(args)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = simulate(setup)
    except FlatswarmError as exc:
        if args.json:
            _c._out(json.dumps({"error": str(exc), "setup": setup.describe()}))
        _c._say(f"flatswarm: run failed: {exc}")
        return 3
    summary = res.summary()
    _c._add_timing(summary, res.timing, time.perf_counter() - start, setup.n * setup.steps)
    summary["setup"] = setup.describe()
    if out is not None:
        res.save(out / "result.json")
        if res.has_series:
            fig = res.figure(f"{setup.name}: e_pos = {res.e_pos:.3g}")
            fig.savefig(out / "result.png", dpi=110)
            _c._save_log(res, out)
    if args.json:
        _c._out(json.dumps(summary))
    else:
        _c._out(f"{setup.name}, N={setup.n}: e_pos = {res.e_pos:.6g}, e_max = {res.e_max:.6g}")
    return 0
