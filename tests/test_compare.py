"""``flatswarm compare`` and the cost against N: the default baseline, the JSON line, the fit, the
figure, and ``reproduce --all`` running the sweep's quick form (timings: the benchmarks)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

from flatswarm import FlatswarmError
from flatswarm.baselines.nmpc import DEFAULT_SOLVER, SOLVERS
from flatswarm.cli import build_parser, main
from flatswarm.experiments import CompareSettings
from flatswarm.experiments import _compare_n as cn


def test_default_baseline_is_the_gauss_newton_rti() -> None:
    """The default of the API and of the CLI is the fastest admissible configuration of
    benchmarks/results/nmpc.json; every other solver stays selectable."""
    results = Path(__file__).parent.parent / "benchmarks" / "results" / "nmpc.json"
    assert json.loads(results.read_text())["default"] == DEFAULT_SOLVER == "sqp-rti-hpipm-gn"
    assert CompareSettings().solver == DEFAULT_SOLVER
    assert build_parser().parse_args(["compare"]).solver == DEFAULT_SOLVER
    assert build_parser().parse_args(["compare", "--solver", "ipopt"]).solver == "ipopt"
    assert "ipopt" in SOLVERS


def _rows(slopes: dict[str, float], ns: tuple[int, ...] = (4, 10, 16, 32)) -> list[dict[str, Any]]:
    return [{"vehicles": n, "controller": c, "ms_per_step_median": 0.3 * n**p}
            for c, p in slopes.items() for n in ns]  # fmt: skip


def test_exponents_are_the_log_log_slopes() -> None:
    got = cn.exponents(_rows({"flatness exact": 2.0, "nmpc exact": 3.25, "flat": 0.0}))
    assert list(got) == ["flatness exact", "nmpc exact", "flat"]
    assert got["flatness exact"] == pytest.approx(2.0, abs=1e-12)
    assert got["nmpc exact"] == pytest.approx(3.25, abs=1e-12)
    assert got["flat"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("vehicles", [[4], [4, 4], [1, 4], []])
def test_compare_n_needs_two_n(vehicles: list[int]) -> None:
    with pytest.raises(FlatswarmError, match="at least two distinct N >= 2"):
        cn.compare_n(vehicles)


def _result() -> dict[str, Any]:
    rows = []
    for n in (4, 10, 16, 32):
        for c, p, e in (("flatness exact", 2.0, 8e-6), ("flatness approximate", 1.0, 0.024),
                        ("nmpc exact", 3.0, 9e-6)):  # fmt: skip
            steps = 100 if (c == "nmpc exact" and n == 32) else 500
            rows.append({
                "vehicles": n, "columns": 1, "controller": c, "solver": None, "steps": steps,
                "e_pos": e, "e_max": 4 * e, "e_pos_nmpc_steps": e / 2,
                "ms_per_step_median": 1e-3 * n**p, "ms_per_step_p95": 2e-3 * n**p,
                "speed_ratio": n ** (p - 2.0), "solver_failures": 0, "build_s": None,
            })  # fmt: skip
    settings = {"columns": 1, "duration": 5.0, "dt": 0.01, "horizon": 30, "solver": DEFAULT_SOLVER}
    return {"rows": rows, "exponents": cn.exponents(rows), "settings": settings}


def test_format_and_plot_compare_n(tmp_path: Path) -> None:
    res = _result()
    text = cn.format_compare_n(res).splitlines()
    assert len(text) == 2 + 12 + 1
    assert text[-1] == ("log-log exponent of ms/step against N: flatness exact 2.00, "
                        "flatness approximate 1.00, nmpc exact 3.00")  # fmt: skip
    n32 = [line.split() for line in text if line.startswith("  32 nmpc")]
    assert n32 and n32[0][3] == "100" and n32[0][6] == "32.77"
    path = cn.plot_compare_n(res, tmp_path / "cost.png")
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] >= 800
        assert len(im.convert("L").getcolors(maxcolors=4096) or range(4097)) > 10


def test_compare_json_is_one_object_on_the_last_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """With --json stdout is the one line of the result object, whatever compare returns;
    the settings given on the command line reach it."""
    seen: list[CompareSettings] = []

    def fake(st: CompareSettings, **kw: Any) -> dict[str, Any]:
        seen.append(st)
        return {"rows": [{"controller": "nmpc", "solver": st.solver, "e_pos": 1.5e-6}],
                "settings": {"vehicles": st.vehicles}, "acceptance": {}}  # fmt: skip

    monkeypatch.setattr("flatswarm.experiments._compare.compare", fake)
    assert main(["compare", "--vehicles", "3", "--json", "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[-1])
    assert obj["rows"][0] == {"controller": "nmpc", "solver": DEFAULT_SOLVER, "e_pos": 1.5e-6}
    assert seen[0].vehicles == 3 and seen[0].solver == DEFAULT_SOLVER


class _Stop(Exception):
    pass


def test_reproduce_all_runs_the_quick_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``reproduce --all`` runs the cost against N in its quick form after the comparison;
    plain ``reproduce`` does not run it."""
    calls: list[str] = []
    ok = {"acceptance": {"a": True}}
    monkeypatch.setattr("flatswarm.experiments.reproduce",
                        lambda out, **kw: calls.append("paper") or ok)  # fmt: skip
    monkeypatch.setattr("flatswarm.experiments._compare.compare",
                        lambda **kw: calls.append("compare") or {"rows": []})  # fmt: skip
    monkeypatch.setattr("flatswarm.experiments._compare.plot_compare", lambda res, p: p)

    def sweep(**kw: Any) -> None:
        calls.append("sweep")
        assert kw.pop("log") is None and kw == cn.QUICK
        raise _Stop  # the studies after it are tested on their own

    monkeypatch.setattr("flatswarm.experiments._compare_n.compare_n", sweep)
    assert main(["reproduce", "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    assert calls == ["paper"]
    assert main(["reproduce", "--all", "--out", str(tmp_path / "b"), "--no-progress"]) == 4
    assert calls == ["paper", "paper", "compare", "sweep"]
    assert "internal error: _Stop" in capsys.readouterr().err
    assert (tmp_path / "b" / "compare" / "compare.json").is_file()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_compare_small_run(capsys: pytest.CaptureFixture[str]) -> None:
    """A small real comparison: the rows, their solver, the ratio and the acceptance keys."""
    args = ["compare", "--vehicles", "2", "--horizon", "5", "--duration", "0.2", "--json"]
    assert main([*args, "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out.splitlines()[-1])
    rows = {(r["controller"], r["model"]): r for r in res["rows"]}
    assert list(rows) == [("flatness", m) for m in ("nominal", "approximate", "exact")] + [
        ("nmpc", "exact"), ("nmpc", "nominal")]  # fmt: skip
    nm, fe = rows[("nmpc", "exact")], rows[("flatness", "exact")]
    assert nm["solver"] == DEFAULT_SOLVER == res["settings"]["solver"] and nm["steps"] == 20
    assert nm["solver_failures"] == 0 and fe["speed_ratio"] == 1.0
    ratio = res["nmpc_exact_over_flatness_exact"]["per_step"]
    assert ratio == pytest.approx(nm["ms_per_step_median"] / fe["ms_per_step_median"])
    assert ratio == pytest.approx(nm["speed_ratio"])
    assert set(res["acceptance"]) == {"nmpc_exact_e_pos_below_2e-5", "nmpc_exact_no_failed_solve",
                                      "flatness_exact_error_within_10x"}  # fmt: skip
    assert all(math.isfinite(r["e_pos"]) and r["e_pos"] > 0 for r in rows.values())
