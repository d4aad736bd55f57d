"""The command line: outputs, exit codes and messages."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flatswarm import FlatswarmError
from flatswarm.cli import main


def test_demo_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--vehicles", "3"]) == 0
    out = capsys.readouterr().out
    assert "vehicle 2: information set of Ψ = [0, 1, 2]" in out


def test_simulate_json(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["simulate", "--vehicles", "4", "--controller", "nominal", "--duration", "1", "--json"]
    assert main(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    obj = json.loads(last)
    assert {"e_pos", "e_max", "mean_comm_set"} <= set(obj)
    assert obj["mean_comm_set"] == 0.0
    assert 0 < obj["e_pos"] < obj["e_max"]


def test_simulate_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_text('vehicles = 3\ncontroller = "exact"\nduration = 0.5\n')
    assert main(["simulate", "--scenario", str(f), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert obj["scenario"]["vehicles"] == 3 and obj["e_pos"] < 1e-4


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--vehicles", "0"], "'vehicles'"),
        (["--controller", "pid"], "--controller"),
        (["--rho", "-1"], "'rho'"),
        (["--speed", "inf"], "--speed"),
        (["--duration", "-2"], "'duration'"),
        (["--cutoff", "0.5", "nan"], "--cutoff"),
        (["--scenario", "/no/such/file.toml"], "does not exist"),
    ],
)
def test_bad_input(args: list[str], field: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["simulate", *args]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err


def test_equal_altitude_scenario_rejected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "flat.toml"
    f.write_text("vehicles = 3\naltitudes = [2.0, 1.0, 1.0]\n")
    assert main(["simulate", "--scenario", str(f)]) == 2
    err = capsys.readouterr().err
    assert "'altitudes': vehicles 1 and 2 fly at the same altitude" in err
    f.write_text("vehicles = [3\n")
    assert main(["simulate", "--scenario", str(f)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_runtime_singularity_exit_three(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "close.toml"
    f.write_text("vehicles = 2\naltitudes = [1.01, 1.0]\nrho = 1000.0\nduration = 3.0\n")
    assert main(["simulate", "--scenario", str(f), "--json"]) == 3
    cap = capsys.readouterr()
    obj = json.loads(cap.out.strip().splitlines()[-1])
    assert "error" in obj and ("vehicle 1" in obj["error"] or "i=1" in obj["error"])
    assert cap.err.startswith("flatswarm: run failed:") and "Traceback" not in cap.err


def test_subprocess_exit_two_no_traceback() -> None:
    for args in (["simulate", "--vehicles", "-3"], ["demo", "--vehicles", "zero"]):
        proc = subprocess.run(
            [sys.executable, "-m", "flatswarm", *args], capture_output=True, text=True, check=False
        )
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        assert proc.stderr.startswith("flatswarm: error:")


# ---------------------------------------------------------------------------------------------
# Robustness against bad input, by class (issue: fuzz of ~560 inputs). Every refusal is one line
# on stderr, exit 2, before anything expensive runs.


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    """Run main(argv); assert exit 2 with one stderr line starting ``flatswarm: error:``."""
    code = main(argv)
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert code == 2, cap.err
    assert len(lines) == 1 and lines[0].startswith("flatswarm: error:"), cap.err
    assert "Traceback" not in cap.err + cap.out
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture
def no_reproduce(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Replace the expensive ``reproduce`` by a recorder: refusals must come before it runs."""
    calls: list[Path] = []

    def fake(out: Path, **kw: object) -> dict[str, object]:
        calls.append(out)
        return {"acceptance": {"all": True}}

    monkeypatch.setattr("flatswarm.experiments.reproduce", fake)
    return calls


def _out_cases(tmp: Path) -> list[tuple[str, str]]:
    afile = tmp / "afile"
    afile.write_text("x")
    taken = tmp / "taken"
    (taken / "fig2_downwash.png").mkdir(parents=True)
    taken2 = tmp / "taken2"
    (taken2 / "results.json").mkdir(parents=True)
    (tmp / "taken3").mkdir()
    os.mkfifo(tmp / "taken3" / "crossing.gif")
    return [
        ("", "must not be empty"),
        (str(afile), "exists and is not a folder"),
        (str(afile / "sub"), "cannot create folder"),
        (str(tmp / ("x" * 300)), "File name too long"),
        (str(taken), "'fig2_downwash.png' in"),
        (str(taken2), "'results.json' in"),
        (str(tmp / "taken3"), "'crossing.gif' in"),
        ("/dev/null", "exists and is not a folder"),
        (str(tmp / "nul\x00byte"), "not a valid path"),
    ]


