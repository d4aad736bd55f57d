"""python-control interop: layouts, round trips, dynamics, and the formation-change example."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Any

import control.flatsys as cfs
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from conftest import stacked_state
from flatswarm import interop

#: Open-loop replay, final state against python-control's planned final state (∞-norm over all
#: N·r·m states). Measured 2.7e-5 (4001 input samples, solve_ivp rtol = atol = 1e-10). The
#: replay interpolates the sampled inputs linearly, an O(h²) input error (7e-5 at 1001 samples,
#: 4e-4 at 1001 / 2.6e-3 at 401 in position), which the open loop integrates through four
#: integrators with nothing to pull it back; the margin covers solver and platform variation.
OPEN_LOOP_TOL = 1e-4
#: Closed-loop e_pos along the plan at dt = 0.01 s. Measured 2.5e-4 m: first order in dt (the
#: zero-order hold of (T̈, τ) over a step: 1.3e-4 at 0.005 s, 6.4e-5 at 0.0025 s), since the
#: plan's snap varies, unlike the paper's constant-velocity crossing (8e-6 there).
CLOSED_LOOP_TOL = 1e-3

EXAMPLE = Path(__file__).parent.parent / "examples" / "formation_change.py"


def _load_example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("formation_change", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fc() -> ModuleType:
    return _load_example()


@pytest.fixture(scope="module")
def net(fc: ModuleType) -> fs.Network:
    return fc.network()  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def sys(net: fs.Network) -> cfs.FlatSystem:
    return interop.to_flatsys(net, stacked_state(net.n))


def _random_point(net: fs.Network, seed: int) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(stacked_state(net.n, seed))
    U = 0.3 * np.random.default_rng(seed).standard_normal((net.n, net.m))
    return X, U


def test_layouts(net: fs.Network, sys: cfs.FlatSystem) -> None:
    n, r, m = net.state_shape
    assert (sys.nstates, sys.ninputs, sys.noutputs) == (n * r * m, n * m, n * m)
    assert sys.state_labels[(2 * r + 3 - 1) * m + 1] == "x2_3_1"  # component 1 of x^2_3
    assert sys.input_labels[3 * m + 0] == "u3_0" and sys.output_labels[1 * m + 1] == "y1_1"
    X, U = _random_point(net, 1)
    zflag = sys.forward(X.reshape(-1), U.reshape(-1))
    Z, V = net.state_input_to_flat(jnp.asarray(X), jnp.asarray(U))
    assert len(zflag) == n * m and all(f.shape == (r + 1,) for f in zflag)
    i, c = 2, 1
    np.testing.assert_allclose(zflag[i * m + c][:r], np.asarray(Z)[i, :, c], rtol=0, atol=1e-12)
    np.testing.assert_allclose(zflag[i * m + c][r], np.asarray(V)[i, c], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sys.output(0.0, X.reshape(-1), U.reshape(-1)), X[:, 0].ravel())
    Zb, Vb = interop.flat_from_zflag(zflag, net.state_shape)
    np.testing.assert_array_equal(np.hstack(interop.zflag_from_flat(Zb, Vb)), np.hstack(zflag))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_reverse_round_trip(net: fs.Network, sys: cfs.FlatSystem, seed: int) -> None:
    X, U = _random_point(net, seed)
    zflag = sys.forward(X.reshape(-1), U.reshape(-1), {})
    x, u = sys.reverse(zflag, {})
    np.testing.assert_allclose(x, X.reshape(-1), rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, U.reshape(-1), rtol=0, atol=1e-9)
    back = sys.forward(x, u)
    np.testing.assert_allclose(np.hstack(back), np.hstack(zflag), rtol=0, atol=1e-9)


def test_params_pass_through(net: fs.Network, sys: cfs.FlatSystem) -> None:
    X, U = _random_point(net, 3)
    x, u = X.reshape(-1), U.reshape(-1)
    own = np.hstack(sys.forward(x, u))
    same = np.hstack(sys.forward(x, u, {"mass": np.asarray(net.params["mass"])}))
    np.testing.assert_allclose(same, own, rtol=0, atol=1e-12)
    heavy = {"mass": 1.3}  # a scalar applies to every agent
    zflag = sys.forward(x, u, heavy)
    assert np.abs(np.hstack(zflag) - own).max() > 1e-3  # the thrust means less acceleration
    x2, u2 = sys.reverse(zflag, heavy)
    np.testing.assert_allclose(np.hstack([x2, u2]), np.hstack([x, u]), rtol=0, atol=1e-9)
    with pytest.raises(fs.ShapeError, match=r"unknown parameter\(s\) rho"):
        sys.forward(x, u, {"rho": 1.2})
    with pytest.raises(fs.ShapeError, match=r"x must have 32 entries"):
        sys.forward(x[:-1], u)
    with pytest.raises(fs.ShapeError, match=r"X_example must have 32 entries"):
        interop.to_flatsys(net, np.zeros(3))


def test_reverse_names_a_singular_flag(net: fs.Network, sys: cfs.FlatSystem) -> None:
    Z = np.zeros(net.state_shape)
    Z[:, 0, 1] = [4.0, 3.0, 2.0, 1.0]
    Z[:, 2, 1] = -9.81  # free fall: T = 0, where θ's derivatives divide by T
    with pytest.raises(fs.NonFiniteError, match=r"reverse: state and input is non-finite"):
        sys.reverse(interop.zflag_from_flat(Z, np.zeros((net.n, net.m))))


def test_iosystem_dynamics_equal_the_vector_field(net: fs.Network, sys: cfs.FlatSystem) -> None:
    io = interop.to_iosystem(net, name="swarm")
    assert io.name == "swarm" and (io.nstates, io.ninputs, io.noutputs) == (32, 8, 8)
    for seed in (4, 5):
        X, U = _random_point(net, seed)
        want = np.asarray(net.vector_field(jnp.asarray(X), jnp.asarray(U))).reshape(-1)
        for system in (io, sys):
            got = system.dynamics(0.0, X.reshape(-1), U.reshape(-1))
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(io.output(0.0, X.reshape(-1), U.reshape(-1)), X[:, 0].ravel())


@pytest.fixture(scope="module")
def flight(fc: ModuleType, net: fs.Network) -> dict[str, Any]:
    """The example's pieces on the shared network (``main`` runs in test_examples)."""
    start, target = fc.hover(net, *fc.START), fc.hover(net, *fc.TARGET)
    sys = interop.to_flatsys(net, start[0])
    traj = fc.plan(sys, start, target)
    Xr, Xp = fc.replay_open_loop(net, traj, start[0])
    res = fc.track(net, traj, start[0])
    return {"start": start, "target": target, "sys": sys, "traj": traj, "replay": Xr,
            "planned": Xp, "closed": res}  # fmt: skip


