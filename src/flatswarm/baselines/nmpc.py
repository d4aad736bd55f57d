"""A centralized CasADi NMPC of planar quadrotors under downwash: what users would pick instead.

Multiple shooting over H steps of the plant's own RK4 at the control period τ, decision variables
(X_0, U_0, X_1, …, X_H) with u = (T̈, τ) the plant's input, solved by IPOPT warm-started from the
shifted previous solution (or, with ``solver="sqp-rti"``, one SQP iteration of CasADi's
``sqpmethod`` with ``qrqp``: a real-time iteration; :data:`SOLVERS` lists the tuned IPOPT, fatrop
and the RTI variants with HPIPM, qpOASES and OSQP, and "sqp-rti-hpipm-gn", a Gauss–Newton RTI
whose QP is built here and solved by HPIPM; ``benchmarks/bench_nmpc.py`` times them side by side).
The model's downwash is the appendix's closed form evaluated on CasADi symbols through
:func:`~flatswarm.systems.force_formula`, the function the JAX plant uses, so the two cannot drift
apart (tests compare the vector fields).

It is an :class:`~flatswarm.control.AbstractController`, so ``flatswarm.simulate`` runs it on
the same plant and computes e_pos the same way as for the flatness controllers: the solve is a
``jax.pure_callback`` inside the compiled loop, and each step reports its solve time, iterations
and solver status (``SimulationResult.diagnostics``). A failed solve still applies the first input
of what the solver returned, and is counted, never hidden.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ..control import AbstractController, Observation
from ..systems._downwash import Ops, force_formula, torque_formula
from ..systems._quadrotor import QuadrotorParams, load_quadrotor_params, vehicle_params

Solver = Literal[
    "ipopt",
    "ipopt-tuned",
    "fatrop",
    "sqp-rti",
    "sqp-rti-hpipm",
    "sqp-rti-qpoases",
    "sqp-rti-osqp",
    "sqp-rti-hpipm-gn",
]
#: Every solver name :class:`NMPCOptions` accepts (see its docstring).
SOLVERS: tuple[str, ...] = (
    "ipopt", "ipopt-tuned", "fatrop", "sqp-rti", "sqp-rti-hpipm", "sqp-rti-qpoases",
    "sqp-rti-osqp", "sqp-rti-hpipm-gn",
)  # fmt: skip
#: The default baseline of ``flatswarm compare``: the fastest configuration of
#: ``benchmarks/bench_nmpc.py`` whose e_pos stays within 2× of converged IPOPT and that fails no
#: solve (benchmarks/results/nmpc.json: 6.4 ms per step at N = 4, e_pos 9.03e-6 against the
#: converged 9.03e-6; "ipopt" 67 ms).
DEFAULT_SOLVER = "sqp-rti-hpipm-gn"
#: The QP solver of each SQP-RTI variant.
_RTI_QP = {"sqp-rti": "qrqp", "sqp-rti-hpipm": "hpipm", "sqp-rti-qpoases": "qpoases",
           "sqp-rti-osqp": "osqp"}  # fmt: skip
#: Solvers whose NLP fixes X_0 by bounds (no initial-state constraint in g).
_FIXED_X0 = ("fatrop", "sqp-rti-hpipm", "sqp-rti-hpipm-gn")
#: The Gauss–Newton real-time iteration: its QP is built here and solved by HPIPM directly.
_GN = "sqp-rti-hpipm-gn"
#: Solvers whose gaps carry HPIPM's sign (F(x_k, u_k) − x_{k+1}: rows [A_k B_k −I]).
_HPIPM_SIGN = ("sqp-rti-hpipm", "sqp-rti-hpipm-gn")
#: Interior-point tolerance when NMPCOptions.tol is None.
_TOL = {"ipopt": 1e-10, "ipopt-tuned": 1e-8, "fatrop": 1e-8}
#: Initial barrier parameter when NMPCOptions.mu_init is None. From the shifted warm start,
#: IPOPT at 1e-9 takes 1 iteration per step where 1e-6 takes 2 and 1e-4 takes 3, at the same
#: e_pos (benchmarks/bench_nmpc.py).
_MU = {"ipopt": 1e-6, "ipopt-tuned": 1e-9, "fatrop": 1e-6}
ModelKind = Literal["exact", "nominal"]

#: Per-vehicle state layout, X[i].reshape(-1): (p_x, p_y, v_x, v_y, T, θ, Ṫ, ω); input (T̈, τ).
NX, NU = 8, 2
#: IPOPT statuses counted as a successful solve.
_IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _casadi() -> Any:
    try:
        import casadi
    except ImportError:  # pragma: no cover - the [nmpc] extra is installed by make test
        raise FlatswarmError(
            "the NMPC baseline needs CasADi: pip install 'flatswarm[nmpc]'"
        ) from None
    return casadi


@dataclass(frozen=True)
class NMPCOptions:
    """Horizon, weights and solver of the NMPC baseline.

    The stage cost at k = 1..H is w_pos‖p_k − p_ref‖² + w_vel‖v_k − v_ref‖² summed over the
    vehicles, plus the input cost w_Tddot·T̈² + w_tau·τ² at k = 0..H−1; the terminal stage (k = H)
    is weighted ``terminal`` times. The inputs are the plant's (T̈ [N/s²], τ [N m]), whose
    reference is zero along the crossing, so the input cost is small and regularizes only.

    Attributes:
        horizon: H ≥ 1 steps of the control period (default 30: 0.3 s at τ = 0.01 s).
        w_pos [1/m²], w_vel [s²/m²], w_Tddot, w_tau: cost weights (see above).
        terminal: weight factor of the last stage.
        solver: one of :data:`SOLVERS`:

            - "ipopt" (default): interior point (MUMPS), warm-started from the shifted solution.
            - "ipopt-tuned": the same NLP as an expanded SX graph, primal and dual warm start,
              ``mu_init`` 1e-9 and ``tol`` 1e-8 (measured: one iteration per step, e_pos
              within 2× of tol 1e-10).
            - "fatrop": CasADi's structure-exploiting OCP interior point (``fatrop``, stage
              structure detected from the multiple-shooting ordering).
            - "sqp-rti", "sqp-rti-hpipm", "sqp-rti-qpoases", "sqp-rti-osqp": a real-time
              iteration, one SQP step of ``sqpmethod`` per control step from the shifted warm
              start, with the QP solver qrqp, HPIPM (Riccati, OCP structure), qpOASES or OSQP.
            - "sqp-rti-hpipm-gn": a Gauss–Newton real-time iteration. The cost is a sum of
              squares of residuals affine in the decision variables, so its Hessian is constant
              and exact; the QP keeps it and drops the dynamics' curvature (the exact RTI's
              Lagrangian Hessian). Each step evaluates the gaps, their Jacobian and the cost
              gradient once (one SX function), solves the QP with HPIPM (OCP structure, built
              once) and takes the full step from the shifted warm start.
        max_iter: iteration limit per step (IPOPT, fatrop; SQP-RTI always does one).
        tol: the interior point's convergence tolerance; None (default): 1e-10 for "ipopt",
            1e-8 for "ipopt-tuned" and "fatrop".
        mu_init: the interior point's initial barrier parameter (default None: 1e-9 for
            "ipopt-tuned", else 1e-6).
        jit: compile the NLP's functions to C with the system's C compiler (``cc -O2``) at
            build time. Measured: at N = 4, H = 30 the exact downwash's Hessian is too large
            a C file for that (gcc had not finished after 500 s), so it is off by default and
            fit for small problems only.
        thrust_range: bounds on T as multiples of the hover thrust m·g (T > 0 keeps the plant in
            its region).
    """

    horizon: int = 30
    w_pos: float = 1e4
    w_vel: float = 1e2
    w_Tddot: float = 1e-4
    w_tau: float = 1e-2
    terminal: float = 10.0
    solver: Solver = "ipopt"
    max_iter: int = 100
    tol: float | None = None
    thrust_range: tuple[float, float] = (0.05, 5.0)
    mu_init: float | None = None
    jit: bool = False

    def __post_init__(self) -> None:
        h = self.horizon
        if isinstance(h, bool) or not isinstance(h, int) or h < 1:
            raise FlatswarmError(f"NMPC horizon must be an integer >= 1 steps, got {h!r}")
        if h > 1000:
            raise FlatswarmError(f"NMPC horizon must be at most 1000 steps, got {h}")
        for f in fields(self):
            if f.name in ("horizon", "solver", "max_iter", "thrust_range", "jit"):
                continue
            v = getattr(self, f.name)
            if v is None and f.name in ("tol", "mu_init"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FlatswarmError(f"NMPC option {f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name in ("w_pos", "tol", "terminal", "mu_init")):
                raise FlatswarmError(f"NMPC option {f.name} must be positive, got {v!r}")
        if self.solver not in SOLVERS:
            raise FlatswarmError(
                f"NMPC solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}"
            )
        if not isinstance(self.jit, bool):
            raise FlatswarmError(f"NMPC option jit must be True or False, got {self.jit!r}")
        it = self.max_iter
        if isinstance(it, bool) or not isinstance(it, int) or it < 1:
            raise FlatswarmError(f"NMPC max_iter must be an integer >= 1, got {it!r}")
        lo, hi = self.thrust_range
        if not (0 < lo < 1 < hi and math.isfinite(hi)):
            raise FlatswarmError(
                f"NMPC thrust_range must satisfy 0 < low < 1 < high (multiples of m·g), got "
                f"{self.thrust_range!r}"
            )


class NMPCState(NamedTuple):
    """The warm start carried from step to step: primal w and multipliers of the last solve."""

    w: Any
    lam_x: Any
    lam_g: Any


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
    ca = _casadi()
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


@dataclass(frozen=True)
class NMPC(AbstractController):
    """Centralized NMPC of n planar quadrotors (see module), tracking a flat reference.

    Args:
        n: number of vehicles.
        reference: the run's ``reference(t) -> (Z_ref (n, 4, 2), V_ref (n, 2))``, the same
            function given to ``simulate``: an MPC needs its preview over the horizon.
        dt: the control period τ [s], also the shooting interval; ``simulate`` must use it.
        model: "exact" (the plant's downwash) or "nominal" (no downwash).
        params: downwash constants and gravity (default: the packaged paper table).
        vehicles: per-vehicle ``{"mass", "inertia", "L"}`` arrays (n,) (default: ``params``'s).
        torque: model the drag torque τ_D too (for plants with ``torque=True``).
        options: :class:`NMPCOptions`.
    """

    n: int
    reference: Any
    dt: float
    model: ModelKind = "exact"
    params: QuadrotorParams | None = None
    vehicles: dict[str, Any] | None = None
    torque: bool = False
    options: NMPCOptions = field(default_factory=NMPCOptions)
    _solver: dict[str, Any] = field(init=False, default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = self.n
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise FlatswarmError(f"NMPC n must be an integer >= 1 vehicles, got {n!r}")
        if self.model not in ("exact", "nominal"):
            raise FlatswarmError(f"NMPC model must be 'exact' or 'nominal', got {self.model!r}")
        if not isinstance(self.options, NMPCOptions):
            raise FlatswarmError("NMPC options must be an NMPCOptions")
        dt = self.dt
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0 < dt < math.inf:
            raise FlatswarmError(f"NMPC dt must be a positive number, got {dt!r}")
        p = self.params if self.params is not None else load_quadrotor_params()
        object.__setattr__(self, "params", p)
        veh = self.vehicles if self.vehicles is not None else vehicle_params(p, n)
        object.__setattr__(self, "vehicles", veh)
        self._build()

    # -- construction -----------------------------------------------------------------------
    @property
    def sizes(self) -> tuple[int, int]:
        """(number of decision variables, number of equality constraints)."""
        H, nx, nu = self.options.horizon, NX * self.n, NU * self.n
        ng = H * nx if self.options.solver in _FIXED_X0 else (H + 1) * nx
        return (H * (nx + nu) + nx, ng)

    def _build(self) -> None:
        ca = _casadi()
        o, n, H = self.options, self.n, self.options.horizon
        assert self.params is not None and self.vehicles is not None
        nx, nu = NX * n, NU * n
        f = casadi_field(n, self.params, self.vehicles, self.model, self.torque)
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        h = float(self.dt)
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        F = ca.Function("F", [x, u], [x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])
        w = ca.SX.sym("w", self.sizes[0])
        # Parameters: x0, then p_ref and v_ref (n, 2) at k = 1..H.
        par = ca.SX.sym("par", nx + H * 4 * n)
        Xs = [w[k * (nx + nu) : k * (nx + nu) + nx] for k in range(H + 1)]
        Us = [w[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(H)]
        # The OCP-structured solvers (fatrop, HPIPM) take x_0 as bounds lbx = ubx = x(t): their
        # stage detection wants only the gaps in g; the others keep the constraint X_0 = x(t).
        fixed = o.solver in _FIXED_X0
        g = [] if fixed else [Xs[0] - par[:nx]]
        J = 0
        wu = ca.DM(np.tile([o.w_Tddot, o.w_tau], n))
        pos = np.concatenate([[NX * i, NX * i + 1] for i in range(n)])
        vel = pos + 2
        for k in range(H):  # the horizon is unrolled symbolically, once, by CasADi
            gap = Xs[k + 1] - F(Xs[k], Us[k])  # fatrop's sign; HPIPM's is the opposite
            g.append(-gap if o.solver in _HPIPM_SIGN else gap)
            ref = par[nx + k * 4 * n : nx + (k + 1) * 4 * n]
            wk = o.terminal if k == H - 1 else 1.0
            ep = Xs[k + 1][pos.tolist()] - ref[: 2 * n]
            ev = Xs[k + 1][vel.tolist()] - ref[2 * n :]
            J += wk * (o.w_pos * ca.sumsqr(ep) + o.w_vel * ca.sumsqr(ev))
            J += ca.sumsqr(ca.sqrt(wu) * Us[k])
        if o.solver == _GN:
            solver = self._gauss_newton(o, w, par, J, ca.vertcat(*g))
        else:
            nlp = {"x": w, "p": par, "f": J, "g": ca.vertcat(*g)}
            name, opts = self._plugin(o, H, nx, nu)
            if o.solver == "fatrop":
                opts["equality"] = [True] * (H * nx)
            solver = ca.nlpsol("nmpc", name, nlp, opts)
        # Thrust bounds on every predicted state (k ≥ 1); everything else is free.
        lbw = np.full(self.sizes[0], -np.inf)
        ubw = np.full(self.sizes[0], np.inf)
        hover = np.asarray(self.vehicles["mass"], float) * self.params.gravity
        hover = np.broadcast_to(hover, (n,))
        for k in range(1, H + 1):
            at = k * (nx + nu) + NX * np.arange(n) + 4
            lbw[at] = o.thrust_range[0] * hover
            ubw[at] = o.thrust_range[1] * hover
        self._solver.update(solver=solver, lbw=lbw, ubw=ubw, nx=nx, nu=nu, fixed=fixed)

    @staticmethod
    def _gauss_newton(o: NMPCOptions, w: Any, par: Any, J: Any, g: Any) -> dict[str, Any]:
        """The Gauss–Newton RTI's pieces: one function (gaps, their Jacobian, cost gradient)
        evaluated once per step, the constant Hessian, and an HPIPM QP built once.

        The cost is a sum of squares of residuals affine in w (p_k − p_ref, v_k − v_ref, u_k),
        so its Hessian JᵀWJ is exact and constant; Gauss–Newton drops only the dynamics'
        curvature λᵀ∇²g, the term that dominated the exact-Hessian RTI's evaluation time.
        """
        ca = _casadi()
        hess = ca.hessian(J, w)[0]
        if ca.depends_on(hess, ca.vertcat(w, par)):  # pragma: no cover - the cost is quadratic
            raise FlatswarmError("the NMPC cost is not a least-squares sum of affine residuals")
        fo: dict[str, Any] = {}
        if o.jit:
            fo.update(jit=True, compiler="shell",
                      jit_options={"flags": ["-O2"], "verbose": False})  # fmt: skip
        jac = ca.jacobian(g, w)
        lin = ca.Function("lin", [w, par], [g, jac, ca.gradient(J, w)], fo)
        h = ca.Function("h", [w, par], [hess])(0, 0)
        # HPIPM's default residual tolerances are not reached here (50 iterations, the step then
        # equal to qrqp's to 8e-9 at N = 2); at 1e-6 it stops after ~5 with the same step.
        res = {k: 1e-6 for k in ("res_g_max", "res_b_max", "res_d_max", "res_m_max")}
        qp = ca.conic("nmpc_qp", "hpipm", {"h": h.sparsity(), "a": jac.sparsity()},
                      {"print_time": False, "error_on_fail": False,
                       "hpipm": {"iter_max": 50, **res}})  # fmt: skip
        return {"lin": lin, "h": h, "qp": qp}

    @staticmethod
    def _plugin(o: NMPCOptions, H: int, nx: int, nu: int) -> tuple[str, dict[str, Any]]:
        """The nlpsol plugin and its options for ``o.solver``."""
        tol = o.tol if o.tol is not None else _TOL.get(o.solver, 1e-8)
        mu = o.mu_init if o.mu_init is not None else _MU.get(o.solver, 1e-6)
        base: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if o.jit:
            base.update(jit=True, compiler="shell",
                        jit_options={"flags": ["-O2"], "verbose": False})  # fmt: skip
        if o.solver in ("ipopt", "ipopt-tuned"):
            ip = {
                "print_level": 0, "sb": "yes", "max_iter": o.max_iter, "tol": tol,
                "acceptable_tol": 1e3 * tol, "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
                "mu_init": mu,
            }  # fmt: skip
            if o.solver == "ipopt-tuned":
                ip.update(linear_solver="mumps", warm_start_slack_bound_push=1e-9,
                          warm_start_bound_frac=1e-9, warm_start_slack_bound_frac=1e-9)  # fmt: skip
                base["expand"] = True
            return "ipopt", {**base, "ipopt": ip}
        if o.solver == "fatrop":
            fo = {"print_level": 0, "max_iter": o.max_iter, "tol": tol, "mu_init": mu}
            return "fatrop", {**base, "expand": True, "structure_detection": "auto",
                              "fatrop": fo}  # fmt: skip
        qp = _RTI_QP[o.solver]
        qpo: dict[str, Any] = {"error_on_fail": False}
        if qp == "qrqp":
            qpo.update(print_iter=False, print_header=False)
        elif qp == "hpipm":
            qpo.update(hpipm={"iter_max": 50})
        elif qp == "qpoases":
            qpo.update(printLevel="none", sparse=False)
        elif qp == "osqp":
            qpo.update(osqp={"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                             "max_iter": 4000, "polish": True}, warm_start_primal=True)  # fmt: skip
        opts = {**base, "max_iter": 1, "print_header": False, "print_iteration": False,
                "print_status": False, "qpsol": qp, "qpsol_options": qpo}  # fmt: skip
        if o.solver != "sqp-rti":
            opts["expand"] = True
        return "sqpmethod", opts

    # -- AbstractController ---------------------------------------------------------------
    @property
    def truth_orders(self) -> int:
        return 0

    def init(self, obs: Observation, dt: float) -> NMPCState:
        """Warm start: every predicted state at x(0), every input zero (hover: T̈ = τ = 0)."""
        if abs(float(dt) - float(self.dt)) > 1e-12 * float(self.dt):
            raise FlatswarmError(
                f"the NMPC was built for dt = {self.dt:g} s but simulate runs dt = {float(dt):g} s"
            )
        if obs.X.shape != (self.n, 4, 2):
            raise FlatswarmError(
                f"the NMPC controls {self.n} planar quadrotors (state (n, 4, 2)), the plant has "
                f"state shape {tuple(obs.X.shape)}"
            )
        H, nu = self.options.horizon, NU * self.n
        x0 = obs.X.reshape(-1)
        stage = jnp.concatenate([x0, jnp.zeros(nu)])
        w = jnp.concatenate([jnp.tile(stage, H), x0])
        return NMPCState(w, jnp.zeros_like(w), jnp.zeros(self.sizes[1]))

    def step(
        self, state: Any, t: Array, obs: Observation, reference: Any
    ) -> tuple[Array, Any, dict[str, Any]]:
        """Solve the horizon's NLP from the measured X (a host callback), apply U_0."""
        H, n = self.options.horizon, self.n
        ts = t + self.dt * jnp.arange(1, H + 1)
        Zr = jax.vmap(lambda s: self.reference(s)[0])(ts)  # (H, n, r, m)
        ref = jnp.concatenate([Zr[:, :, 0].reshape(H, -1), Zr[:, :, 1].reshape(H, -1)], axis=1)
        par = jnp.concatenate([obs.X.reshape(-1), ref.reshape(-1)])
        shapes = (
            jax.ShapeDtypeStruct((n, NU), jnp.float64),
            jax.ShapeDtypeStruct(state.w.shape, jnp.float64),
            jax.ShapeDtypeStruct(state.lam_x.shape, jnp.float64),
            jax.ShapeDtypeStruct(state.lam_g.shape, jnp.float64),
            jax.ShapeDtypeStruct((3,), jnp.float64),
        )
        U, w, lx, lg, stats = jax.pure_callback(
            self._solve, shapes, par, state.w, state.lam_x, state.lam_g,
            vmap_method="sequential",
        )  # fmt: skip
        info = {
            "comm": jnp.full(n, -1, jnp.int32),  # centralized: no communication sets to count
            "diag": {"solve_ms": stats[0], "iterations": stats[1], "success": stats[2]},
        }
        return U, NMPCState(w, lx, lg), info

    def solve(self, X: np.ndarray, t: float, state: NMPCState | None = None) -> dict[str, Any]:
        """One NMPC solve from Python: ``{"U", "state", "solve_ms", "iterations", "success"}``.

        The same call the simulator makes each step, outside jit (for timing one step alone).
        """
        Xa = jnp.asarray(X, jnp.float64)
        st = state if state is not None else self.init(Observation(Xa), self.dt)
        H = self.options.horizon
        ts = t + self.dt * np.arange(1, H + 1)
        Zr = np.stack([np.asarray(self.reference(jnp.asarray(s))[0]) for s in ts])
        ref = np.concatenate([Zr[:, :, 0].reshape(H, -1), Zr[:, :, 1].reshape(H, -1)], axis=1)
        par = np.concatenate([np.asarray(Xa).reshape(-1), ref.reshape(-1)])
        U, w, lx, lg, stats = self._solve(par, st.w, st.lam_x, st.lam_g)
        return {"U": U, "state": NMPCState(w, lx, lg), "solve_ms": float(stats[0]),
                "iterations": int(stats[1]), "success": bool(stats[2])}  # fmt: skip

    def _solve(
        self, par: Any, w0: Any, lam_x: Any, lam_g: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s = self._solver
        nx = s["nx"]
        par, w0 = np.asarray(par, np.float64), np.asarray(w0, np.float64).copy()
        w0[:nx] = par[:nx]  # the measured state replaces the predicted one
        lbw, ubw = s["lbw"], s["ubw"]
        if s["fixed"]:
            lbw, ubw = lbw.copy(), ubw.copy()
            lbw[:nx] = ubw[:nx] = par[:nx]
        if self.options.solver == _GN:
            return self._solve_gn(par, w0, lbw, ubw)
        t0 = time.perf_counter()
        sol = s["solver"](
            x0=w0, p=par, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0,
            lam_x0=np.asarray(lam_x, np.float64), lam_g0=np.asarray(lam_g, np.float64),
        )  # fmt: skip
        ms = 1e3 * (time.perf_counter() - t0)
        st = s["solver"].stats()
        if self.options.solver in ("ipopt", "ipopt-tuned"):
            ok = st.get("return_status") in _IPOPT_OK
        elif self.options.solver == "fatrop":
            ok = bool(st.get("success", False))
        else:
            # One iteration is the method: "maximum iterations" after it is its normal end.
            status = st.get("return_status")
            ok = bool(st.get("success", False)) or status == "Maximum_Iterations_Exceeded"
        iters = float(st.get("iter_count", 0))
        w = np.asarray(sol["x"], np.float64).reshape(-1)
        lx = np.asarray(sol["lam_x"], np.float64).reshape(-1)
        lg = np.asarray(sol["lam_g"], np.float64).reshape(-1)
        return self._shift(w, lx, lg, ms, iters, ok)

    def _solve_gn(
        self, par: np.ndarray, w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One Gauss–Newton SQP step: linearize at the shifted w0, solve the QP, take it whole."""
        gn = self._solver["solver"]
        t0 = time.perf_counter()
        gk, A, grad = gn["lin"](w0, par)
        sol = gn["qp"](h=gn["h"], g=grad, a=A, lba=-gk, uba=-gk, lbx=lbw - w0, ubx=ubw - w0)
        ms = 1e3 * (time.perf_counter() - t0)
        ok = bool(gn["qp"].stats().get("success", False))
        w = w0 + np.asarray(sol["x"], np.float64).reshape(-1)
        lx = np.asarray(sol["lam_x"], np.float64).reshape(-1)
        lg = np.asarray(sol["lam_a"], np.float64).reshape(-1)
        return self._shift(w, lx, lg, ms, 1.0, ok)

    def _shift(
        self, w: np.ndarray, lx: np.ndarray, lg: np.ndarray, ms: float, iters: float, ok: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s = self._solver
        nx, nu = s["nx"], s["nu"]
        U = w[nx : nx + nu].reshape(self.n, NU)
        # Shift by one stage for the next warm start (the last stage repeats).
        stage = nx + nu
        ws = np.concatenate([w[stage:], w[-stage:]])[: w.size]
        ws[-nx:] = w[-nx:]
        lxs = np.concatenate([lx[stage:], lx[-stage:]])[: lx.size]
        if s["fixed"]:  # g: the H gaps
            lgs = np.concatenate([lg[nx:], lg[-nx:]])
        else:  # g: X_0 = x(t), then the gaps
            lgs = np.concatenate([lg[:nx], lg[2 * nx :], lg[-nx:]])
        if not np.all(np.isfinite(ws)):
            ok = False
        return U, ws, lxs, lgs, np.array([ms, iters, 1.0 if ok else 0.0])
