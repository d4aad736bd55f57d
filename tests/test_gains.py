"""The gain trade-off sweep (issue 9, §3): a vmapped sweep over q equals plain runs."""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flatswarm import FlatswarmError, ShapeError, SingularityError
from flatswarm.control import FlatnessController
from flatswarm.experiments import Scenario, controller, simulate
from flatswarm.experiments import _gains as gains_mod
from flatswarm.experiments._gains import (
    PAPER_Q,
    format_gains,
    gain_findings,
    plot_gains,
    run_gains,
)

#: Two vehicles for half a second: the loop compiles in seconds and downwash still acts.
TINY = Scenario(vehicles=2, duration=0.5)
QS = [1.0, 1e4]  # PAPER_Q is added by the sweep


@pytest.fixture(scope="module")
def sweep() -> dict[str, Any]:
    return run_gains(TINY, QS, nmpc=False)


@pytest.fixture(scope="module")
def plain_exact() -> Any:
    """A plain simulate of Exact at q = 10^4 with every series recorded."""
    return simulate(TINY.with_(controller="exact", lqr_q=1e4), record=True)


def _row(res: dict[str, Any], kind: str, q: float) -> dict[str, Any]:
    return next(r for r in res["rows"] if r["controller"] == kind and r["q"] == q)


def _fake(kind: str, q: float, e: float, effort: float) -> dict[str, Any]:
    """A synthetic row of a run that passed its checks."""
    return {"controller": kind, "q": q, "e_pos": e, "e_max": 2 * e, "peak_Tddot": 1.0,
            "peak_tau": 0.0, "effort": effort, "failed": None}  # fmt: skip


def test_grid_and_json(sweep: dict[str, Any]) -> None:
    assert sweep["settings"]["q_values"] == [1.0, PAPER_Q, 1e4]
    assert len(sweep["rows"]) == 9 and all(r["failed"] is None for r in sweep["rows"])
    json.loads(json.dumps(sweep, allow_nan=False))
    assert gains_mod.default_q_values()[4] == PAPER_Q == gains_mod.default_q_values(True)[2]


def test_sweep_equals_plain_simulate(sweep: dict[str, Any], plain_exact: Any) -> None:
    row = _row(sweep, "exact", 1e4)
    assert row["e_pos"] == pytest.approx(plain_exact.e_pos, rel=1e-12, abs=0)
    assert row["e_max"] == pytest.approx(plain_exact.e_max, rel=1e-12, abs=0)
    nominal = simulate(TINY.with_(controller="nominal", lqr_q=1.0), record=False)
    assert _row(sweep, "nominal", 1.0)["e_pos"] == pytest.approx(nominal.e_pos, rel=1e-12, abs=0)


def test_effort_and_peaks_match_recorded_inputs(sweep: dict[str, Any], plain_exact: Any) -> None:
    U, dt = np.asarray(plain_exact.inputs), TINY.dt  # (K, N, 2): T̈, τ
    per_vehicle = [sum(float(U[k, i] @ U[k, i]) * dt for k in range(U.shape[0])) for i in (0, 1)]
    row = _row(sweep, "exact", 1e4)
    assert row["effort_per_vehicle"] == pytest.approx(per_vehicle, rel=1e-10)
    assert row["effort"] == pytest.approx(sum(per_vehicle), rel=1e-10)
    assert row["peak_Tddot"] == pytest.approx(np.abs(U[..., 0]).max(), rel=1e-12)
    assert row["peak_tau"] == pytest.approx(np.abs(U[..., 1]).max(), rel=1e-12, abs=1e-300)


def test_exact_error_falls_with_q(sweep: dict[str, Any]) -> None:
    # Exact cancels the downwash, so stiffer gains only shrink the transient: e_pos falls
    # strictly (here ~6.6e-6, 3.5e-6, 4.9e-7 m). Nominal's does not: its model-based flat state
    # is biased by the unmodelled downwash, and stiffer gains act harder on that bias.
    e = [_row(sweep, "exact", q)["e_pos"] for q in (1.0, PAPER_Q, 1e4)]
    assert e[0] > e[1] > e[2]
    assert sweep["findings"]["monotone_e_pos"]["exact"] is True


