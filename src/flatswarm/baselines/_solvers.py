"""The NMPC's solver configurations: one per name of :data:`~._options.SOLVERS`, built once
from the transcription, and the one solve each makes per control step.

IPOPT (plain and tuned) and fatrop are interior points run to convergence; the SQP-RTI variants
make one ``sqpmethod`` iteration with qrqp, HPIPM, qpOASES or OSQP; "sqp-rti-hpipm-gn" is a
Gauss–Newton real-time iteration whose QP is built here and solved by HPIPM directly.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .._errors import FlatswarmError
from ._options import NMPCOptions
from ._transcription import Transcription, load_casadi

#: The QP solver of each SQP-RTI variant.
_RTI_QP = {"sqp-rti": "qrqp", "sqp-rti-hpipm": "hpipm", "sqp-rti-qpoases": "qpoases",
           "sqp-rti-osqp": "osqp"}  # fmt: skip
#: The Gauss–Newton real-time iteration: its QP is built here and solved by HPIPM directly.
GN = "sqp-rti-hpipm-gn"
#: Interior-point tolerance when NMPCOptions.tol is None.
_TOL = {"ipopt": 1e-10, "ipopt-tuned": 1e-8, "fatrop": 1e-8}
#: Initial barrier parameter when NMPCOptions.mu_init is None. From the shifted warm start,
#: IPOPT at 1e-9 takes 1 iteration per step where 1e-6 takes 2 and 1e-4 takes 3, at the same
#: e_pos (benchmarks/bench_nmpc.py).
_MU = {"ipopt": 1e-6, "ipopt-tuned": 1e-9, "fatrop": 1e-6}
#: IPOPT statuses counted as a successful solve.
_IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: One solve's (w, λ_x, λ_g, ms, iterations, success), before the warm start's shift.
Solved = tuple[np.ndarray, np.ndarray, np.ndarray, float, float, bool]


def build_solver(o: NMPCOptions, ocp: Transcription) -> Any:
    """The solver ``o.solver`` of the NLP ``ocp``: a CasADi ``nlpsol``, or the Gauss–Newton
    RTI's pieces (a dict, see :func:`_gauss_newton`)."""
    if o.solver == GN:
        return _gauss_newton(o, ocp.w, ocp.par, ocp.J, ocp.g)
    ca = load_casadi()
    nlp = {"x": ocp.w, "p": ocp.par, "f": ocp.J, "g": ocp.g}
    name, opts = _plugin(o)
    if o.solver == "fatrop":
        opts["equality"] = [True] * (o.horizon * ocp.nx)
    return ca.nlpsol("nmpc", name, nlp, opts)


def _gauss_newton(o: NMPCOptions, w: Any, par: Any, J: Any, g: Any) -> dict[str, Any]:
    """The Gauss–Newton RTI's pieces: one function (gaps, their Jacobian, cost gradient)
    evaluated once per step, the constant Hessian, and an HPIPM QP built once.

    The cost is a sum of squares of residuals affine in w (p_k − p_ref, v_k − v_ref, u_k),
    so its Hessian JᵀWJ is exact and constant; Gauss–Newton drops only the dynamics'
    curvature λᵀ∇²g, the term that dominated the exact-Hessian RTI's evaluation time.
    """
    ca = load_casadi()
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


def _plugin(o: NMPCOptions) -> tuple[str, dict[str, Any]]:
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


def solve_once(
    name: str, solver: Any, par: np.ndarray, w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
    lam_x: Any, lam_g: Any,
) -> Solved:  # fmt: skip
    """One control step's solve by the solver ``name`` (built by :func:`build_solver`) from
    the warm start w0 (its X_0 already the measured state) and multipliers."""
    if name == GN:
        return _solve_gn(solver, par, w0, lbw, ubw)
    t0 = time.perf_counter()
    sol = solver(
        x0=w0, p=par, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0,
        lam_x0=np.asarray(lam_x, np.float64), lam_g0=np.asarray(lam_g, np.float64),
    )  # fmt: skip
    ms = 1e3 * (time.perf_counter() - t0)
    st = solver.stats()
    if name in ("ipopt", "ipopt-tuned"):
        ok = st.get("return_status") in _IPOPT_OK
    elif name == "fatrop":
        ok = bool(st.get("success", False))
    else:
        # One iteration is the method: "maximum iterations" after it is its normal end.
        status = st.get("return_status")
        ok = bool(st.get("success", False)) or status == "Maximum_Iterations_Exceeded"
    iters = float(st.get("iter_count", 0))
    w = np.asarray(sol["x"], np.float64).reshape(-1)
    lx = np.asarray(sol["lam_x"], np.float64).reshape(-1)
    lg = np.asarray(sol["lam_g"], np.float64).reshape(-1)
    return w, lx, lg, ms, iters, ok


def _solve_gn(
    gn: dict[str, Any], par: np.ndarray, w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray
) -> Solved:
    """One Gauss–Newton SQP step: linearize at the shifted w0, solve the QP, take it whole."""
    t0 = time.perf_counter()
    gk, A, grad = gn["lin"](w0, par)
    sol = gn["qp"](h=gn["h"], g=grad, a=A, lba=-gk, uba=-gk, lbx=lbw - w0, ubx=ubw - w0)
    ms = 1e3 * (time.perf_counter() - t0)
    ok = bool(gn["qp"].stats().get("success", False))
    w = w0 + np.asarray(sol["x"], np.float64).reshape(-1)
    lx = np.asarray(sol["lam_x"], np.float64).reshape(-1)
    lg = np.asarray(sol["lam_a"], np.float64).reshape(-1)
    return w, lx, lg, ms, 1.0, ok
