"""The NMPC baseline's options: horizon, cost weights and the solver, checked at construction.

:data:`SOLVERS` names every configuration; ``benchmarks/bench_nmpc.py`` times them side by side
and :data:`DEFAULT_SOLVER` is the one ``flatswarm compare`` runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from .._errors import FlatswarmError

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
