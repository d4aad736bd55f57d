"""The CasADi NMPC baseline: its model is the plant's, it tracks, and it reports every solve."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm
from flatswarm import FlatswarmError, Network
from flatswarm.baselines import NMPC, NMPCOptions, casadi_field
from flatswarm.baselines.nmpc import SOLVERS
from flatswarm.systems import (
    downwash_coupling,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)

pytest.importorskip("casadi")


def _plant(n: int, model: str, torque: bool, params: dict) -> Network:
    p = load_quadrotor_params()
    cpl = None if model == "nominal" else downwash_coupling(p, torque=torque)
    return Network(planar_quadrotor(p), n=n, coupling=cpl, params=params, validate=False)


@pytest.mark.parametrize(
    ("model", "torque"), [("exact", False), ("exact", True), ("nominal", False)]
)
def test_casadi_field_is_the_plant_field(model: str, torque: bool) -> None:
    """The NMPC's CasADi model equals flatswarm's JAX vector field (the oracle) at random states,
    with vehicles that differ in mass, inertia and size."""
    n = 3
    params = vehicle_params(n=n, mass=[1.0, 1.2, 0.8], inertia=[0.1, 0.12, 0.09],
                            L=[0.3, 0.35, 0.25])  # fmt: skip
    plant = _plant(n, model, torque, params)
    f = casadi_field(n, load_quadrotor_params(), params, model, torque)
    _, _, field = plant.maps()
    key = jax.random.PRNGKey(3)
    for s in range(4):
        X = downwash_coupling().sampler(jax.random.fold_in(key, s), n, {})  # type: ignore[misc]
        X = X.at[:, 0, 0].set(0.2 * X[:, 0, 0])  # inside each other's wake: F_D matters
        U = jax.random.normal(jax.random.fold_in(key, 100 + s), (n, 2))
        want = np.asarray(field(X, U, plant.params, None, None)).reshape(-1)
        got = np.asarray(f(np.asarray(X).reshape(-1), np.asarray(U).reshape(-1))).reshape(-1)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        if model == "exact":  # the downwash term is really there
            Xn, mass = np.asarray(X), np.asarray(params["mass"])
            free = Xn[:, 2, 0] * np.cos(Xn[:, 2, 1]) / mass - 9.81
            assert np.max(np.abs(want[3::8] - free)) > 1e-3


def _hover(n: int) -> tuple[Network, jax.Array, object]:
    params = vehicle_params(n=n)
    plant = _plant(n, "exact", False, params)
    alt = jnp.asarray([1.0 + n - i for i in range(n)])
    p_ref = jnp.stack([jnp.zeros(n), alt], axis=-1)

    def ref(t: jax.Array) -> tuple[jax.Array, jax.Array]:
        z = jnp.zeros((n, 4, 2)).at[:, 0].set(p_ref)
        return z, jnp.zeros((n, 2))

    Z0, V0 = ref(jnp.asarray(0.0))
    X0 = plant.pure_flat_to_state(Z0, V0)[0]
    X0 = X0.at[:, 0].add(jnp.asarray([0.05, -0.04]))  # start off the reference
    return plant, X0, ref


@pytest.mark.parametrize("solver", ["ipopt", "sqp-rti"])
def test_nmpc_tracks_hover(solver: str) -> None:
    """N = 2, H = 8: from 6 cm off, the closed loop on the plant converges onto the hover
    reference, and every step reports its solve."""
    plant, X0, ref = _hover(2)
    ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=8, solver=solver))  # type: ignore[arg-type]
    res = flatswarm.simulate(plant, ctl, X0, ref, t1=1.0, dt=0.02)
    err = res.errors
    assert err[0].max() > 0.02  # the start is off
    assert err[-1].max() < 2e-3
    assert res.e_pos < 0.02
    d = res.diagnostics
    assert set(d) == {"solve_ms", "iterations", "success"}
    assert d["solve_ms"].shape == (50,) and np.all(d["solve_ms"] > 0)
    assert np.all(d["success"] == 1.0)
    assert np.all(d["iterations"] >= 1)
    if solver == "sqp-rti":
        assert np.all(d["iterations"] == 1)
    assert res.comm_mean is None  # centralized: no communication sets to count


def test_nmpc_solve_from_python_matches_the_loop() -> None:
    """``NMPC.solve`` is the step the loop makes: its first input equals the loop's first."""
    plant, X0, ref = _hover(2)
    ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=6))
    res = flatswarm.simulate(plant, ctl, X0, ref, t1=0.04, dt=0.02, record=True)
    one = ctl.solve(np.asarray(X0), 0.0)
    assert res.inputs is not None
    np.testing.assert_allclose(one["U"], res.inputs[0], rtol=1e-9, atol=1e-9)
    assert one["success"] and one["solve_ms"] > 0


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"horizon": 0}, "horizon must be an integer >= 1"),
        ({"horizon": -3}, "horizon must be an integer >= 1"),
        ({"horizon": 2.5}, "horizon"),
        ({"w_pos": -1.0}, "w_pos must be positive"),
        ({"w_vel": float("nan")}, "w_vel must be a finite number"),
        ({"solver": "acados"}, "solver must be one of ipopt, ipopt-tuned, fatrop, sqp-rti"),
        ({"tol": 0.0}, "tol must be positive"),
        ({"mu_init": -1.0}, "mu_init must be positive"),
        ({"jit": 1}, "jit must be True or False"),
        ({"max_iter": 0}, "max_iter"),
        ({"thrust_range": (1.2, 3.0)}, "thrust_range"),
    ],
)
def test_nmpc_options_errors(kwargs: dict, words: str) -> None:
    with pytest.raises(FlatswarmError, match=words):
        NMPCOptions(**kwargs)


