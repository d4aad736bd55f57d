"""The per-vehicle runtime over Zenoh: layouts, validation, equivalence with simulate, faults.

The quick runs fly N = 3 (one process per vehicle); N = 4 and N = 8 are marked slow.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flatswarm import FlatswarmError
from flatswarm import simulate as fs_simulate
from flatswarm.cli import main
from flatswarm.experiments import Scenario, scenario_setup, simulate, simulate_cutoffs
from flatswarm.runtime import (
    FlightError,
    FlightOptions,
    Kind,
    Layouts,
    Rejected,
    decode,
    encode,
    fly,
    key,
    run_hash,
)
from flatswarm.runtime._exchange import lost
from flatswarm.runtime._messages import WORLD
from flatswarm.runtime._transport import free_endpoint
from flatswarm.systems import FarFieldOptions

LAY = Layouts(r=4, m=2, q=0, K=3)


def _vehicles_of(run: str) -> list[int]:
    """PIDs of live processes whose command line names this run (vehicles carry the run id)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().split()[2]
        except OSError:
            continue
        if b"flatswarm.runtime._vehicle" in cmd and run.encode() in cmd and state != "Z":
            out.append(int(d.name))
    return out


# -- messages --------------------------------------------------------------------------------
def test_layout_sizes_are_fixed_by_r_m_q_k() -> None:
    assert LAY.size(Kind.ZV) == 16 + 8 * (4 * 2 + 2)
    assert LAY.size(Kind.U) == 16 + 8 * 2
    assert LAY.size(Kind.MEAS) == 16 + 8 * 8 + 8 + 4 * 3
    assert LAY.size(Kind.MOCAP) == 16 + 8 + 4 * 3 + 8 * 3 * 8
    assert LAY.size(Kind.MOCAP, count=1) == 16 + 8 + 4 + 8 * 8  # sized by its members
    with_truth = Layouts(4, 2, 3, 3)
    assert with_truth.size(Kind.MEAS) == LAY.size(Kind.MEAS) + 8 * 3 * 2
    desc = LAY.describe()
    assert desc["zv"]["bytes"] == 96
    assert [f[0] for f in desc["zv"]["fields"]] == [
        "magic", "ver", "kind", "run", "sender", "tick", "z", "v",
    ]  # fmt: skip


def test_round_trip_and_every_rejection_reason() -> None:
    run = run_hash("abc")
    z, v = np.arange(8.0).reshape(4, 2), np.array([1.5, -2.0])
    data = encode(LAY, Kind.ZV, run, 2, 7, z=z, v=v)
    rec = decode(LAY, Kind.ZV, data, run=run, senders=range(5), expect_sender=2, n=5)
    assert int(rec["tick"]) == 7 and np.array_equal(rec["z"], z) and np.array_equal(rec["v"], v)

    def reason(blob: bytes, kind: Kind = Kind.ZV, sender: int | None = 2) -> str:
        with pytest.raises(Rejected) as e:
            decode(LAY, kind, blob, run=run, senders=range(5), expect_sender=sender, n=5)
        return e.value.reason

    assert reason(data[:-1]) == "size"
    assert reason(data + b"\0" * 1000) == "size"
    assert reason(b"\xff" + data[1:]) == "layout"
    assert reason(data, Kind.U) == "size"
    assert reason(encode(LAY, Kind.ZV, run_hash("other"), 2, 7, z=z, v=v)) == "run"
    assert reason(encode(LAY, Kind.ZV, run, 9, 7, z=z, v=v), sender=None) == "sender"
    assert reason(data, sender=3) == "sender"  # a vehicle speaks only under its own key
    assert reason(encode(LAY, Kind.ZV, run, 2, 7, z=z * np.nan, v=v)) == "nonfinite"
    bad = encode(LAY, Kind.MEAS, run, WORLD, 0, x=z, count=3, ids=[0, 1, 7])
    with pytest.raises(Rejected, match="members"):
        decode(LAY, Kind.MEAS, bad, run=run, senders=(WORLD,), expect_sender=None, n=5)
    xs = np.zeros((2, 4, 2))
    mocap = encode(LAY, Kind.MOCAP, run, WORLD, 0, count=2, ids=[1, 0], x=xs)
    rec = decode(LAY, Kind.MOCAP, mocap, run=run, senders=(WORLD,), expect_sender=None, n=5)
    assert list(rec["ids"]) == [1, 0] and rec["x"].shape == (2, 4, 2)
    for blob, why in [
        (mocap[:-8], "size"),  # shorter than its count says
        (mocap[:16] + (9).to_bytes(4, "little") + mocap[20:], "members"),  # count > K
        (mocap[:10], "size"),
    ]:
        with pytest.raises(Rejected, match=why):
            decode(LAY, Kind.MOCAP, blob, run=run, senders=(WORLD,), expect_sender=None, n=5)


