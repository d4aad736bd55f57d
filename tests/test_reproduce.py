"""End to end: ``flatswarm reproduce --quick`` meets the acceptance bounds and writes every file."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
from PIL import Image

from flatswarm.cli import main
from flatswarm.experiments import PAPER_TABLE


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("results")
    assert main(["reproduce", "--out", str(out), "--quick", "--no-progress"]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_table_meets_acceptance(results: tuple[Path, dict]) -> None:
    _, res = results
    t = res["paper_table"]
    assert abs(t["nominal"]["e_pos"] / 0.0572 - 1) <= 0.15
    assert t["exact"]["e_pos"] <= 2e-4
    assert t["approximate"]["e_pos"] <= 0.5 * t["nominal"]["e_pos"]
    # The sensor reading rejects most of the quasi-constant downwash (NOTES.md item 6).
    assert t["nominal"]["sensor_e_pos"] < 0.2 * t["nominal"]["e_pos"]
    assert all(res["acceptance"].values())


def test_sweep(results: tuple[Path, dict]) -> None:
    _, res = results
    sweep = res["sweep"]
    assert len(sweep) >= 4
    keys = {"cutoff", "e_pos_median", "e_pos_q1", "e_pos_q3", "mean_comm_set"}
    assert all(keys <= set(s) for s in sweep)
    med = [s["e_pos_median"] for s in sweep]
    assert all(b <= a * 1.1 + 1e-9 for a, b in itertools.pairwise(med))
    assert sweep[0]["mean_comm_set"] == 0.0  # d = 0.5 < 1 m spacing: no neighbours (NOTES 9)
    assert sweep[-1]["mean_comm_set"] > sweep[0]["mean_comm_set"]
    ref = res["sweep_reference"]
    assert ref["exact"]["e_pos"] < med[-1] < ref["nominal"]["e_pos"]
    assert all(s["e_pos_q1"] <= s["e_pos_median"] <= s["e_pos_q3"] for s in sweep)


@pytest.mark.parametrize(
    "name", ["fig2_downwash.png", "fig3_error.png", "fig4_trajectories.png", "fig5_sweep.png"]
)
def test_figures_written(results: tuple[Path, dict], name: str) -> None:
    out, _ = results
    with Image.open(out / name) as im:
        assert im.format == "PNG"
        w, h = im.size
        assert w >= 400 and h >= 300
        assert len(im.convert("L").getcolors(maxcolors=4096) or range(4097)) > 10  # not blank


@pytest.mark.parametrize("name", ["crossing.gif", "crossing_torque.gif"])
def test_animations_written(results: tuple[Path, dict], name: str) -> None:
    out, _ = results
    with Image.open(out / name) as im:
        assert im.format == "GIF"
        assert getattr(im, "n_frames", 1) >= 10


def test_comm_sets_every_vehicle_every_step(results: tuple[Path, dict]) -> None:
    _, res = results
    comm = res["comm_sets"]
    assert len(comm["exact"]) == 500 and all(len(row) == 4 for row in comm["exact"])
    assert comm["exact"][0] == [0, 1, 2, 3]
    assert max(max(row) for row in comm["nominal"]) == 0
    # Vehicles 2 and 3 trail their group mates 2 m below, inside the 2.5 m box, all the time.
    assert all(row[2] >= 1 and row[3] >= 1 for row in comm["approximate"])
    assert all(row[0] == 0 for row in comm["approximate"])  # nobody above vehicle 0


#: The N = 4 table and the N = 10 sweep medians as this project first reproduced them (before the
#: control core was rewritten); the issue requires them unchanged to 1e-9 relative.
GOLDEN_TABLE = {
    "nominal": (0.05770858880948419, 0.0021989987034073525),
    "approximate": (0.02402377910842696, 0.009949111702692016),
    "exact": (8.236344366227041e-06, 1.8709515884790453e-05),
}
GOLDEN_SWEEP = {0.5: 0.11977391654824326, 1.5: 0.08223220591758762, 3.0: 0.029707309939928365,
                5.0: 0.0044138837024836515}  # fmt: skip


def test_paper_numbers_unchanged(results: tuple[Path, dict]) -> None:
    _, res = results
    for name, (model, sensor) in GOLDEN_TABLE.items():
        row = res["paper_table"][name]
        assert row["e_pos"] == pytest.approx(model, rel=1e-9)
        assert row["sensor_e_pos"] == pytest.approx(sensor, rel=1e-9)
        assert row["paper"] == PAPER_TABLE[name]
    medians = {s["cutoff"]: s["e_pos_median"] for s in res["sweep"]}
    for d, med in GOLDEN_SWEEP.items():
        assert medians[d] == pytest.approx(med, rel=1e-9)