def test_nmpc_unknown_solver_is_one_line_listing_the_choices() -> None:
    with pytest.raises(FlatswarmError) as e:
        NMPCOptions(solver="acados")  # type: ignore[arg-type]
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and "'acados'" in msg
    assert all(name in msg for name in SOLVERS)


# e_pos of the hover test below (N = 2, H = 8, 1 s), measured: 0.0153 (ipopt, ipopt-tuned,
# fatrop), 0.0163 (the four exact-Hessian SQP-RTI), 0.0158 (sqp-rti-hpipm-gn); the bound leaves a
# margin of 23 % over the largest.
E_HOVER_MAX = 0.02
NEW_SOLVERS = [s for s in SOLVERS if s not in ("ipopt", "sqp-rti")]


@pytest.mark.parametrize("solver", NEW_SOLVERS)
def test_new_solvers_build_and_track(solver: str) -> None:
    """Each configuration builds and its closed loop converges onto the hover reference."""
    plant, X0, ref = _hover(2)
    ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=8, solver=solver))  # type: ignore[arg-type]
    res = flatswarm.simulate(plant, ctl, X0, ref, t1=1.0, dt=0.02)
    assert res.errors[-1].max() < 2e-3
    assert res.e_pos < E_HOVER_MAX
    assert np.all(res.diagnostics["success"] == 1.0)


def test_gauss_newton_rti_is_one_qp_within_2x_of_converged() -> None:
    """The Gauss–Newton RTI solves one QP per step (no failed one), fixes X_0 by bounds, and
    tracks within 2x of converged IPOPT's e_pos."""
    plant, X0, ref = _hover(2)
    ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=8, solver="sqp-rti-hpipm-gn"))
    assert ctl.sizes == (8 * 20 + 16, 8 * 16)
    res = flatswarm.simulate(plant, ctl, X0, ref, t1=1.0, dt=0.02)
    d = res.diagnostics
    assert np.all(d["iterations"] == 1) and np.all(d["success"] == 1.0)
    assert np.all(d["solve_ms"] > 0)
    conv = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=8, solver="ipopt-tuned", tol=1e-10))
    e_conv = flatswarm.simulate(plant, conv, X0, ref, t1=1.0, dt=0.02).e_pos
    assert res.e_pos <= 2.0 * e_conv
    one = ctl.solve(np.asarray(X0), 0.0)  # the Python entry point takes the same path
    assert one["success"] and one["iterations"] == 1


def test_ipopt_tuned_within_2x_of_converged() -> None:
    """The tuned IPOPT's tolerance costs at most 2x in e_pos against IPOPT at tol 1e-10."""
    plant, X0, ref = _hover(2)
    e = {}
    for tol in (None, 1e-10):
        ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=8, solver="ipopt-tuned", tol=tol))
        e[tol] = flatswarm.simulate(plant, ctl, X0, ref, t1=1.0, dt=0.02).e_pos
    assert e[None] <= 2.0 * e[1e-10]


def test_nmpc_dt_and_shape_mismatch() -> None:
    plant, X0, ref = _hover(2)
    ctl = NMPC(2, ref, 0.02, options=NMPCOptions(horizon=3))
    with pytest.raises(FlatswarmError, match=r"built for dt = 0\.02 s"):
        flatswarm.simulate(plant, ctl, X0, ref, t1=0.1, dt=0.01)
    with pytest.raises(FlatswarmError, match="model must be 'exact' or 'nominal'"):
        NMPC(2, ref, 0.02, model="approximate")  # type: ignore[arg-type]
    with pytest.raises(FlatswarmError, match="n must be an integer"):
        NMPC(0, ref, 0.02)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["compare", "--horizon", "0"], "--horizon: must be an integer >= 1"),
        (["compare", "--horizon", "-2"], "--horizon: must be an integer >= 1"),
        (["compare", "--vehicles", "0"], "--vehicles: must be an integer in [1, 64]"),
        (["compare", "--vehicles", "65"], "--vehicles: must be an integer in [1, 64]"),
        (["compare", "--duration", "-1"], "'duration'"),
        (["compare", "--solver", "acados"], "--solver"),
        (["study", "nmpc"], "invalid choice: 'nmpc'"),
        (["study", "gains", "--q", "0"], "--q: LQR weights must be > 0"),
        (["study", "gains", "--q", "10", "-1"], "--q: LQR weights must be > 0"),
        (["study", "robustness", "--loss", "1.0"], "--loss: must lie in [0, 1)"),
        (["study", "robustness", "--loss", "-0.1"], "--loss: must lie in [0, 1)"),
        (["study", "robustness", "--sigma=-1e-3"], "--sigma: must be >= 0"),
        (["study", "robustness", "--seeds", "0"], "--seeds"),
        (["study", "gains", "--loss", "0.1"], "belong to the robustness study"),
    ],
)
def test_cli_bad_input(args: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Bad input to compare and study exits 2 with one line naming the option, before running."""
    from flatswarm.cli import main

    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err
