"""The NMPC's optimal control problem: the plant's model in CasADi and its multiple shooting.

Decision variables w = (X_0, U_0, X_1, …, X_H) of H steps of the plant's own RK4 at the control
period τ, parameters (x0, then p_ref and v_ref at k = 1..H), the least-squares cost and the gaps.
How the solvers read it (X_0 fixed by bounds or by a constraint, the gaps' sign) is decided
here, and so is the one-stage shift of the warm start, which follows this layout.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import numpy as np

from .._errors import FlatswarmError
from ..systems._downwash import Ops, force_formula, torque_formula
from ..systems._quadrotor import QuadrotorParams
from ._options import NMPCOptions

ModelKind = Literal["exact", "nominal"]

#: Per-vehicle state layout, X[i].reshape(-1): (p_x, p_y, v_x, v_y, T, θ, Ṫ, ω); input (T̈, τ).
NX, NU = 8, 2
#: Solvers whose NLP fixes X_0 by bounds (no initial-state constraint in g).
FIXED_X0 = ("fatrop", "sqp-rti-hpipm", "sqp-rti-hpipm-gn")
#: Solvers whose gaps carry HPIPM's sign (F(x_k, u_k) − x_{k+1}: rows [A_k B_k −I]).
HPIPM_SIGN = ("sqp-rti-hpipm", "sqp-rti-hpipm-gn")


def load_casadi() -> Any:
    """The ``casadi`` module, or one error naming the extra that installs it."""
    try:
        import casadi
    except ImportError:  # pragma: no cover - the [nmpc] extra is installed by make test
        raise FlatswarmError(
            "the NMPC baseline needs CasADi: pip install 'flatswarm[nmpc]'"
        ) from None
    return casadi


def casadi_field(
    n: int,
    params: QuadrotorParams,
    vehicles: dict[str, Any],
    model: ModelKind = "exact",
    torque: bool = False,
) -> Any:
    """ẋ = f(x, u) of n planar quadrotors as a CasADi SX function, x (8n,), u (2n,).

    The same equations as :func:`~flatswarm.systems.planar_quadrotor` plus
    :func:`~flatswarm.systems.downwash_coupling` (``"exact"``: every vehicle above acts with its
    thrust; ``"nominal"``: none), in the layout ``X.reshape(n, 8)``.
    """
    ca = load_casadi()
    ops = Ops(ca.sqrt, ca.erf, ca.exp)
    mass = np.broadcast_to(np.asarray(vehicles["mass"], float), (n,))
    inertia = np.broadcast_to(np.asarray(vehicles["inertia"], float), (n,))
    size = np.broadcast_to(np.asarray(vehicles["L"], float), (n,))
    g = params.gravity
    x = ca.SX.sym("x", NX * n)
    u = ca.SX.sym("u", NU * n)
    rows = []
    for i in range(n):  # symbolic construction, once: CasADi, not a jitted loop
        xi = x[NX * i : NX * (i + 1)]
        T, th = xi[4], xi[5]
        ax = -T * ca.sin(th) / mass[i]
        ay = T * ca.cos(th) / mass[i] - g
        om = u[NU * i + 1] / inertia[i]
        if model == "exact":
            for j in range(n):
                if j == i:
                    continue
                xj = x[NX * j : NX * (j + 1)]
                dx, dy = xj[0] - xi[0], xj[1] - xi[1]
                safe = ca.if_else(dy > 0, dy, 1.0)
                F = force_formula(dx, safe, xj[4], size[j], size[i], params.C2, params.C3, ops)
                ay += ca.if_else(dy > 0, F, 0.0) / mass[i]
                if torque:
                    tq = torque_formula(
                        dx, safe, xj[4], size[j], size[i], params.C2, params.C3, ops
                    )
                    om += ca.if_else(dy > 0, tq, 0.0) / inertia[i]
        rows += [xi[2], xi[3], ax, ay, xi[6], xi[7], u[NU * i], om]
    return ca.Function("f", [x, u], [ca.vertcat(*rows)])


def sizes(n: int, o: NMPCOptions) -> tuple[int, int]:
    """(number of decision variables, number of equality constraints) for n vehicles."""
    H, nx, nu = o.horizon, NX * n, NU * n
    ng = H * nx if o.solver in FIXED_X0 else (H + 1) * nx
    return (H * (nx + nu) + nx, ng)


class Transcription(NamedTuple):
    """The NLP of one horizon (CasADi SX) and the bounds on w."""

    w: Any  # decision variables (sizes[0],)
    par: Any  # parameters (nx + 4 n H,)
    J: Any  # cost
    g: Any  # equality constraints (sizes[1],), all = 0
    lbw: np.ndarray
    ubw: np.ndarray
    nx: int
    nu: int
    fixed: bool  # X_0 fixed by lbw = ubw (not by a constraint in g)


def transcribe(
    n: int, dt: float, params: QuadrotorParams, vehicles: dict[str, Any], model: ModelKind,
    torque: bool, o: NMPCOptions,
) -> Transcription:  # fmt: skip
    """Multiple shooting over ``o.horizon`` RK4 steps of ``dt`` (see module)."""
    ca = load_casadi()
    H = o.horizon
    nx, nu = NX * n, NU * n
    f = casadi_field(n, params, vehicles, model, torque)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    h = float(dt)
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    F = ca.Function("F", [x, u], [x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])
    nw = sizes(n, o)[0]
    w = ca.SX.sym("w", nw)
    # Parameters: x0, then p_ref and v_ref (n, 2) at k = 1..H.
    par = ca.SX.sym("par", nx + H * 4 * n)
    Xs = [w[k * (nx + nu) : k * (nx + nu) + nx] for k in range(H + 1)]
    Us = [w[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(H)]
    # The OCP-structured solvers (fatrop, HPIPM) take x_0 as bounds lbx = ubx = x(t): their
    # stage detection wants only the gaps in g; the others keep the constraint X_0 = x(t).
    fixed = o.solver in FIXED_X0
    g = [] if fixed else [Xs[0] - par[:nx]]
    J = 0
    wu = ca.DM(np.tile([o.w_Tddot, o.w_tau], n))
    pos = np.concatenate([[NX * i, NX * i + 1] for i in range(n)])
    vel = pos + 2
    for k in range(H):  # the horizon is unrolled symbolically, once, by CasADi
        gap = Xs[k + 1] - F(Xs[k], Us[k])  # fatrop's sign; HPIPM's is the opposite
        g.append(-gap if o.solver in HPIPM_SIGN else gap)
        ref = par[nx + k * 4 * n : nx + (k + 1) * 4 * n]
        wk = o.terminal if k == H - 1 else 1.0
        ep = Xs[k + 1][pos.tolist()] - ref[: 2 * n]
        ev = Xs[k + 1][vel.tolist()] - ref[2 * n :]
        J += wk * (o.w_pos * ca.sumsqr(ep) + o.w_vel * ca.sumsqr(ev))
        J += ca.sumsqr(ca.sqrt(wu) * Us[k])
    # Thrust bounds on every predicted state (k ≥ 1); everything else is free.
    lbw = np.full(nw, -np.inf)
    ubw = np.full(nw, np.inf)
    hover = np.asarray(vehicles["mass"], float) * params.gravity
    hover = np.broadcast_to(hover, (n,))
    for k in range(1, H + 1):
        at = k * (nx + nu) + NX * np.arange(n) + 4
        lbw[at] = o.thrust_range[0] * hover
        ubw[at] = o.thrust_range[1] * hover
    return Transcription(w, par, J, ca.vertcat(*g), lbw, ubw, nx, nu, fixed)


def shift(
    w: np.ndarray, lx: np.ndarray, lg: np.ndarray, ms: float, iters: float, ok: bool,
    n: int, nx: int, nu: int, fixed: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(U_0 (n, NU), the next warm start w, λ_x, λ_g shifted by one stage, [ms, iterations,
    success]) from one solve; a non-finite warm start counts as a failed solve."""
    U = w[nx : nx + nu].reshape(n, NU)
    # Shift by one stage for the next warm start (the last stage repeats).
    stage = nx + nu
    ws = np.concatenate([w[stage:], w[-stage:]])[: w.size]
    ws[-nx:] = w[-nx:]
    lxs = np.concatenate([lx[stage:], lx[-stage:]])[: lx.size]
    if fixed:  # g: the H gaps
        lgs = np.concatenate([lg[nx:], lg[-nx:]])
    else:  # g: X_0 = x(t), then the gaps
        lgs = np.concatenate([lg[:nx], lg[2 * nx :], lg[-nx:]])
    if not np.all(np.isfinite(ws)):
        ok = False
    return U, ws, lxs, lgs, np.array([ms, iters, 1.0 if ok else 0.0])