def test_plan_meets_both_ends_and_stays_in_the_domain(
    fc: ModuleType, net: fs.Network, flight: dict
) -> None:
    (X0, _), (Xf, _), Xp = flight["start"], flight["target"], flight["planned"]
    np.testing.assert_allclose(Xp[0], X0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Xp[-1], Xf, rtol=0, atol=1e-9)
    assert fc.check_plan(net, flight["traj"]) > 5.0  # checked map: domain, order, T > 0
    alt = Xp[:, :, 0, 1]
    assert (np.diff(alt, axis=1) < -0.99).all()  # altitude order kept, 1 m or more apart


def test_open_loop_reaches_the_plan(flight: dict) -> None:
    Xr, Xp = flight["replay"], flight["planned"]
    final = np.abs(Xr[-1] - Xp[-1]).max()
    assert final < OPEN_LOOP_TOL, f"open-loop final state off the plan by {final:.2e}"
    assert np.abs(Xr - Xp).max() < OPEN_LOOP_TOL  # and nowhere further off on the way


def test_closed_loop_tracks_the_plan(flight: dict) -> None:
    res, (Xf, _) = flight["closed"], flight["target"]
    assert res.e_pos < CLOSED_LOOP_TOL, res.e_pos
    assert np.abs(np.asarray(res.outputs)[-1] - Xf[:, 0]).max() < 2 * CLOSED_LOOP_TOL


def test_flat_reference_matches_the_plan(net: fs.Network, flight: dict) -> None:
    traj = flight["traj"]
    ref = interop.flat_reference(traj, net)
    t = np.array([0.0, 0.3, 1.7, 3.2, 4.0])
    Z, V = interop.trajectory_flat(traj, t, net)
    for k, tk in enumerate(t):
        Zr, Vr = ref(jnp.asarray(tk))
        np.testing.assert_allclose(np.asarray(Zr), Z[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(Vr), V[k], rtol=0, atol=1e-9)
    Zh, _ = ref(jnp.asarray(9.0))  # past the horizon: holds the (rest) end flag
    np.testing.assert_allclose(np.asarray(Zh), Z[-1], rtol=0, atol=1e-9)
    xd, _ = traj.eval(t[[1, 3]])  # python-control's own evaluation, through reverse
    np.testing.assert_allclose(xd.T, flight["planned"][[300, 3200]].reshape(2, -1), atol=1e-9)