def test_traced_gain_checked_for_shape_only() -> None:
    r, m = 4, 2
    good = jnp.stack([jnp.eye(m, r * m), 2.0 * jnp.eye(m, r * m)])  # unstable: not checked
    ks = jax.vmap(lambda K: jnp.asarray(controller(TINY, gain=K).K))(good)
    assert ks.shape == (2, m, r * m)
    bad = jnp.zeros((2, m, r * m + 1))
    with pytest.raises(ShapeError, match=r"traced gain must have shape \(m, r·m\) = \(2, 8\)"):
        jax.vmap(lambda K: jnp.asarray(controller(TINY, gain=K).K))(bad)
    # A concrete gain keeps every check: this one does not stabilize the chain.
    with pytest.raises(FlatswarmError, match="does not stabilize"):
        FlatnessController(controller(TINY).model, gain=np.asarray(good[0]))


def test_bad_q_refused() -> None:
    for q in (0.0, -1.0, float("nan"), True):
        with pytest.raises(FlatswarmError, match="q must be"):
            run_gains(TINY, [q])


def test_failed_point_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args: Any, **kw: Any) -> Any:
        raise SingularityError("agent 1 left the region at t = 0.3 s")

    monkeypatch.setattr(gains_mod, "finish", fail)
    row = gains_mod._evaluate(None, None, None, {}, 0.01, "nominal", 1e5)  # type: ignore[arg-type]
    assert row["failed"] == "agent 1 left the region at t = 0.3 s"
    assert row["e_pos"] is None and row["effort"] is None
    rows = [row, _fake("exact", PAPER_Q, 1.0, 1.0)]
    assert gain_findings(rows)["failed"] == 1
    assert "FAILED: agent 1 left" in format_gains({"rows": rows, "findings": {}})


def test_findings_interpolate_on_the_log_grid() -> None:
    rows = [_fake("nominal", 1.0, 1e-1, 1.0), _fake("nominal", 10.0, 1e-2, 10.0),
            _fake("nominal", 100.0, 1e-3, 100.0), _fake("approximate", 100.0, 10**-2.5, 4.0),
            _fake("exact", 100.0, 1e-6, 4.0)]  # fmt: skip
    f = gain_findings(rows)
    mt = f["nominal_matches_approximate"]
    assert mt["bracket"] == [10.0, 100.0] and mt["q"] == pytest.approx(10**1.5)
    assert mt["effort_ratio"] == pytest.approx(10**1.5 / 4.0)
    assert mt["effort_ratio_grid"] == pytest.approx(25.0)
    assert f["nominal_matches_exact"]["reached"] is False
    assert f["nominal_matches_exact"]["best_e_pos"] == 1e-3
    assert "not within the sweep" in format_gains({"rows": rows, "findings": f})


def test_table_and_figure(sweep: dict[str, Any], tmp_path: Path) -> None:
    text = format_gains(sweep)
    assert len(text.splitlines()) >= 10 and "exact" in text
    out = plot_gains(sweep, tmp_path / "gains.png")
    assert out.stat().st_size > 10_000


#: The paper's N = 4 e_pos (tests/test_reproduce.py's GOLDEN_TABLE, model-based measurement).
GOLDEN = {
    "nominal": 0.05770858880948419,
    "approximate": 0.02402377910842696,
    "exact": 8.236344366227041e-06,
}


@pytest.mark.slow
def test_paper_point_numbers() -> None:
    res = run_gains(None, [PAPER_Q])
    for kind, e in GOLDEN.items():
        assert _row(res, kind, PAPER_Q)["e_pos"] == pytest.approx(e, rel=1e-12, abs=0)


#: Long enough for the NMPC's stiffness to pay. In TINY's 0.5 s it does not: the nominal model
#: misreads the downwash-trimmed start thrust as surplus, stiffer weights cut it harder, and the
#: drift a soft weight lets build (~t³) has no time to (e_pos 5.1e-5 at w_pos = 10, 0.8–1.2e-3
#: above). From 1.5 s on (measured to 3 s) e_pos and e_max fall at every step, as at README N = 4.
NMPC_SC = Scenario(vehicles=2, duration=1.5)