def test_reproduce_out_refused_up_front(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_reproduce: list[Path]
) -> None:
    for out, needle in _out_cases(tmp_path):
        _refused(["reproduce", "--out", out, "--no-progress"], capsys, "--out", needle)
    assert no_reproduce == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_reproduce_out_not_writable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_reproduce: list[Path]
) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "results.json").write_text("{}")
    os.chmod(ro / "results.json", 0o444)
    _refused(["reproduce", "--out", str(ro)], capsys, "'results.json' in", "is not writable")
    os.chmod(ro, 0o555)
    try:
        _refused(["reproduce", "--out", str(ro)], capsys, "is not writable")
    finally:
        os.chmod(ro, 0o755)
    assert no_reproduce == []


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_reproduce_out_unwritable_system_folder(
    capsys: pytest.CaptureFixture[str], no_reproduce: list[Path]
) -> None:
    _refused(["reproduce", "--out", "/proc/self"], capsys, "'/proc/self' is not writable")
    assert no_reproduce == []


def test_reproduce_out_accepted_and_exit_codes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_reproduce: list[Path]
) -> None:
    out = tmp_path / "a" / "b"
    assert main(["reproduce", "--out", str(out), "--no-progress"]) == 0
    assert no_reproduce == [out] and out.is_dir() and list(out.iterdir()) == []  # probe removed
    (out / "results.json").write_text("{}")  # an earlier run's files are overwritten, fine
    assert main(["reproduce", "--out", str(out)]) == 0
    monkeypatch.setattr(
        "flatswarm.experiments.reproduce", lambda out, **kw: {"acceptance": {"a": False}}
    )
    assert main(["reproduce", "--out", str(out)]) == 1  # the one use of exit 1


def test_reproduce_outputs_match_the_writer() -> None:
    """cli.REPRODUCE_OUTPUTS lists exactly the files experiments/_reproduce.py writes."""
    import re

    import flatswarm.experiments._reproduce as rep
    from flatswarm.cli import REPRODUCE_OUTPUTS

    written = set(re.findall(r'out / "([^"]+)"', Path(rep.__file__).read_text()))
    assert written == set(REPRODUCE_OUTPUTS)


