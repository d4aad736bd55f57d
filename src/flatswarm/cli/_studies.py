"""``flatswarm reproduce``, ``compare`` and ``study``: the paper, the studies, their files."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError
from ._common import (
    _out,
    _output_folder,
    _positive_int,
    _say,
)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    out = _output_folder(args.out)
    from ..experiments import reproduce

    res = reproduce(out, quick=args.quick, progress=not args.no_progress)
    ok = all(res["acceptance"].values())
    if args.all:
        ok = _studies(out, quick=args.quick, log=None if args.no_progress else _say) and ok
    return 0 if ok else 1


def _studies(out: Path, *, quick: bool, log: Any) -> bool:
    """``reproduce --all``: the NMPC comparison (and its cost against N, in the quick form) and
    both studies, each in its own folder. True if the comparison met its acceptance bounds."""
    from ..experiments._compare import compare, format_compare, plot_compare
    from ..experiments._compare_n import QUICK, compare_n, format_compare_n, plot_compare_n
    from ..experiments._gains import format_gains, plot_gains, run_gains
    from ..experiments._robustness import format_robustness, plot_robustness, run_robustness

    wanted = (("compare", COMPARE_OUTPUTS + COST_VS_N_OUTPUTS), *STUDY_OUTPUTS.items())
    folders = {name: _output_folder(str(out / name), names) for name, names in wanted}
    cmp = compare(log=log)
    (folders["compare"] / "compare.json").write_text(json.dumps(cmp, indent=1))
    plot_compare(cmp, folders["compare"] / "compare.png")
    # The full sweep to N = 32 takes most of an hour (benchmarks/bench_compare_n.py).
    cost = compare_n(**QUICK, log=log)  # type: ignore[arg-type]
    (folders["compare"] / "cost_vs_n.json").write_text(json.dumps(cost, indent=1))
    plot_compare_n(cost, folders["compare"] / "cost_vs_n.png")
    gains = run_gains(quick=quick, progress=log)
    (folders["gains"] / "results.json").write_text(json.dumps(gains, indent=1))
    plot_gains(gains, folders["gains"] / "gains.png")
    rob = run_robustness(quick=quick, progress=log)
    (folders["robustness"] / "results.json").write_text(json.dumps(rob, indent=1))
    plot_robustness(rob, folders["robustness"])
    from ..experiments._overtake import format_overtake, overtake_figures, run_overtake

    over, runs = run_overtake()
    folder = _output_folder(str(out / "overtake"), OVERTAKE_OUTPUTS)
    (folder / "results.json").write_text(json.dumps(over, indent=1))
    overtake_figures(folder, runs)
    texts = (format_compare(cmp), format_compare_n(cost), format_gains(gains),
             format_robustness(rob), format_overtake(over))  # fmt: skip
    for text in texts:
        for line in text.splitlines():
            _out(line)
    return all(cmp["acceptance"].values())


#: The files ``compare --out`` writes.
COMPARE_OUTPUTS = ("compare.json", "compare.png")
#: The files of the cost against N that ``reproduce --all`` adds to ``compare/``.
COST_VS_N_OUTPUTS = ("cost_vs_n.json", "cost_vs_n.png")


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


def _cmd_compare(args: argparse.Namespace) -> int:
    from ..baselines import NMPCOptions
    from ..experiments._compare import CompareSettings, compare, format_compare, plot_compare
    from ..experiments._scenario import Scenario

    setup = None
    if args.setup or args.set:
        from ._source import setup_source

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


def _study_setup(args: argparse.Namespace) -> Any:
    """The Setup ``--setup``/``--set`` name for a study (None without them), loaded before any
    output folder is made, so that a bad factory exits 2 with one line."""
    if not (args.setup or args.set):
        return None
    from ._source import setup_source  # with --disturbance-observer: the observed factory

    return setup_source(args).load()


def _cmd_study(args: argparse.Namespace) -> int:
    name = args.study
    setup = _study_setup(args)
    sc = None
    if setup is None and args.disturbance_observer is not None:
        from ..experiments import Scenario

        sc = Scenario(disturbance_observer=args.disturbance_observer)
    out = _output_folder(args.out, STUDY_OUTPUTS[name]) if args.out is not None else None
    log = None if args.quiet else _say
    if name == "gains":
        from ..experiments._gains import format_gains, plot_gains, run_gains

        qs = None
        if args.q is not None:
            for q in args.q:
                if not q > 0:
                    raise FlatswarmError(f"argument --q: LQR weights must be > 0, got {q:g}")
            qs = list(args.q)
        if args.loss is not None or args.sigma is not None:
            raise FlatswarmError("arguments --loss and --sigma belong to the robustness study")
        res = run_gains(sc, q_values=qs, quick=args.quick, progress=log, setup=setup)
        text, plot = format_gains(res), lambda d: [plot_gains(res, d / "gains.png")]
    else:
        from ..experiments._robustness import format_robustness, plot_robustness, run_robustness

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
        res = run_robustness(sc, quick=args.quick, seeds=seeds, progress=log, setup=setup, **kw)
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
