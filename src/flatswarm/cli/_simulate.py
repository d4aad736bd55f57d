"""``flatswarm simulate`` and ``flatswarm demo``: the scenario from the options or a TOML file."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from typing import Any

from .._errors import FlatswarmError
from ._common import (
    PROGRESS_AFTER_S,
    SIMULATE_OUTPUTS,
    _add_timing,
    _check_record_size,
    _comm_text,
    _isatty,
    _out,
    _output_folder,
    _save_log,
    _say,
)
from ._source import scenario


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ..experiments import simulate
    from ._source import setup_source, simulate_setup

    if args.setup or args.set:
        setup_source(args)  # the options checked: --setup excludes the scenario's
        return simulate_setup(args)
    sc = scenario(args)
    progress = None
    # A long run reports its progress on stderr, when that is a terminal: a log or a pipe gets
    # only the one-line outcome.
    if sc.estimate().seconds > PROGRESS_AFTER_S and _isatty(sys.stderr):
        from tqdm import tqdm

        bar = tqdm(total=sc.steps, desc="simulate", unit="step", file=sys.stderr)

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

    import time

    out = _output_folder(args.out, SIMULATE_OUTPUTS) if args.out is not None else None
    if args.record:
        _check_record_size(sc.steps, sc.vehicles, 4, sc.vehicle.outputs)
    start = time.perf_counter()
    kwargs: dict[str, Any] = {}
    if progress is not None:
        kwargs["progress"] = progress
    if args.record:
        kwargs["record"] = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the run's checks report instead
            res = simulate(sc, **kwargs)
        if progress is not None:
            bar.close()
    except FlatswarmError as exc:  # valid input, but the run left the model's domain
        if args.json:
            _out(json.dumps({"error": str(exc), "scenario": sc.to_dict()}))
        _say(f"flatswarm: run failed: {exc}")
        return 3
    wall = time.perf_counter() - start
    summary = res.summary()
    _add_timing(summary, res.result.timing, wall, sc.vehicles * sc.steps)
    if out is not None:
        res.save(out / "result.json")
        if res.result.has_series:
            res.plot(out / "result.png")
            _save_log(res.result, out)
    if args.json:
        _out(json.dumps(summary))
    else:
        _out(
            f"{sc.controller} controller, {sc.vehicle.label}, N={sc.vehicles}, "
            f"measurement={sc.measurement}: "
            f"e_pos = {res.e_pos:.6f} m, e_max = {res.e_max:.6f} m, "
            f"mean communication set = {_comm_text(res.mean_comm_set)}"
            + _far_text(summary.get("far_field"))
        )
    return 0


def _far_text(far: dict[str, Any] | None) -> str:
    """The far field's mesh, where the plant had one (its cell may have been widened)."""
    if far is None:
        return ""
    (hx, hy), (mx, my) = far["cell_m"], far["mesh"]
    return f"; plant far field on a {mx} x {my} mesh of {hx:.3g} x {hy:.3g} m cells"


def _cmd_demo(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp

    from .. import Network
    from ..systems import downwash_coupling, planar_quadrotor

    n = args.vehicles
    net = Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    X = downwash_coupling().sampler(jax.random.PRNGKey(0), n, {})  # type: ignore[misc]
    Z = net.state_to_flat(X)
    X2, _ = net.flat_to_state(Z, jnp.zeros((n, 2)))
    _out(f"planar quadrotors under exact downwash, N={n}: stages {net.stages}")
    _out(f"round trip |Φ(Λ(X)) − X| = {float(jnp.max(jnp.abs(X2 - X))):.2e}")
    for i in range(n):
        _out(f"  vehicle {i}: information set of Ψ = {net.information_set(i, 5, X)}")
    return 0
