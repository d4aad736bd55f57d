"""The MCAP log of a run: every vehicle's pose, reference and input at every step."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import flatswarm as fs
from flatswarm.simulation._log import positions, read_mcap

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import your_own_network as platoon


def test_simulation_log_reads_back_pose_by_pose(tmp_path: Path) -> None:
    res = fs.simulate(platoon.setup("approximate", t1=1.0), record=True)
    path = res.save_log(tmp_path / "run.mcap")
    assert path is not None
    log = read_mcap(path)
    assert set(log) == {"/poses", "/references", "/state"}
    assert all(len(v) == 100 for v in log.values())
    assert res.outputs is not None and res.references is not None and res.inputs is not None
    for k in (0, 37, 99):
        t_ns, poses = log["/poses"][k]
        assert t_ns == round(res.t[k] * 1e9)
        got = np.array([[p["position"][a] for a in "xyz"] for p in poses["poses"]])
        np.testing.assert_allclose(got, positions(res.outputs[k]), rtol=0, atol=1e-12)
        assert got.shape == (platoon.N, 3) and np.all(got[:, 2] == 0.0)  # m = 2: z is zero
        ref = np.array(
            [[p["position"][a] for a in "xy"] for p in log["/references"][k][1]["poses"]]
        )
        np.testing.assert_allclose(ref, res.references[k], rtol=0, atol=1e-12)
        row = log["/state"][k][1]
        np.testing.assert_allclose(row["inputs"], res.inputs[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(row["errors"], res.errors[k], rtol=0, atol=1e-12)


def test_positions_pad_and_cut() -> None:
    assert positions(np.ones((2, 1))).tolist() == [[1.0, 0.0, 0.0]] * 2
    assert positions(np.arange(4.0)[None]).tolist() == [[0.0, 1.0, 2.0]]


def test_no_log_without_series(tmp_path: Path) -> None:
    res = fs.simulate(platoon.setup("nominal", t1=0.2), record=fs.Record(series=False))
    assert res.save_log(tmp_path / "x.mcap") is None and not (tmp_path / "x.mcap").exists()