def test_estimate_and_size_limits(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.experiments import Scenario
    from flatswarm.experiments._scenario import MAX_STEPS, MEMORY_BUDGET

    est = Scenario().estimate()
    assert est.steps == 500 and 0 < est.memory_bytes < 1e6 and 0 < est.seconds < 1
    assert Scenario(vehicles=10).estimate().memory_bytes > est.memory_bytes
    t0 = time.perf_counter()
    err = _refused(["simulate", "--vehicles", "1000000000", "--json"], capsys, "'vehicles'")
    assert "GiB" in err and "budget" in err and "estimate" in err
    _refused(["simulate", "--duration", "1e18"], capsys, "'duration'", "'dt'", "steps")
    assert time.perf_counter() - t0 < 5  # refused at once, nothing allocated
    with pytest.raises(FlatswarmError, match="'vehicles'"):
        Scenario(vehicles=10**400)
    with pytest.raises(FlatswarmError, match="more than the limit"):
        Scenario(duration=2 * MAX_STEPS * 1e-6, dt=1e-6)
    with pytest.raises(FlatswarmError, match="'dt' must be >= 1e-06"):
        Scenario(dt=1e-9)
    big = Scenario(vehicles=1000)
    assert big.estimate().memory_bytes < MEMORY_BUDGET


def test_estimate_counts_the_far_field_mesh(monkeypatch: pytest.MonkeyPatch) -> None:
    """The far field's padded mesh is in the estimate, for the mesh the plant would lay over the
    run's extent along the reference; the budget is 80 % of the machine, at least 8 GiB."""
    from flatswarm.experiments import Scenario
    from flatswarm.experiments._reach import run_extent
    from flatswarm.experiments._scenario_size import (
        FAR_BYTES_PER_PADDED_CELL,
        MEMORY_BUDGET,
        budget,
        far_mesh_bytes,
    )  # fmt: skip
    from flatswarm.systems._farfield import mesh_plan

    for kw in ({"vehicles": 300, "columns": 10}, {"vehicles": 1000, "columns": 7, "duration": 2.0},
               {"vehicles": 2000, "columns": 40, "stagger": 0.002, "speed": 3.0}):  # fmt: skip
        sc = Scenario(spacing=2.0, column_spacing=2.0, controller="approximate", **kw)
        _, (Sx, Sy) = mesh_plan(run_extent(sc))
        assert far_mesh_bytes(sc) == FAR_BYTES_PER_PADDED_CELL * Sx * Sy > 0
        near = sc.with_(plant_reach="truncated")
        assert sc.estimate().memory_bytes - near.estimate().memory_bytes == far_mesh_bytes(sc)
        assert far_mesh_bytes(near) == 0.0
    # 10^6 in 1000 columns: the mesh coarsened to fit max_cells, 1.6 GB on top of the rest
    sc = Scenario(vehicles=10**6, columns=1000, spacing=2.0, column_spacing=2.0, stagger=0.0015,
                  controller="approximate")  # fmt: skip
    assert 1.5e9 < far_mesh_bytes(sc) < 1.7e9
    assert far_mesh_bytes(Scenario(system="quadrotor3d", vehicles=400)) == 0.0  # none in 3D
    assert budget() >= MEMORY_BUDGET
    import os

    monkeypatch.setattr(os, "sysconf", lambda name: {"SC_PAGE_SIZE": 4096}.get(name, 2**25))
    assert budget() == 0.8 * 4096 * 2**25  # 128 GiB: 102.4 GiB
    monkeypatch.setattr(os, "sysconf", lambda name: 1)
    assert budget() == MEMORY_BUDGET
    # a GPU host's 10^7 fits its budget; here, or on an 8 GiB one, the run is refused
    monkeypatch.setattr(os, "sysconf", lambda name: {"SC_PAGE_SIZE": 4096}.get(name, 2**25))
    big = {"vehicles": 10**7, "columns": 2500, "spacing": 2.0, "column_spacing": 2.0,
           "stagger": 0.0005, "plant_reach": "truncated", "controller": "approximate"}  # fmt: skip
    Scenario(**big)  # type: ignore[arg-type]
    monkeypatch.setattr(os, "sysconf", lambda name: 1)
    with pytest.raises(FlatswarmError, match=r"budget of 8 GiB \(80% of this machine"):
        Scenario(**big)  # type: ignore[arg-type]
    # more columns than vehicles, a climb, and layouts past float range: still an estimate
    wide = Scenario(vehicles=300, columns=100000, spacing=2.0, column_spacing=2.0,
                    plant_reach="far", stagger=0.0)  # fmt: skip
    _, (Sx, Sy) = mesh_plan(run_extent(wide))
    assert far_mesh_bytes(wide) == FAR_BYTES_PER_PADDED_CELL * Sx * Sy
    climb = Scenario(vehicles=40, columns=4, spacing=2.0, column_spacing=2.0, plant_reach="far",
                     climbs=((3, 100.0, 1.0, 4.0),), controller="approximate")  # fmt: skip
    _, (Sx, Sy) = mesh_plan(run_extent(climb))
    assert FAR_BYTES_PER_PADDED_CELL * Sx * Sy <= far_mesh_bytes(climb) <= 2.0 * 48 * Sx * Sy
    for kw in ({"vehicles": 10**307, "spacing": 1000.0}, {"vehicles": 10**308}):
        with pytest.raises(FlatswarmError, match="'vehicles'"):
            Scenario(plant_reach="far", **kw)  # type: ignore[arg-type]
    for alts in ("abc", 5, [1, "a", 2]):  # unchecked when check_time's message asks
        with pytest.raises(FlatswarmError):
            Scenario(vehicles=3, plant_reach="far", duration=1e5, dt=1e-3, speed=0.5,
                     altitudes=alts)  # type: ignore[arg-type]  # fmt: skip


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"lqr_q": 1e-300}, r"'lqr_q' must be >= 1e-08 \(allowed: \[1e-08, 1e\+08\]\)"),
        ({"lqr_r": 1e300}, r"'lqr_r' must be <= 1e\+08"),
        ({"observer_bandwidth": 1e300}, r"'observer_bandwidth' must be <= 1e\+06"),
        ({"observer_bandwidth": 200.0, "measurement": "sensor"}, r"<= 1/dt = 100"),
        ({"rho": 1e6}, r"'rho' must be <= 20000"),
        ({"cutoff": (0.5, 1e4)}, r"'cutoff' must be <= 1000"),
        ({"speed": 1e3}, r"'speed' must be <= 100"),
        ({"speed": 100.0, "duration": 5000.0}, r"'speed' .* and 'duration' .*: speed·duration"),
        ({"spacing": 1e9}, r"'spacing' must be <= 1000"),
        ({"altitudes": (1e9, 1.0, 0.5, 0.1)}, r"'altitudes' must be <= 10000"),
        ({"dt": 2.0, "duration": 4.0}, r"'dt' must be <= 1"),
        ({"vehicles": 3.0}, r"'vehicles' must be an integer"),
        ({"controller": ["exact"]}, r"'controller' must be one of"),
        ({"speed": 10**400}, r"'speed' must be finite, got <int of 1329 bits>"),
    ],
)
def test_numeric_ranges(changes: dict[str, object], match: str) -> None:
    from flatswarm.experiments import Scenario

    with pytest.raises(FlatswarmError, match=match):
        Scenario(**changes)  # type: ignore[arg-type]


