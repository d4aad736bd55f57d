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

This module is that controller; its options are in ``_options.py``, the optimal control problem
(the CasADi model, the multiple shooting, the warm start's shift) in ``_transcription.py``, and
the solver configurations in ``_solvers.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ..control import AbstractController, Observation
from ..systems._quadrotor import QuadrotorParams, load_quadrotor_params, vehicle_params
from ._options import DEFAULT_SOLVER, SOLVERS, NMPCOptions, Solver
from ._solvers import build_solver, solve_once
from ._transcription import NU, NX, ModelKind, casadi_field, shift, transcribe
from ._transcription import sizes as nlp_sizes

__all__ = [
    "DEFAULT_SOLVER",
    "NMPC",
    "NU",
    "NX",
    "SOLVERS",
    "ModelKind",
    "NMPCOptions",
    "NMPCState",
    "Solver",
    "casadi_field",
]


class NMPCState(NamedTuple):
    """The warm start carried from step to step: primal w and multipliers of the last solve."""

    w: Any
    lam_x: Any
    lam_g: Any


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
        return nlp_sizes(self.n, self.options)

    def _build(self) -> None:
        assert self.params is not None and self.vehicles is not None
        o = self.options
        ocp = transcribe(self.n, self.dt, self.params, self.vehicles, self.model, self.torque, o)
        solver = build_solver(o, ocp)
        self._solver.update(
            solver=solver, lbw=ocp.lbw, ubw=ocp.ubw, nx=ocp.nx, nu=ocp.nu, fixed=ocp.fixed
        )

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
        got = solve_once(self.options.solver, s["solver"], par, w0, lbw, ubw, lam_x, lam_g)
        return shift(*got, n=self.n, nx=nx, nu=s["nu"], fixed=s["fixed"])