@pytest.mark.slow
def test_nmpc_weight_sweep_rows() -> None:
    """The nominal-model NMPC sweep reports one row per weight, its stiffness paying off."""
    res = run_gains(NMPC_SC, [100.0], nmpc=True)
    rows = res["nmpc_rows"]
    assert [r["q"] for r in rows] == list(res["settings"]["nmpc_w_pos"])
    assert res["settings"]["nmpc_w_pos"] == list(gains_mod.NMPC_W_POS)
    assert all(r["failed"] is None for r in rows)
    assert all(r["solver_failures"] == 0 for r in rows[1:])
    # Measured: e_pos 5.4e-3, 2.4e-3, 2.1e-3, 1.2e-3, 8.3e-4 m; e_max 2.6e-2 → 3.3e-3 m.
    e = [r["e_pos"] for r in rows]
    assert all(a > b for a, b in pairwise(e)) and e[0] > 5 * e[-1]
    assert all(a["e_max"] > b["e_max"] for a, b in pairwise(rows))


# -- a Setup: the sweep on a user's factory ------------------------------------------------
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "your_own_network.py"
#: The platoon of examples/your_own_network.py, shortened: its loop compiles in seconds.
SETUP_T1 = 0.3


@pytest.fixture(scope="module")
def platoon() -> Any:
    import flatswarm as fs

    return fs.load_setup(f"{EXAMPLE}:setup", t1=SETUP_T1)


@pytest.fixture(scope="module")
def setup_sweep(platoon: Any) -> dict[str, Any]:
    return run_gains(q_values=[1.0, 1e4], setup=platoon)


def test_setup_sweep_equals_simulate(platoon: Any, setup_sweep: dict[str, Any]) -> None:
    """The Setup's own q (the default gain, q = 100) is one row, and it is simulate(setup)."""
    import flatswarm as fs

    res = setup_sweep
    assert res["settings"]["q_values"] == [1.0, PAPER_Q, 1e4]
    assert res["settings"]["setup_q"] == PAPER_Q
    assert [r["controller"] for r in res["rows"]] == [platoon.name] * 3
    assert all(r["failed"] is None for r in res["rows"])
    plain = fs.simulate(platoon)
    row = _row(res, platoon.name, PAPER_Q)
    assert row["e_pos"] == pytest.approx(plain.e_pos, rel=1e-12, abs=0)
    assert row["e_max"] == pytest.approx(plain.e_max, rel=1e-12, abs=0)
    # Stiffer gains track the weave better; the platoon's peaks are per input component.
    e = [r["e_pos"] for r in res["rows"]]
    assert e[0] > e[1] > e[2]
    assert len(row["peak_u"]) == platoon.m and "peak_Tddot" not in row


def test_setup_sweep_reports_why_no_nmpc(platoon: Any, setup_sweep: dict[str, Any]) -> None:
    res = setup_sweep
    assert res["nmpc_rows"] == [] and res["settings"]["nmpc"].startswith("left out")
    assert res["settings"]["setup"]["source"]["kwargs"] == {"t1": SETUP_T1}
    json.loads(json.dumps(res, allow_nan=False))
    f = res["findings"]
    assert f["paper_point"][platoon.name]["e_pos"] == _row(res, platoon.name, PAPER_Q)["e_pos"]
    assert f["monotone_e_pos"] == {platoon.name: True} and f["failed"] == 0
    text = format_gains(res)
    assert platoon.name in text and "NMPC rows left out" in text


def test_setup_sweep_refuses_a_bad_setup(platoon: Any) -> None:
    from flatswarm.control import LossyLinks

    lossy = platoon.with_(controller=LossyLinks(platoon.controller, 0.1, jax.random.PRNGKey(0)))
    with pytest.raises(
        FlatswarmError, match=r"Setup\.controller must be a FlatnessController"
    ) as e:
        run_gains(setup=lossy)
    assert "LossyLinks" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(FlatswarmError, match="not both"):
        run_gains(TINY, setup=platoon)
    with pytest.raises(FlatswarmError, match="planar crossing only"):
        run_gains(setup=platoon, nmpc=True)


def test_cli_study_gains_setup(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.cli import main

    args = ["study", "gains", "--setup", f"{EXAMPLE}:setup", "--set", "t1=1.0", "--q", "1e4"]
    assert main([*args, "--json", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert isinstance(res, dict) and res["settings"]["duration"] == 1.0
    assert [r["q"] for r in res["rows"]] == [PAPER_Q, 1e4]


def test_cli_study_bad_setup_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.cli import main

    assert main(["study", "gains", "--setup", f"{EXAMPLE}:no_such_factory"]) == 2
    err = capsys.readouterr().err
    assert "no_such_factory" in err and "Traceback" not in err
    assert main(["study", "robustness", "--set", "t1=1.0"]) == 2
    assert "needs --setup" in capsys.readouterr().err