def test_unexpected_errors_exit_four(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["simulate", "--duration", "0.05"]
    for exc in (RuntimeError("boom\nsecond line " + "x" * 5000), MemoryError(), KeyError("k")):

        def broken(sc: object, exc: BaseException = exc) -> None:
            raise exc

        monkeypatch.setattr("flatswarm.experiments.simulate", broken)
        assert main(args) == 4
        err = capsys.readouterr().err
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("flatswarm: internal error: ")
        assert type(exc).__name__ in lines[0] and len(lines[0]) <= 500

    def left_domain(sc: object) -> None:
        raise FlatswarmError("vehicle 1 reached the altitude of vehicle 0")

    monkeypatch.setattr("flatswarm.experiments.simulate", left_domain)
    assert main(args) == 3
    assert capsys.readouterr().err.startswith("flatswarm: run failed: vehicle 1")


@pytest.mark.timeout(60)
def test_scenario_file_kinds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (1 << 20) + "\nvehicles = 3\n")
    deep_arrays = tmp_path / "deep_arrays.toml"
    deep_arrays.write_text("cutoff = " + "[" * 5000 + "]" * 5000 + "\n")
    deep_tables = tmp_path / "deep_tables.toml"
    deep_tables.write_text("cutoff = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n")
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(b'controller = "\xe9"\n')
    newline = tmp_path / "new\nline.toml"
    key = tmp_path / "key.toml"
    key.write_text('"bad\\nkey" = 1\n')
    huge_int = tmp_path / "int.toml"
    huge_int.write_text("vehicles = " + "9" * 5000 + "\n")
    for path, needle in (
        ("/dev/zero", "is a device or special file, not a regular file"),
        (str(fifo), "is a FIFO, not a regular file"),
        (str(tmp_path), "is a directory, not a file"),
        (str(big), "more than the limit of 1048576"),
        (str(deep_arrays), "nested too deeply"),
        (str(deep_tables), "nested too deeply"),
        (str(latin1), "is not UTF-8 text"),
        (str(newline), "new\\nline.toml' does not exist"),
        (str(key), "unknown field(s) 'bad\\nkey'"),
        (str(huge_int), "is not valid TOML"),
        ("", "scenario file path is empty"),
    ):
        _refused(["simulate", "--scenario", path], capsys, "scenario file", needle)