def test_loss_is_seeded_and_has_its_rate() -> None:
    # pinned: the same seed drops the same messages on every machine and in every run
    assert [t for t in range(60) if lost(3, 1, 2, t, 0.1)] == [7, 10, 33, 36, 37, 39, 40]
    draws = [lost(3, i, j, t, 0.1) for i in range(4) for j in range(4) for t in range(500)]
    assert abs(np.mean(draws) - 0.1) < 0.01
    assert draws != [lost(4, i, j, t, 0.1) for i in range(4) for j in range(4) for t in range(500)]
    assert not any(lost(3, 0, 1, t, 0.0) for t in range(100))


def test_key_space() -> None:
    assert key("r1", 3, "zv") == "flatswarm/r1/3/zv"


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--loss", "1"], "argument --loss"),
        (["--loss", "-0.1"], "argument --loss"),
        (["--rate", "0"], "argument --rate"),
        (["--delay", "-1"], "argument --delay"),
        (["--kill", "9@1"], "vehicle 9 is not in 0..2"),
        (["--kill", "1@99"], "argument --kill: time 99.0"),
        (["--kill", "1@1"], "the start of the last tick"),
        (["--rate", "0.01"], "argument --rate"),
        (["--listen", "tcp/127.0.0.1:0"], "needs a port"),
        (["--kill", "1"], "VEHICLE@SECONDS"),
        (["--kill", "1@0.5", "--kill", "1@0.7"], "killed twice"),
        (["--listen", "nowhere"], "argument --listen"),
        (["--run-id", "a/b"], "run id"),
        (["--vehicles", "300"], "300 vehicle processes"),
        (["--set", "a=1"], "needs --setup"),
        (["--setup", "examples/your_own_network.py:setup"], "excludes the scenario options"),
        (["--lockstep", "--rate", "100"], "exclude each other"),
        (["--seed", "-1"], "argument --seed"),
        (["--tick-timeout", "0"], "argument --tick-timeout"),
    ],
)
def test_fly_bad_input_exits_two_with_one_line(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["fly", "--vehicles", "3", "--duration", "1"]
    assert main(base + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flatswarm: error:") and needle in err[0], err


def test_memory_is_checked_before_anything_starts() -> None:
    from flatswarm.runtime._checks import check_memory

    check_memory(16, 500, available=24 * 2**30)
    need = r"256 vehicle processes for 500 ticks need about 110.5 GiB \(440 MiB each\)"
    with pytest.raises(FlatswarmError, match=need):
        check_memory(256, 500, available=24 * 2**30)
    with pytest.raises(FlatswarmError, match=r"16 vehicle processes for 10000000 ticks"):
        check_memory(16, 10**7, available=24 * 2**30)  # what the flight keeps counts too


def test_options_validate() -> None:
    with pytest.raises(FlatswarmError, match="on-missing"):
        FlightOptions(on_missing="guess")
    with pytest.raises(FlatswarmError, match="vehicle 3"):
        fly(scenario_setup(Scenario(vehicles=3, duration=1.0)), FlightOptions(kills=((3, 0.5),)))


# -- flights -------------------------------------------------------------------------------
def _garbage(endpoint: str, run: str, seen: dict[str, Any], stop: threading.Event) -> None:
    """An outside Zenoh session: it observes the key space and, once the run is under way,
    publishes one round of malformed, oversized, stale, forged and unknown-sender messages."""
    import zenoh

    from flatswarm.runtime._transport import config

    session = None
    end = time.monotonic() + 120
    while session is None and time.monotonic() < end and not stop.is_set():
        try:
            session = zenoh.open(config("client", [], [endpoint]))
        except Exception:
            time.sleep(0.2)
    assert session is not None
    keys: set[str] = set()
    ticks: list[int] = []

    def watch(sample: Any) -> None:
        k = str(sample.key_expr)
        keys.add("/".join(k.split("/")[2:]))
        if k.endswith("/0/meas"):
            ticks.append(int.from_bytes(bytes(sample.payload.to_bytes())[12:16], "little"))

    sub = session.declare_subscriber(f"flatswarm/{run}/**", watch)
    while not stop.is_set() and not (ticks and max(ticks) >= 5):
        time.sleep(0.01)
    rh = run_hash(run)
    lay = Layouts(4, 2, 0, 1)  # any layout: the sizes below are wrong for the run anyway
    u_ok = encode(Layouts(4, 2, 0, 1), Kind.U, rh, 1, 10**6, u=[0.0, 0.0])  # a future tick
    sent = {
        # (key, payload): what each one must be rejected as
        (key(run, 1, "u"), b"garbage"): "size",
        (key(run, 1, "u"), b"\0" * 100_000): "size",
        (key(run, 1, "u"), b"\x00\x00" + u_ok[2:]): "layout",
        (key(run, 1, "u"), encode(lay, Kind.U, run_hash("x"), 1, 6, u=[0.0, 0.0])): "run",
        (key(run, "world", "u"), encode(lay, Kind.U, rh, 1, 6, u=[0.0, 0.0])): "sender",
        (key(run, 1, "u"), encode(lay, Kind.U, rh, 2, 6, u=[0.0, 0.0])): "sender",
        (key(run, 1, "u"), encode(lay, Kind.U, rh, 1, 6, u=[np.nan, 0.0])): "nonfinite",
        (key(run, 1, "u"), u_ok): "tick",
        (key(run, 0, "meas"), b"\x01" * 7): "size",
    }
    # received by several: the stop by all 3 vehicles, vehicle 0's (z, v) by 1 and 2 (its
    # descendants read it under exact downwash)
    stop_ok = encode(lay, Kind.STOP, rh, WORLD, 6)
    many = {
        (key(run, "world", "stop"), b"stop now"): ("size", 3),
        (key(run, "world", "stop"), encode(lay, Kind.STOP, run_hash("x"), WORLD, 6)): ("run", 3),
        (key(run, "world", "stop"), stop_ok[:3] + b"\x09" + stop_ok[4:]): ("layout", 3),
        (key(run, 0, "zv"), b"\xff" * 96): ("layout", 2),
        (key(run, 0, "zv"), b"\xff" * 95): ("size", 2),
    }
    if ticks and max(ticks) >= 5:
        for k, blob in [*sent, *many]:
            session.put(k, blob)
        seen["sent"] = list(sent.values()) + [r for r, n in many.values() for _ in range(n)]
    if "sent_event" in seen:
        seen["sent_event"].set()
    while not stop.is_set():
        time.sleep(0.02)
    sub.undeclare()
    session.close()
    seen["keys"] = keys


def test_fly_n3_matches_simulate_and_survives_garbage(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = Scenario(vehicles=3, controller="exact", duration=1.0)
    run, endpoint = f"t{os.getpid()}g", free_endpoint()
    sent_event = threading.Event()
    seen: dict[str, Any] = {"sent_event": sent_event}
    stop = threading.Event()
    # the world holds after tick 5's step, before tick 6's measurement (no deadline runs then),
    # until the garbage is out, then lets it drain: on a loaded machine the ticks left could
    # otherwise end before the vehicles read it (a CI run counted only the world's rejection)
    from flatswarm.runtime._program import Program

    world_tick = Program.world_tick

    def held(self: Program, X: Any, U: Any, alive: Any, k: int, *args: Any) -> Any:
        out = world_tick(self, X, U, alive, k, *args)
        if k == 5 and sent_event.wait(60):
            time.sleep(0.5)
        return out

    monkeypatch.setattr(Program, "world_tick", held)

    def garbage() -> None:
        try:
            _garbage(endpoint, run, seen, stop)
        finally:  # whatever happened, the world is not held for nothing
            sent_event.set()

    th = threading.Thread(target=garbage, daemon=True)
    th.start()
    try:
        res = fly(scenario_setup(sc), FlightOptions(run_id=run, listen=endpoint))
    finally:
        stop.set()
        th.join(30)
    assert "sent" in seen, "the outside session never saw the run start"
    ref = simulate(sc, record=True)
    assert res.states.shape == ref.states.shape == (100, 3, 4, 2)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert f"{res.e_pos:.6g}" == f"{ref.e_pos:.6g}"
    assert np.allclose(res.e_pos_per_vehicle, ref.e_pos_per_vehicle, rtol=1e-6)
    # every garbage message was dropped and counted under its reason, none trusted
    rejected: dict[str, int] = {}
    for kind in res.stats["messages"].values():
        for r, n in kind["rejected_by"].items():
            rejected[r] = rejected.get(r, 0) + n
    want: dict[str, int] = {}
    for r in seen["sent"]:
        want[r] = want.get(r, 0) + 1
    assert rejected == want
    assert res.stats["messages"]["meas"]["rejected"] == 1
    # the outside session observed the key space
    assert {"0/meas", "1/zv", "2/u"} <= seen["keys"]
    assert res.stats["missed_deadlines"] == 0 and res.stats["dead"] == []
    assert res.stats["lockstep_complete"] is True
    assert _vehicles_of(run) == []


def test_fly_n3_loss_and_kill() -> None:
    sc = Scenario(vehicles=3, controller="exact", duration=1.0)
    run, p = f"t{os.getpid()}k", 0.2
    res = fly(scenario_setup(sc), FlightOptions(run_id=run, loss=p, seed=5, kills=((2, 0.5),)))
    assert res.states.shape[0] == 100
    (dead,) = res.stats["dead"]
    assert dead["vehicle"] == 2 and dead["killed_at_s"] == 0.5
    assert 0.5 <= dead["detected_at_s"] <= 0.55 and dead["exit_code"] == -signal.SIGKILL
    assert np.isnan(res.errors[-1, 2]) and np.all(np.isfinite(res.errors[:, :2]))
    # the world froze the dead vehicle and removed it
    assert np.array_equal(res.states[-1, 2], res.states[60, 2])
    # the survivors' seeded drops, exactly (a dead vehicle's counters die with it): under exact
    # downwash a vehicle reads its ancestors, the vehicles above it, so of the survivors only
    # vehicle 1 receives anything: vehicle 0's (z, v), for 100 ticks
    expect = sum(lost(5, 1, 0, t, p) for t in range(100))
    assert res.stats["messages"]["zv"]["dropped"] == expect
    assert res.stats["events"]["held"] >= expect - 2  # hold: each drop but tick 0's held
    assert res.stats["failed"] == [] and _vehicles_of(run) == []
    assert np.all(np.isfinite(res.states[:, :2]))
    assert res.stats["lockstep_complete"] is False  # the drops were held


def test_fly_startup_failure_kills_everyone() -> None:
    sc = Scenario(vehicles=3, controller="approximate", duration=1.0)
    run = f"t{os.getpid()}s"
    start = time.monotonic()
    with pytest.raises(FlightError, match=r"vehicle 1 exited with code 1 .*fail_at_start"):
        fly(scenario_setup(sc), FlightOptions(run_id=run, extra={"fail_at_start": [1]}))
    assert time.monotonic() - start < 120
    assert _vehicles_of(run) == []


# -- slow: the equivalence set, faults and the launcher's death ----------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    ("controller", "n", "columns", "measurement"),
    [
        ("exact", 4, 1, "model"),
        ("approximate", 4, 1, "model"),
        ("nominal", 4, 1, "model"),
        ("approximate", 8, 2, "model"),
        ("approximate", 4, 1, "sensor"),
    ],
)
def test_fly_matches_simulate(controller: str, n: int, columns: int, measurement: str) -> None:
    sc = Scenario(vehicles=n, controller=controller, columns=columns, measurement=measurement)
    res = fly(scenario_setup(sc))
    ref = simulate(sc, record=True)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert f"{res.e_pos:.6g}" == f"{ref.e_pos:.6g}"


@pytest.mark.slow
@pytest.mark.parametrize("on_missing", ["hold", "drop"])
def test_fly_ten_percent_loss_costs_at_most_twice(on_missing: str) -> None:
    sc = Scenario(vehicles=8, controller="approximate", columns=2)
    clean = simulate(sc).e_pos
    res = fly(scenario_setup(sc), FlightOptions(loss=0.1, on_missing=on_missing, seed=1))
    zv, ev = res.stats["messages"]["zv"], res.stats["events"]
    assert 0.07 < zv["dropped"] / (zv["dropped"] + zv["received"]) < 0.13
    assert res.e_pos <= 2 * clean
    # each drop from a current member is held or left out (a few come from members that just
    # left, still subscribed for UNSUBSCRIBE_AFTER ticks)
    if on_missing == "hold":
        assert ev["held"] > 0.9 * zv["dropped"] and ev["left_out"] < 0.1 * zv["dropped"]
    else:
        assert ev["held"] == 0 and ev["left_out"] > 0.9 * zv["dropped"]


@pytest.mark.slow
def test_fly_delay_in_lockstep_changes_nothing_but_time() -> None:
    sc = Scenario(vehicles=4, controller="exact", duration=1.0)
    res = fly(scenario_setup(sc), FlightOptions(delay_ms=5.0))
    ref = simulate(sc, record=True)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert res.stats["tick_latency_ms"]["p50"] >= 5.0


@pytest.mark.slow
def test_fly_delay_past_the_deadline_is_late_in_real_time() -> None:
    sc = Scenario(vehicles=3, controller="exact", duration=1.0)
    res = fly(scenario_setup(sc), FlightOptions(rate=50.0, delay_ms=30.0))
    zv = res.stats["messages"]["zv"]
    assert zv["late"] > 0 and res.stats["events"]["held"] > 0


@pytest.mark.slow
def test_fly_cli_kill_exits_zero_and_reports(tmp_path: Path) -> None:
    args = ["fly", "--vehicles", "4", "--controller", "approximate", "--duration", "2",
            "--kill", "1@0.7", "--json", "--quiet", "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "flatswarm", *args], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [d["vehicle"] for d in obj["dead"]] == [1] and obj["ticks"] == 200
    assert (tmp_path / "flight.json").is_file() and (tmp_path / "trajectories.npz").is_file()
    assert "Traceback" not in proc.stderr
    # The MCAP log holds every vehicle's pose at every tick, as trajectories.npz has it.
    from flatswarm.simulation._log import read_mcap

    log, states = read_mcap(tmp_path / "trajectories.mcap"), np.load(tmp_path / "trajectories.npz")
    assert len(log["/poses"]) == 200 and len(log["/references"]) == 200
    for k in (0, 69, 199):
        got = [[p["position"][a] for a in "xy"] for p in log["/poses"][k][1]["poses"]]
        np.testing.assert_allclose(got, states["states"][k, :, 0], rtol=0, atol=1e-12)
        assert log["/poses"][k][0] == round(0.01 * (k + 1) * 1e9)


@pytest.mark.slow
def test_launcher_killed_leaves_no_orphans() -> None:
    run = f"t{os.getpid()}o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flatswarm", "fly", "--vehicles", "3", "--duration", "20",
         "--run-id", run, "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    end = time.monotonic() + 120
    while len(_vehicles_of(run)) < 3 and time.monotonic() < end:
        time.sleep(0.2)
    assert len(_vehicles_of(run)) == 3
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + 10
    while _vehicles_of(run) and time.monotonic() < end:
        time.sleep(0.1)
    assert _vehicles_of(run) == []


@pytest.mark.slow
def test_fly_through_a_router_matches_simulate() -> None:
    sc = Scenario(vehicles=5, controller="approximate", duration=1.0)
    res = fly(scenario_setup(sc), FlightOptions(router=True))
    assert res.stats["zenoh"]["mode"] == "router" and res.stats["lockstep_complete"] is True
    assert np.max(np.abs(res.states - simulate(sc, record=True).states)) <= 1e-9


# slow: its three processes, beside another fly test on the second worker, starve that test's
# real-time garbage sender on a 2-core machine (seen once in make test)
@pytest.mark.slow
def test_fly_altitude_order_through_an_overtake() -> None:
    """``fly`` with the state's order: the lower vehicle climbs past the other (1.4 m aside),
    each vehicle's members follow the state, and the run equals ``simulate``'s through the
    swap. (The shipped overtake, shortened to 6 s with the climb over 0.5..2.5 s.)"""
    from flatswarm.experiments._overtake import OVERTAKE

    sc = OVERTAKE.with_(duration=6.0, climbs=((1, 2.0, 0.5, 2.5),))
    res = fly(scenario_setup(sc))
    ref = simulate(sc, record=True)
    assert res.states.shape == ref.states.shape == (600, 2, 4, 2)
    z = res.states[:, :, 0, 1]
    assert z[0, 0] > z[0, 1] and z[-1, 1] > z[-1, 0]  # the order did swap
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert res.e_pos <= 1e-3 and res.stats["lockstep_complete"] is True


def test_world_holds_the_far_field_as_simulate_does() -> None:
    """The world's plant (``Program.world_tick``, what ``fly``'s loop calls each tick, carrying
    ``last``) under a far field evaluated every 10 steps, fed simulate's own inputs: simulate's
    states to 1e-9 over 50 ticks, the hold and its extrapolation in force. In process: with a
    fly run of its own beside it, the real-time garbage test failed once on two cores."""
    from flatswarm.runtime._program import Program

    sc = Scenario(vehicles=4, columns=2, spacing=2.0, column_spacing=2.0, plant_reach="far",
                  controller="approximate", duration=0.5)  # fmt: skip
    ref = simulate(sc, record=True).result
    prog = Program(scenario_setup(sc), 4)
    X, last, alive = prog.initial_state(), None, np.ones(4, bool)
    worst = 0.0
    for k in range(50):
        out = prog.world_tick(X, ref.inputs[k], alive, k, True, last)
        X, last = out["X"], out["last"]
        worst = max(worst, float(np.max(np.abs(X - ref.states[k]))))
    assert last.shape == (2, 4, 1) and worst <= 1e-9, worst  # the one entry the far field writes
    every_step = simulate(sc, record=True, far=FarFieldOptions(every=1)).result
    assert np.max(np.abs(every_step.states - ref.states)) > 1e-6  # the hold is in force (1e-4)

    # every path's summary names its plant's mesh: the scenario's, a Setup's, the sweep's
    def mesh(plant: Any) -> dict[str, list[Any]]:
        return {"cell_m": list(plant.remainder.options.cell), "mesh": list(plant.remainder.shape)}

    assert ref.meta["far_field"] == ref.summary()["far_field"] == mesh(prog.plant)
    short = sc.with_(duration=0.05)  # a shorter run: a smaller extent, another mesh
    setup = scenario_setup(short)
    assert fs_simulate(setup).meta["far_field"] == mesh(setup.plant) != mesh(prog.plant)
    (cut,) = simulate_cutoffs(short, [(3.0, 3.0)])
    assert cut.summary()["far_field"] == mesh(setup.plant)
    assert "far_field" not in simulate(sc.with_(plant_reach="truncated", duration=0.05)).summary()


@pytest.mark.slow
def test_fly_far_field_matches_simulate() -> None:
    """``fly`` of a far-field plant: simulate's states to 1e-9, and the same mesh reported."""
    sc = Scenario(vehicles=4, columns=2, spacing=2.0, column_spacing=2.0, plant_reach="far",
                  controller="approximate", duration=0.3)  # fmt: skip
    res = fly(scenario_setup(sc))
    ref = simulate(sc, record=True)
    assert res.states.shape == ref.states.shape == (30, 4, 4, 2)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert res.stats["far_field"] == ref.summary()["far_field"]


# -- any Setup: 3D quadrotors and a user's network -----------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("controller", ["exact", "approximate"])
def test_fly_3d_matches_simulate(controller: str) -> None:
    from flatswarm.experiments import Scenario, simulate

    sc = Scenario(system="quadrotor3d", vehicles=4, controller=controller, duration=1.0)
    res = fly(scenario_setup(sc))
    ref = simulate(sc, record=True).result
    assert res.states.shape == ref.states.shape == (100, 4, 4, 4)
    assert np.max(np.abs(res.states - ref.states)) <= 1e-9
    assert res.e_pos == pytest.approx(ref.e_pos, rel=1e-9)  # position error, tracked (0, 1, 2)


@pytest.mark.slow
def test_user_factory_simulate_and_fly_give_one_e_pos(capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --setup`` and ``fly --setup`` of the example's factory: the same e_pos."""
    src = ["--setup", "examples/your_own_network.py:setup", "--set", "model=exact",
           "--set", "t1=2.0", "--json"]  # fmt: skip
    assert main(["simulate", *src]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["fly", *src, "--quiet"]) == 0
    flown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert flown["e_pos"] == pytest.approx(sim["e_pos"], rel=1e-9)
    assert flown["setup"]["digest"] == sim["setup"]["digest"]
    assert flown["lockstep_complete"] is True


def test_fly_refuses_a_setup_no_process_can_rebuild() -> None:
    st = scenario_setup(Scenario(vehicles=3, duration=1.0))
    with pytest.raises(FlatswarmError, match="made by a factory"):
        fly(st.with_(source=None))
    with pytest.raises(FlatswarmError, match="needs a flatswarm Setup"):
        fly(Scenario(vehicles=3, duration=1.0))  # type: ignore[arg-type]
