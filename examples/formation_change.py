"""A formation change planned by python-control on a coupled network, flown by flatswarm.

Four planar quadrotors under exact downwash hover in a stack 1 m apart at x = 0. In 4 s they
move 2 m sideways and spread to 1.5 m apart, the lowest vehicle holding its altitude. flatswarm
hands the whole coupled network to python-control as one ``FlatSystem`` (``flatswarm.interop``):

1. ``control.flatsys.point_to_point`` plans the change with a ``BezierFamily`` basis, rest to
   rest (hover start and hover target, both trimmed for the true downwash);
2. ``control.input_output_response`` replays the planned inputs open-loop on the network's
   dynamics (``to_iosystem``): the final state lands on the target up to the replay's drift;
3. Algorithm 1 (``FlatnessController`` with the exact model) tracks the plan in closed loop.

Every vehicle's altitude moves by the same Bezier shape, so the stack keeps its altitude order
(index 0 highest) throughout, the order the exact model needs.

Run: ``.venv/bin/python examples/formation_change.py``.
"""

from __future__ import annotations

import time
from typing import Any

import control
import control.flatsys as cfs
import jax
import jax.numpy as jnp
import numpy as np

import flatswarm as fs
from flatswarm import interop
from flatswarm.systems import downwash_coupling, planar_quadrotor, vehicle_params

N = 4
T_F = 4.0  # horizon [s]
START = (0.0, np.array([4.0, 3.0, 2.0, 1.0]))  # x [m], altitudes [m], index 0 highest
TARGET = (2.0, np.array([5.5, 4.0, 2.5, 1.0]))
#: Bezier degree 9: 10 coefficients per flat output, the fewest that meet both end flags
#: (y..y^(4) at t = 0 and T_F; point_to_point needs 2·(nstates + ninputs) = 80 in all).
BEZIER_COEFFS = 10
#: Replay grid: input_output_response interpolates the inputs linearly between these points,
#: the replay's main error (O(h²), integrated open-loop through four integrators).
REPLAY_POINTS = 4001
REPLAY_TOL = 1e-10  # solve_ivp rtol = atol
DT = 0.01  # closed-loop control period [s]


def network() -> fs.Network:
    """The plant and the planner's model: exact downwash, the paper's vehicles."""
    return fs.Network(
        planar_quadrotor(), n=N, coupling=downwash_coupling(), params=vehicle_params(n=N)
    )


