"""Property-based fuzz of the command line and of scenario files.

Whatever the input, ``flatswarm.cli.main`` returns 0, 2 or 3 (1 is ``reproduce`` missing a bound,
4 an internal error: neither may come from input), writes at most one line on stderr when it
refuses (2) or a run fails (3), and never a traceback. The input layer is fuzzed with the
simulation and ``reproduce`` replaced by fast stand-ins; a few tiny real runs (T ≤ 0.05 s) check
that what the input layer accepts the simulator takes.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import tempfile
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from flatswarm import FlatswarmError
from flatswarm.cli import main
from flatswarm.experiments import Scenario
from flatswarm.experiments._scenario_size import budget

if importlib.util.find_spec("pytest_timeout") is not None:
    pytestmark = pytest.mark.timeout(120)

# Hypothesis caches under ./.hypothesis by default; keep the working tree clean.
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "flatswarm-hypothesis")

FIELDS = [
    "vehicles", "controller", "measurement", "cutoff", "speed", "duration", "dt", "rho",
    "torque", "spacing", "altitudes", "observer_bandwidth", "lqr_q", "lqr_r",
]  # fmt: skip
FAST = settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# -- values ----------------------------------------------------------------------------------

NUMBER_TEXT = st.sampled_from(
    ["nan", "-nan", "inf", "-inf", "1e400", "-1e400", "1e-400", "1e-300", "1e300", "0", "-0.0",
     "0x10", "1_000", "", " ", "1e18", "1e-9", "4", "0.05", "0.01", "2.5", "1,5", "٣", "１"]
)  # fmt: skip
NUMBERS = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, 1, 2, 3, 4, -1, 10**9, 10**18, 2**63, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e-300, 1e300, 5e-324, 1e-9, 1e-6, 0.01, 0.02, 0.05, 2.5, 1e8, 1e-8]),
)
TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=30) | st.sampled_from(
    ["exact", "approximate", "nominal", "model", "sensor", "a\nb", "δ̄", "\x00"]
)
SCALARS = st.one_of(NUMBERS, TEXT, st.booleans())
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(TEXT, inner, max_size=3),
    max_leaves=12,
)
KEYS = st.sampled_from([*FIELDS, "scenario", "wings", "a\nb", "ü", "", "vehicles "]) | TEXT


def _pos(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


#: Values each field may take, so that a good share of the generated files are valid.
PLAUSIBLE: dict[str, st.SearchStrategy[Any]] = {
    "vehicles": st.integers(1, 6),
    "controller": st.sampled_from(["exact", "approximate", "nominal"]),
    "measurement": st.sampled_from(["model", "sensor"]),
    "cutoff": st.lists(_pos(0.01, 10), min_size=2, max_size=2),
    "speed": _pos(0, 10),
    "duration": st.sampled_from([0.01, 0.05, 0.3, 1.0, 2.5, 5.0, 1e4]),
    "dt": st.sampled_from([0.01, 0.005, 0.001, 0.1, 1e-6]),
    "rho": _pos(0, 200),
    "torque": st.booleans(),
    "spacing": _pos(0, 5),
    "altitudes": st.lists(_pos(-10, 10), max_size=6).map(lambda a: sorted(a, reverse=True)),
    "observer_bandwidth": _pos(0.1, 200),
    "lqr_q": _pos(1e-3, 1e3),
    "lqr_r": _pos(1e-3, 1e3),
}


@st.composite
def fields_and_values(draw: st.DrawFn) -> dict[str, Any]:
    """Mostly known fields with plausible values, some with arbitrary ones, some unknown keys."""
    out: dict[str, Any] = {}
    keys = draw(st.lists(st.sampled_from(FIELDS), max_size=6, unique=True))
    if draw(st.integers(0, 3)) == 0:
        keys.append(draw(KEYS))
    for key in keys:
        good = PLAUSIBLE.get(key)
        out[key] = draw(good) if good is not None and draw(st.integers(0, 3)) else draw(VALUES)
    return out


def _toml_str(v: str) -> str:
    """A TOML basic string (JSON's escapes, minus its surrogate pairs and a raw DEL)."""
    return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml_str(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


@st.composite
def toml_text(draw: st.DrawFn) -> str:
    """A scenario file: mostly key = value lines (some in a [scenario] table), sometimes garbage
    or deep nesting."""
    kind = draw(st.integers(0, 9))
    if kind == 0:
        return draw(st.text(max_size=200))
    if kind == 1:
        depth = draw(st.sampled_from([10, 100, 600, 3000]))
        open_, close = draw(st.sampled_from([("[", "]"), ("{a = ", "}")]))
        return "cutoff = " + open_ * depth + "1" + close * depth + "\n"
    pairs = draw(fields_and_values())
    lines = [f"{_toml_str(k)} = {_toml_value(v)}" for k, v in pairs.items()]
    if kind == 2:
        return "[scenario]\n" + "\n".join(lines) + "\n"
    if kind == 3 and lines:
        cut = draw(st.integers(0, len(lines)))
        return "\n".join(lines[:cut]) + "\n[scenario]\n" + "\n".join(lines[cut:]) + "\n"
    return "\n".join(lines) + "\n"


# -- running main in-process ----------------------------------------------------------------


class _Timing:
    def __init__(self) -> None:
        self.timing = {"compile_s": 0.1, "run_s": 0.2}
        self.has_series = False


class _FakeResult:
    def __init__(self, sc: Scenario) -> None:
        self.scenario, self.e_pos, self.e_max, self.mean_comm_set = sc, 1e-4, 2e-4, 1.0
        self.result = _Timing()

    def summary(self) -> dict[str, Any]:
        return {"e_pos": self.e_pos, "e_max": self.e_max, "scenario": self.scenario.to_dict()}


def _fake_simulate(sc: Scenario, progress: Any = None, record: Any = None) -> _FakeResult:
    """Stands in for the simulator: whatever reaches it must be a valid, bounded scenario."""
    assert isinstance(sc, Scenario)
    if progress is not None:  # a long run reports progress; the stand-in says it is done
        progress(sc.steps, sc.steps)
    est = sc.estimate()
    assert est.steps <= 10**7 and est.memory_bytes <= budget()
    assert abs(est.steps * sc.dt - sc.duration) <= 1e-9 * sc.duration
    if sc.rho > 100:
        raise FlatswarmError("thrust of vehicle 1 reached -1 N <= 0 at t=0.01 s")
    return _FakeResult(sc)


def _fake_reproduce(out: Path, **kw: Any) -> dict[str, Any]:
    assert out.is_dir()
    return {"acceptance": {"all": True}}


def _check(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    o, e = out.getvalue(), err.getvalue()
    event(f"exit {code}")
    assert code in (0, 2, 3), (argv, code, e)
    assert "Traceback" not in o + e
    if code in (2, 3):
        lines = e.splitlines()
        assert len(lines) == 1, (argv, e)
        assert lines[0].startswith("flatswarm: error:" if code == 2 else "flatswarm: run failed:")
        assert len(lines[0]) <= 500
    return code, o, e


@pytest.fixture
def fast() -> Any:
    with (
        mock.patch("flatswarm.experiments.simulate", _fake_simulate),
        mock.patch("flatswarm.experiments.reproduce", _fake_reproduce),
    ):
        yield


@FAST
@given(text=toml_text(), json_out=st.booleans())
def test_fuzz_scenario_files(tmp_path: Path, fast: None, text: str, json_out: bool) -> None:
    f = tmp_path / "fuzz.toml"
    f.write_text(text, encoding="utf-8")
    code, out, _ = _check(["simulate", "--scenario", str(f), *(["--json"] if json_out else [])])
    if code == 0 and json_out:
        json.loads(out.splitlines()[-1])


OPTION_VALUES = st.one_of(NUMBER_TEXT, TEXT, st.integers(-(10**20), 10**20).map(str))
SIM_OPTIONS = {
    "--vehicles": "vehicles",
    "--controller": "controller",
    "--speed": "speed",
    "--duration": "duration",
    "--rho": "rho",
    "--measurement": "measurement",
    "--cutoff": "cutoff",
}


@st.composite
def simulate_argv(draw: st.DrawFn) -> list[str]:
    argv = ["simulate"]
    for opt in draw(st.lists(st.sampled_from(sorted(SIM_OPTIONS)), max_size=5)):
        good = PLAUSIBLE[SIM_OPTIONS[opt]]
        if draw(st.booleans()):
            v = draw(good)
            argv += [opt, *map(str, v if isinstance(v, list) else [v])]
        else:
            argv += [opt, *(draw(OPTION_VALUES) for _ in range(2 if opt == "--cutoff" else 1))]
    argv += draw(st.lists(st.sampled_from(["--torque", "--json", "--bogus", "-x", "--"])))
    return argv


@FAST
@given(argv=simulate_argv())
def test_fuzz_simulate_options(fast: None, argv: list[str]) -> None:
    _check(argv)


@st.composite
def out_path(draw: st.DrawFn, base: Path) -> str:
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(st.sampled_from(["", "/dev/null", "/dev/zero/x", "/proc/self", "\x00"]))
    if kind == 1:
        return str(base / ("n" * draw(st.integers(200, 5000))))
    name = draw(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), min_size=1))
    name = name.replace("/", "_").replace("\x00", "_")
    if name in (".", ".."):
        name = "_"
    return str(base / name)


@settings(
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_fuzz_reproduce_and_demo(tmp_path: Path, fast: None, data: st.DataObject) -> None:
    base = tmp_path / "out"
    base.mkdir(exist_ok=True)
    if data.draw(st.booleans()):
        (base / "clash").mkdir(exist_ok=True)
        (base / "clash" / data.draw(st.sampled_from(["results.json", "fig3_error.png"]))).mkdir(
            exist_ok=True
        )
        assert _check(["reproduce", "--out", str(base / "clash")])[0] == 2
    _check(["reproduce", "--out", data.draw(out_path(base)), "--no-progress"])
    # demo runs the real flat map, so only values it must refuse
    bad = st.one_of(
        st.integers(max_value=0), st.integers(min_value=101), st.sampled_from(["", "x", "1e3"])
    )
    code, _, _ = _check(["demo", "--vehicles", str(data.draw(bad))])
    assert code == 2


TINY = st.fixed_dictionaries(
    {
        "vehicles": st.integers(1, 3),
        "controller": st.sampled_from(["exact", "approximate", "nominal"]),
        "measurement": st.sampled_from(["model", "sensor"]),
        "duration": st.sampled_from([0.01, 0.02, 0.05]),
        "speed": st.sampled_from([0.0, 1.0, 100.0]),
        "rho": st.sampled_from([0.0, 1.0, 1000.0]),
        "torque": st.booleans(),
        "lqr_q": st.sampled_from([1e-8, 100.0, 1e8]),
        "lqr_r": st.sampled_from([1e-8, 1.0, 1e8]),
        "observer_bandwidth": st.sampled_from([1.0, 20.0, 100.0]),
        "spacing": st.sampled_from([0.01, 1.0, 1000.0]),
    }
)


@settings(
    max_examples=3,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(fields=TINY)
def test_fuzz_tiny_real_runs(tmp_path: Path, fields: dict[str, Any]) -> None:
    """A few real closed loops of at most 5 steps: accepted input runs (0) or fails cleanly (3)."""
    f = tmp_path / "tiny.toml"
    f.write_text("".join(f"{k} = {_toml_value(v)}\n" for k, v in fields.items()))
    code, out, _ = _check(["simulate", "--json", "--scenario", str(f)])
    if code == 0:
        assert json.loads(out.splitlines()[-1])["scenario"] == Scenario(**fields).to_dict()
