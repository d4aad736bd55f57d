"""The ``flatswarm`` command: a thin stateful shell over the pure library.

Exit codes:

* 0 success;
* 1 ``reproduce`` ran but missed an acceptance bound (nothing else exits 1);
* 2 bad input: one line on stderr, ``flatswarm: error: ...``, naming the field or option, no
  traceback. This includes an unusable ``--out`` folder or scenario file, an output that
  cannot be written (a full or closed standard output: ``cannot write to standard output``)
  and other failures of the environment (``OS error: <reason>: <file>``, e.g. a full disk);
* 3 a run left the model's valid region (thrust ≤ 0, vehicles meeting in altitude, divergence),
  or, for ``fly``, a flight failed (a vehicle died at start-up, or died unasked during the run),
  one line ``flatswarm: run failed: ...``;
* 4 an internal error, i.e. a bug: one line ``flatswarm: internal error: <type>: <message>``;
* 130 interrupted (Ctrl-C).

Every line written to stderr is escaped onto one line and capped at ``MESSAGE_LIMIT`` characters;
output is written with ``errors="backslashreplace"``, so any locale can show it.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import stat
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any, TextIO

from ._errors import FlatswarmError

#: Longest line the command writes to stderr [characters].
MESSAGE_LIMIT = 500
#: Longest quoted command-line value in a message [characters].
QUOTE_LIMIT = 80
#: Most vehicles ``flatswarm demo`` takes (it prints one line per vehicle).
DEMO_MAX_VEHICLES = 100
#: The files ``reproduce`` writes into ``--out``, checked before it runs. Kept in step with
#: ``experiments/_reproduce.py`` (tests/test_cli.py compares the two).
REPRODUCE_OUTPUTS = (
    "results.json",
    "fig2_downwash.png",
    "fig3_error.png",
    "fig4_trajectories.png",
    "fig5_sweep.png",
    "crossing.gif",
    "crossing_torque.gif",
)


#: The files ``simulate --out`` writes.
SIMULATE_OUTPUTS = ("result.json", "result.png")


class _StdoutError(Exception):
    """Writing to standard output failed (full disk, closed pipe)."""

    def __init__(self, exc: BaseException) -> None:
        super().__init__(_reason(exc))


def _escape(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _one_line(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` with line breaks and control characters escaped, capped at ``limit``."""
    text = _escape(text[: 2 * limit])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _q(text: str) -> str:
    """A command-line value quoted for a message: repr-escaped, capped at ``QUOTE_LIMIT`` by
    cutting out its middle (a path keeps its start and its file name)."""
    if len(text) > 2 * QUOTE_LIMIT:
        text = text[:QUOTE_LIMIT] + text[-QUOTE_LIMIT:]
        cut = True
    else:
        cut = False
    s = _escape(repr(text))
    if not cut and len(s) <= QUOTE_LIMIT:
        return s
    half = (QUOTE_LIMIT - 3) // 2
    return s[:half] + "..." + s[-half:]


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    try:
        return str(exc) or type(exc).__name__
    except Exception:
        return type(exc).__name__


def _silence(stream: TextIO) -> None:
    """Point a broken stream's descriptor at /dev/null, so that the interpreter's final flush
    succeeds instead of printing 'Exception ignored ...'."""
    try:
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):
        return
    try:
        os.dup2(null, fd)
    except OSError:
        pass
    finally:
        os.close(null)