def test_scenario_table_and_top_level(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.experiments import Scenario

    f = tmp_path / "s.toml"
    f.write_text("duration = 1.0\n[scenario]\nvehicles = 3\n")
    _refused(["simulate", "--scenario", str(f)], capsys, "top-level key 'duration'")
    f.write_text("vehicles = 2\n[scenario]\nvehicles = 3\n")
    _refused(["simulate", "--scenario", str(f)], capsys, "key 'vehicles' is given twice")
    f.write_text("[scenario]\nvehicles = 3\nduration = 1.0\n")
    assert Scenario.from_toml(f) == Scenario(vehicles=3, duration=1.0)


def test_dt_must_divide_duration(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.experiments import Scenario

    with pytest.raises(FlatswarmError, match=r"'dt' \(0.03\) must divide 'duration' \(0.05\)"):
        Scenario(duration=0.05, dt=0.03)
    _refused(["simulate", "--duration", "0.015"], capsys, "'dt' (0.01) must divide 'duration'")
    assert Scenario(duration=2.5).steps == 250 and Scenario(duration=0.05).steps == 5
    assert Scenario(duration=0.3, dt=0.1).steps == 3  # 0.3 / 0.1 = 2.9999999999999996


def test_huge_values_are_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.experiments import Scenario

    huge = "x\n" * 5_000_000
    for argv in (
        ["simulate", "--controller", huge],
        ["simulate", "--speed", huge],
        ["simulate", "--scenario", huge],
        ["simulate", huge],
        ["reproduce", "--out", huge],
    ):
        assert len(_refused(argv, capsys)) <= 500
    with pytest.raises(FlatswarmError) as exc:
        Scenario(controller=huge)  # type: ignore[arg-type]
    assert len(str(exc.value)) < 200 and "\n" not in str(exc.value)
    f = tmp_path / "s.toml"
    f.write_text(f'measurement = "{"y" * 900_000}"\n')
    assert len(_refused(["simulate", "--scenario", str(f)], capsys, "'measurement'")) < 250


def _subprocess(args: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        [sys.executable, "-m", "flatswarm", *args], text=True, check=False, timeout=120, **kw
    )


def test_ascii_locale_help() -> None:
    env = {**os.environ, "LC_ALL": "C", "PYTHONIOENCODING": "ascii"}
    for args in (["--help"], ["simulate", "--help"]):
        proc = _subprocess(args, env=env, capture_output=True)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr
        assert "usage: flatswarm" in proc.stdout
    assert "\\u03b4" in proc.stdout  # δ̄ written as an escape, not a crash


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("args", [["--help"], ["simulate", "--help"], ["demo", "--vehicles", "2"]])
def test_full_stdout(args: list[str]) -> None:
    with open("/dev/full", "w") as full:
        proc = _subprocess(args, stdout=full, stderr=subprocess.PIPE)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2, proc.stderr
    assert lines == ["flatswarm: error: cannot write to standard output: No space left on device"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["simulate", "--vehicles", "9" * 5000], "argument --vehicles: invalid int value"),
        (["simulate", "--vehicles", "-7"], "'vehicles' must be an integer >= 1"),
        (["simulate", "--vehicles", ""], "argument --vehicles"),
        (["simulate", "--speed", "nan"], "argument --speed: must be finite"),
        (["simulate", "--speed", "1e400"], "argument --speed: must be finite"),
        (["simulate", "--duration", "-inf"], "argument --duration"),
        (["simulate", "--cutoff", "1", "x\ny"], "argument --cutoff: not a number: 'x\\ny'"),
        (["simulate", "--cutoff", "1"], "--cutoff"),
        (["simulate", "--rho", "1e300"], "'rho' must be <= 20000"),
        (["simulate", "--bogus\nline"], "unrecognized arguments: --bogus\\nline"),
        (["demo", "--vehicles", "1000000000"], "argument --vehicles: must be an integer in [1,"),
        (["demo", "--vehicles", "0"], "argument --vehicles"),
        (["demo", "--vehicles", "-2"], "argument --vehicles"),
        ([], "required: command"),
        (["hover"], "invalid choice: 'hover'"),
    ],
)
def test_option_values(args: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    _refused(args, capsys, needle)


def test_environment_failures_exit_two(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def disk_full(out: Path, **kw: object) -> None:
        raise OSError(28, "No space left on device", str(out / "fig3_error.png"))

    monkeypatch.setattr("flatswarm.experiments.reproduce", disk_full)
    _refused(["reproduce", "--out", str(tmp_path)], capsys, "OS error: No space left on device")


def test_closed_stdout_pipe() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "flatswarm", "--help"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away before the command writes
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 2
    assert err.splitlines() == ["flatswarm: error: cannot write to standard output: Broken pipe"]