def hover(net: fs.Network, x: float, altitudes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hover state and input at a formation, trimmed for the true downwash (checked map)."""
    Z = np.zeros(net.state_shape)
    Z[:, 0, 0], Z[:, 0, 1] = x, altitudes
    X, U = net.flat_to_state(jnp.asarray(Z), jnp.zeros((net.n, net.m)))
    return np.asarray(X), np.asarray(U)


def plan(
    sys: cfs.FlatSystem, start: tuple[np.ndarray, np.ndarray], target: tuple[np.ndarray, np.ndarray]
) -> cfs.SystemTrajectory:
    """python-control's own rest-to-rest plan on the joint flat system."""
    (X0, U0), (Xf, Uf) = start, target
    return cfs.point_to_point(
        sys, T_F, X0.reshape(-1), U0.reshape(-1), Xf.reshape(-1), Uf.reshape(-1),
        basis=cfs.BezierFamily(BEZIER_COEFFS, T_F),
    )  # fmt: skip


def planned(
    net: fs.Network, traj: cfs.SystemTrajectory, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The plan's states (T, N, r, m) and inputs (T, N, m) at times t, in one vmapped (Φ, Ψ)."""
    Z, V = interop.trajectory_flat(traj, t, net)
    X, U = jax.jit(jax.vmap(net.pure_flat_to_state))(Z, V)
    return np.asarray(X), np.asarray(U)


def check_plan(net: fs.Network, traj: cfs.SystemTrajectory, points: int = 9) -> float:
    """Run the plan through the checked map at a few instants (domain, altitude order, T > 0,
    round trip); returns the smallest thrust along a dense sample."""
    Z, V = interop.trajectory_flat(traj, np.linspace(0.0, T_F, points), net)
    for k in range(points):
        net.flat_to_state(jnp.asarray(Z[k]), jnp.asarray(V[k]))
    X, _ = planned(net, traj, np.linspace(0.0, T_F, 401))
    return float(X[:, :, 2, 0].min())


def replay_open_loop(
    net: fs.Network, traj: cfs.SystemTrajectory, X0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The planned inputs, sampled on the replay grid, applied open-loop to f(X, U).

    Returns the replayed and the planned states, both (T, N, r, m).
    """
    t = np.linspace(0.0, T_F, REPLAY_POINTS)
    Xp, Up = planned(net, traj, t)
    resp = control.input_output_response(
        interop.to_iosystem(net), t, Up.reshape(t.size, -1).T, X0.reshape(-1),
        solve_ivp_method="RK45", solve_ivp_kwargs={"rtol": REPLAY_TOL, "atol": REPLAY_TOL},
    )  # fmt: skip
    return np.asarray(resp.states).T.reshape(Xp.shape), Xp


def track(net: fs.Network, traj: cfs.SystemTrajectory, X0: np.ndarray) -> fs.SimulationResult:
    """Algorithm 1 with the exact model tracks the plan's flat outputs and derivatives."""
    ctrl = fs.FlatnessController(net)
    return fs.simulate(net, ctrl, X0, interop.flat_reference(traj, net), t1=T_F, dt=DT)


def main() -> dict[str, Any]:
    t_start = time.perf_counter()
    net = network()
    X0, U0 = hover(net, *START)
    Xf, Uf = hover(net, *TARGET)
    sys = interop.to_flatsys(net, X0)
    roundtrip = float(np.abs(sys.reverse(sys.forward(X0, U0))[0] - X0.reshape(-1)).max())

    tic = time.perf_counter()
    traj = plan(sys, (X0, U0), (Xf, Uf))
    t_plan = time.perf_counter() - tic
    Z_end, V_end = interop.trajectory_flat(traj, [T_F], net)
    x_end, _ = sys.reverse(interop.zflag_from_flat(Z_end[0], V_end[0]))
    plan_error = float(np.abs(x_end - Xf.reshape(-1)).max())
    min_thrust = check_plan(net, traj)
    print(f"plan: point_to_point in {t_plan:.2f} s, planned final state off the target by "
          f"{plan_error:.1e}, thrust >= {min_thrust:.2f} N along it")  # fmt: skip

    tic = time.perf_counter()
    Xr, Xp = replay_open_loop(net, traj, X0)
    t_replay = time.perf_counter() - tic
    final = np.abs(Xr[-1] - Xf)
    open_err = float(final.max())
    print(f"open loop (input_output_response, {REPLAY_POINTS} input samples, {t_replay:.1f} s): "
          f"final state off the target by {open_err:.1e} (position {final[:, 0].max():.1e} m), "
          f"off the plan anywhere by {np.abs(Xr - Xp).max():.1e}")  # fmt: skip

    tic = time.perf_counter()
    res = track(net, traj, X0)
    t_closed = time.perf_counter() - tic
    closed_final = float(np.abs(np.asarray(res.outputs)[-1] - Xf[:, 0]).max())
    print(
        f"closed loop (exact model, dt = {DT} s, {t_closed:.1f} s): e_pos = {res.e_pos:.1e} m, "
        f"e_max = {res.e_max:.1e} m, final position off the target by {closed_final:.1e} m"
    )
    total = time.perf_counter() - t_start
    print(f"total {total:.1f} s")
    return {
        "roundtrip_error": roundtrip,
        "plan_final_error": plan_error,
        "min_thrust": min_thrust,
        "open_loop_final_error": open_err,
        "open_loop_final_position_error": float(final[:, 0].max()),
        "open_loop_max_deviation": float(np.abs(Xr - Xp).max()),
        "closed_loop_e_pos": res.e_pos,
        "closed_loop_e_max": res.e_max,
        "closed_loop_final_position_error": closed_final,
        "wall_s": total,
    }


if __name__ == "__main__":
    main()