def _say(text: str) -> None:
    """One line on stderr; a broken stderr is silenced, never raised."""
    try:
        sys.stderr.write(_one_line(text) + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        _silence(sys.stderr)


def _out(text: str) -> None:
    """One line on stdout; a failure becomes :class:`_StdoutError`."""
    try:
        print(text)
    except (OSError, ValueError) as exc:  # ValueError: stdout closed
        raise _StdoutError(exc) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        _say(f"flatswarm: error: {message}")
        raise SystemExit(2)

    def _print_message(self, message: str, file: Any = None) -> None:
        # argparse ignores a failed write; a failed --help on stdout must be reported.
        if not message:
            return
        stream = file or sys.stderr
        try:
            stream.write(message)
        except (OSError, ValueError) as exc:
            if stream is sys.stdout:
                raise _StdoutError(exc) from None


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {_q(text)}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {_q(text)}")
    return v


def _demo_vehicles(text: str) -> int:
    try:
        n = int(text) if len(text) <= 20 else 0
    except ValueError:
        n = 0
    if not 1 <= n <= DEMO_MAX_VEHICLES:
        raise argparse.ArgumentTypeError(
            f"must be an integer in [1, {DEMO_MAX_VEHICLES}], got {_q(text)}"
        )
    return n


def _output_folder(text: str, names: tuple[str, ...] = REPRODUCE_OUTPUTS) -> Path:
    """``--out`` made and checked before anything runs: a writable folder in which none of
    ``names`` (default ``REPRODUCE_OUTPUTS``) is taken by a folder or an unwritable file."""
    if text == "":
        raise FlatswarmError("argument --out: must not be empty")
    name, p = _q(text), Path(text)
    try:
        exists_elsewise = p.exists() and not p.is_dir()
        if not exists_elsewise:
            p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlatswarmError(
            f"argument --out: cannot create folder {name}: {_reason(exc)}"
        ) from None
    except ValueError as exc:  # an embedded NUL
        raise FlatswarmError(f"argument --out: {name} is not a valid path: {exc}") from None
    if exists_elsewise:
        raise FlatswarmError(f"argument --out: {name} exists and is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flatswarm-write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise FlatswarmError(
            f"argument --out: folder {name} is not writable: {_reason(exc)}"
        ) from None
    for fname in names:
        target = p / fname
        try:
            st = os.stat(target)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise FlatswarmError(
                f"argument --out: cannot use '{fname}' in {name}: {_reason(exc)}"
            ) from None
        if stat.S_ISDIR(st.st_mode):
            raise FlatswarmError(
                f"argument --out: '{fname}' in {name} is a folder; reproduce writes that file"
            )
        if not stat.S_ISREG(st.st_mode):
            raise FlatswarmError(
                f"argument --out: '{fname}' in {name} is not a regular file; "
                "reproduce writes that file"
            )
        try:
            with open(target, "ab"):  # neither truncates nor changes it
                pass
        except OSError as exc:
            raise FlatswarmError(
                f"argument --out: existing file '{fname}' in {name} is not writable: {_reason(exc)}"
            ) from None
    return p


def _cmd_reproduce(args: argparse.Namespace) -> int:
    out = _output_folder(args.out)
    from .experiments import reproduce

    res = reproduce(out, quick=args.quick, progress=not args.no_progress)
    ok = all(res["acceptance"].values())
    if args.all:
        ok = _studies(out, quick=args.quick, log=None if args.no_progress else _say) and ok
    return 0 if ok else 1


def _studies(out: Path, *, quick: bool, log: Any) -> bool:
    """``reproduce --all``: the NMPC comparison and both studies, each in its own folder.
    True if the comparison met its acceptance bounds."""
    from .experiments._compare import compare, format_compare, plot_compare
    from .experiments._gains import format_gains, plot_gains, run_gains
    from .experiments._robustness import format_robustness, plot_robustness, run_robustness

    wanted = (("compare", COMPARE_OUTPUTS), *STUDY_OUTPUTS.items())
    folders = {name: _output_folder(str(out / name), names) for name, names in wanted}
    cmp = compare(log=log)
    (folders["compare"] / "compare.json").write_text(json.dumps(cmp, indent=1))
    plot_compare(cmp, folders["compare"] / "compare.png")
    gains = run_gains(quick=quick, progress=log)
    (folders["gains"] / "results.json").write_text(json.dumps(gains, indent=1))
    plot_gains(gains, folders["gains"] / "gains.png")
    rob = run_robustness(quick=quick, progress=log)
    (folders["robustness"] / "results.json").write_text(json.dumps(rob, indent=1))
    plot_robustness(rob, folders["robustness"])
    from .experiments._overtake import format_overtake, overtake_figures, run_overtake

    over, runs = run_overtake()
    folder = _output_folder(str(out / "overtake"), OVERTAKE_OUTPUTS)
    (folder / "results.json").write_text(json.dumps(over, indent=1))
    overtake_figures(folder, runs)
    texts = (format_compare(cmp), format_gains(gains), format_robustness(rob),
             format_overtake(over))  # fmt: skip
    for text in texts:
        for line in text.splitlines():
            _out(line)
    return all(cmp["acceptance"].values())


_SIM_FIELDS = {
    "vehicles": "vehicles",
    "controller": "controller",
    "cutoff": "cutoff",
    "speed": "speed",
    "duration": "duration",
    "rho": "rho",
    "measurement": "measurement",
    "torque": "torque",
    "columns": "columns",
    "spacing": "spacing",
    "column_spacing": "column_spacing",
    "stagger": "stagger",
    "plant_reach": "plant_reach",
    "capacity": "capacity",
    "ordering": "ordering",
}


def _reach(values: list[str]) -> str | tuple[float, float]:
    """``--plant-reach``: all, auto, or two numbers R_x R_y."""
    if len(values) == 1 and values[0] in ("all", "auto"):
        return values[0]
    if len(values) != 2:
        raise FlatswarmError(
            f"argument --plant-reach: expected 'all', 'auto' or two numbers RX RY, got "
            f"{' '.join(_q(v) for v in values[:3])}"
        )
    try:
        return (_finite(values[0]), _finite(values[1]))
    except argparse.ArgumentTypeError as exc:
        raise FlatswarmError(f"argument --plant-reach: {exc}") from None


#: Estimated run time [s] above which ``simulate`` shows a progress bar on stderr.
PROGRESS_AFTER_S = 10.0


def _scenario(args: argparse.Namespace) -> Any:
    """The scenario of ``simulate`` or ``fly``: the TOML file, overridden by the options."""
    from .experiments import Scenario

    given: dict[str, Any] = {}
    for opt, fld in _SIM_FIELDS.items():
        v = getattr(args, opt, None)
        if v is not None and v is not False:
            if opt == "cutoff":
                v = tuple(v)
            elif opt == "plant_reach":
                v = _reach(v)
            given[fld] = v
    if args.scenario is not None:
        return Scenario.from_toml(args.scenario, **given)
    return Scenario(**given)


def _add_timing(summary: dict[str, Any], timing: dict[str, float], wall: float, vs: int) -> None:
    """The JSON timing fields of ``simulate``: wall times, and µs per vehicle-step (vs of them)."""
    run = timing.get("run_s", 0.0)
    summary["wall_s"] = {"run": run, "compile": timing.get("compile_s", 0.0), "total": wall}
    summary["us_per_vehicle_step"] = 1e6 * run / vs
    summary["us_per_vehicle_step_all_in"] = 1e6 * wall / vs


#: ``simulate`` options that mean the same for the 3D crossing, by Scenario3D field.
_SIM3D_FIELDS = {
    "vehicles": "vehicles", "controller": "controller", "cutoff": "cutoff", "speed": "speed",
    "duration": "duration", "rho": "rho", "columns": "per_layer", "spacing": "layer_spacing",
    "column_spacing": "lane_spacing", "stagger": "stagger", "plant_reach": "plant_reach",
    "ordering": "ordering",
}  # fmt: skip


def _check_record_size(steps: int, n: int, r: int, m: int) -> None:
    """``--record`` refused up front when its series would exceed the simulator's limit."""
    from ._simulator import MAX_RECORD_BYTES, Record

    size = steps * Record(series=True).bytes_per_step(n, r, m, 2)
    if size > MAX_RECORD_BYTES:
        raise FlatswarmError(
            f"argument --record: {steps} steps of {n} vehicles need about "
            f"{size / 2**30:.1f} GiB of series (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB); "
            "leave out --record (the run then keeps its reductions only) or run fewer steps"
        )


def _simulate3d(args: argparse.Namespace) -> int:
    """``simulate --system quadrotor3d``: the 3D crossing, with the same JSON fields."""
    from .experiments._crossing3d import Scenario3D, simulate3d

    given: dict[str, Any] = {}
    for opt in _SIM_FIELDS:
        v = getattr(args, opt, None)
        if v is None or v is False:
            continue
        if opt not in _SIM3D_FIELDS:
            raise FlatswarmError(
                f"argument --{opt.replace('_', '-')}: not available with --system quadrotor3d"
            )
        if opt == "cutoff":
            v = tuple(v)
        elif opt == "plant_reach":
            v = _reach(v)
        given[_SIM3D_FIELDS[opt]] = v
    sc = Scenario3D.from_toml(args.scenario, **given) if args.scenario else Scenario3D(**given)
    if args.record:
        _check_record_size(sc.steps, sc.vehicles, 4, 4)
    out = _output_folder(args.out, SIMULATE_OUTPUTS) if args.out is not None else None
    import time

    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = simulate3d(sc, record=True if args.record else None)
    except FlatswarmError as exc:
        if args.json:
            _out(json.dumps({"error": str(exc), "scenario": sc.to_dict()}))
        _say(f"flatswarm: run failed: {exc}")
        return 3
    summary = res.summary()
    _add_timing(summary, res.result.timing, time.perf_counter() - start, sc.vehicles * sc.steps)
    if out is not None:
        (out / "result.json").write_text(json.dumps(summary))
        from .experiments._crossing3d import plot3d

        if res.result.has_series:
            plot3d(res, out / "result.png")
    if args.json:
        _out(json.dumps(summary))
    else:
        _out(
            f"{sc.controller} controller, 3D quadrotors, N={sc.vehicles}: e_pos = "
            f"{res.e_pos:.6f} m, e_max = {res.e_max:.6f} m"
        )
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ._cli_flight import setup_source, simulate_setup
    from .experiments import simulate

    if args.setup or args.set:
        setup_source(args)  # the options checked: --setup excludes the scenario's
        return simulate_setup(args)
    if args.system == "quadrotor3d":
        return _simulate3d(args)
    sc = _scenario(args)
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
        _check_record_size(sc.steps, sc.vehicles, 4, 2)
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
    if args.json:
        _out(json.dumps(summary))
    else:
        _out(
            f"{sc.controller} controller, N={sc.vehicles}, measurement={sc.measurement}: "
            f"e_pos = {res.e_pos:.6f} m, e_max = {res.e_max:.6f} m, "
            f"mean communication set = {res.mean_comm_set:.2f}"
        )
    return 0


def _dead_text(d: dict[str, Any]) -> str:
    killed = "" if d.get("killed_at_s") is None else f"killed at {d['killed_at_s']:g} s, "
    ms = d.get("detection_ms")
    after = "" if ms is None else f" ({ms:.0f} ms after the kill)"
    return f"vehicle {d['vehicle']} ({killed}removed at {d.get('detected_at_s', 0):g} s{after})"


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


#: The files ``compare --out`` writes.
COMPARE_OUTPUTS = ("compare.json", "compare.png")
#: The files ``study NAME --out`` writes, by study.
STUDY_OUTPUTS = {
    "gains": ("results.json", "gains.png"),
    "robustness": ("results.json", "robustness_noise.png", "robustness_mismatch.png",
                   "robustness_loss.png"),
}  # fmt: skip
#: The files ``reproduce --all`` writes into ``overtake/``.
OVERTAKE_OUTPUTS = ("results.json", "overtake_trajectories.png", "overtake_error.png",
                    "overtake.gif")  # fmt: skip
#: Most vehicles ``compare`` runs: the NMPC is centralized, its NLP grows like N² per stage.
COMPARE_MAX_VEHICLES = 64


def _positive_int(name: str, v: Any, most: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= most:
        raise FlatswarmError(f"argument {name}: must be an integer in [1, {most}], got {v!r}")
    return v


def _cmd_compare(args: argparse.Namespace) -> int:
    from .baselines import NMPCOptions
    from .experiments._compare import CompareSettings, compare, format_compare, plot_compare
    from .experiments._scenario import Scenario

    setup = None
    if args.setup or args.set:
        from ._cli_flight import setup_source

        given = [f"--{k}" for k in ("vehicles", "columns", "duration") if getattr(args, k)]
        if given:
            raise FlatswarmError(
                f"argument --setup: excludes {', '.join(given)} (the Setup says them)"
            )
        setup = setup_source(args).load()
    args.vehicles = 4 if args.vehicles is None else args.vehicles
    args.columns = 1 if args.columns is None else args.columns
    args.duration = 5.0 if args.duration is None else args.duration
    n = _positive_int("--vehicles", args.vehicles, COMPARE_MAX_VEHICLES)
    if isinstance(args.horizon, int) and args.horizon < 1:
        raise FlatswarmError(
            f"argument --horizon: must be an integer >= 1 steps, got {args.horizon}"
        )
    NMPCOptions(horizon=args.horizon, solver=args.solver)  # checked before anything runs
    st = CompareSettings(vehicles=n, columns=args.columns, horizon=args.horizon,
                         solver=args.solver, duration=args.duration)  # fmt: skip
    Scenario(vehicles=n, columns=args.columns, duration=args.duration)
    out = _output_folder(args.out, COMPARE_OUTPUTS) if args.out is not None else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = compare(st, setup=setup, log=None if args.quiet else _say)
    except FlatswarmError as exc:
        if args.json:
            _out(json.dumps({"error": str(exc)}))
        _say(f"flatswarm: run failed: {exc}")
        return 3
    if out is not None:
        (out / "compare.json").write_text(json.dumps(res, indent=1))
        plot_compare(res, out / "compare.png")
    if args.json:
        _out(json.dumps(res))
    else:
        for line in format_compare(res).splitlines():
            _out(line)
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    name = args.study
    out = _output_folder(args.out, STUDY_OUTPUTS[name]) if args.out is not None else None
    log = None if args.quiet else _say
    if name == "gains":
        from .experiments._gains import format_gains, plot_gains, run_gains

        qs = None
        if args.q is not None:
            for q in args.q:
                if not q > 0:
                    raise FlatswarmError(f"argument --q: LQR weights must be > 0, got {q:g}")
            qs = list(args.q)
        if args.loss is not None or args.sigma is not None:
            raise FlatswarmError("arguments --loss and --sigma belong to the robustness study")
        res = run_gains(q_values=qs, quick=args.quick, progress=log)
        text, plot = format_gains(res), lambda d: [plot_gains(res, d / "gains.png")]
    else:
        from .experiments._robustness import format_robustness, plot_robustness, run_robustness

        if args.q is not None:
            raise FlatswarmError("argument --q belongs to the gains study")
        kw: dict[str, Any] = {}
        if args.loss is not None:
            for p in args.loss:
                if not 0.0 <= p < 1.0:
                    raise FlatswarmError(f"argument --loss: must lie in [0, 1), got {p:g}")
            kw["losses"] = list(args.loss)
        if args.sigma is not None:
            for v in args.sigma:
                if not v >= 0:
                    raise FlatswarmError(f"argument --sigma: must be >= 0, got {v:g}")
            kw["sigmas"] = list(args.sigma)
        seeds = _positive_int("--seeds", args.seeds, 4096)
        res = run_robustness(quick=args.quick, seeds=seeds, progress=log, **kw)
        text, plot = format_robustness(res), lambda d: plot_robustness(res, d)
    if out is not None:
        (out / "results.json").write_text(json.dumps(res, indent=1))
        plot(out)
    if args.json:
        _out(json.dumps(res))
    else:
        for line in text.splitlines():
            _out(line)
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
    _out(f"planar quadrotors under exact downwash, N={n}: stages {net.stages}")
    _out(f"round trip |Φ(Λ(X)) − X| = {float(jnp.max(jnp.abs(X2 - X))):.2e}")
    for i in range(n):
        _out(f"  vehicle {i}: information set of Ψ = {net.information_set(i, 5, X)}")
    return 0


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
        help="also the NMPC comparison and the gains and robustness studies (minutes)",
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
                     help="plant downwash range: all, auto (default) or RX RY [m]")  # fmt: skip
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
    from ._cli_flight import add_setup_options

    add_setup_options(sim)
    sim.set_defaults(run=_cmd_simulate)

    from ._cli_flight import add_commands

    add_commands(sub, sim)

    cmp = sub.add_parser(
        "compare", help="flatness Nominal/Approximate/Exact against CasADi NMPC, side by side"
    )
    cmp.add_argument("--vehicles", type=int, help="number of vehicles N (default 4)")
    cmp.add_argument("--columns", type=int, help="columns C (default 1)")
    cmp.add_argument("--horizon", type=int, default=30, help="NMPC horizon H [steps] (default 30)")
    cmp.add_argument("--solver", choices=("ipopt", "sqp-rti"), default="ipopt",
                     help="NMPC solver (default ipopt)")  # fmt: skip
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
    stu.set_defaults(run=_cmd_study)

    demo = sub.add_parser("demo", help="evaluate the joint flat map on a quadrotor formation")
    demo.add_argument("--vehicles", type=_demo_vehicles, default=4,
                      help=f"vehicles N, 1 to {DEMO_MAX_VEHICLES} (default 4)")  # fmt: skip
    demo.set_defaults(run=_cmd_demo)
    return ap


def _robust_streams() -> None:
    """Write what the locale cannot encode as backslash escapes instead of failing."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError, TypeError, io.UnsupportedOperation):
                pass


def _stdout_broken() -> BaseException | None:
    """The error of flushing stdout, or None when it flushes."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError) as exc:
        return exc
    return None


def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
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
