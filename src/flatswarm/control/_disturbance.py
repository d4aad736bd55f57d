"""A disturbance observer in flat space: an extended-state observer on each agent's chain.

Whatever a controller's coupling model gets wrong reaches the flat outputs as a matched
disturbance on the Brunovsky chain, y^(r) = v + d. The observer runs, per agent and per output
axis, on the top of that chain from the highest derivative the vehicle *measures*, extended by d
(and, with ``order`` > 1, its derivatives):

    ξ = (y^(q−1), …, y^(r−1), d, ḋ, …, d^(order−1)),   driven by the applied v,

and corrects the innovation y^(q−1) − ξ₀. The feedback then uses the measured y, …, y^(q−1), the
estimated rest of the chain, and the virtual input becomes v − d̂.

Start-up: the estimate starts from y^(q−1) measured, the unmeasured derivatives at zero and
d̂ = 0 (``start="steady"``: the vehicle starts in steady flight or hover, as the jerk observer's
estimate does). Starting instead from the measurement's own higher derivatives
(``start="measurement"``) starts it wrong by exactly the model's error (a Nominal model under
steady downwash believes an acceleration 0.04 m/s² off, a 10 % mass error ±1 m/s²): while the
estimate converges, the feedback on it injects an impulse of K_r·e into the chain whatever the
bandwidth (the integral of the estimate's error), which the slow flat-space loop takes seconds to
remove. ``warmup`` > 0 blends the estimates in over that many seconds, z_fb = z + σ (ẑ − z),
v − σ d̂ with σ rising linearly from 0 to 1, while the observer already converges on the v
actually applied.

Why the estimated chain and not the measurement's own higher derivatives: under the ``model``
measurement a model's acceleration error e is not a disturbance on y^(r) (its effect there is ë)
but an error in the fed-back ÿ; only a chain that is driven by the measured ẏ sees it.

The observer is discretized exactly at the control period (Φ = exp(A dt)) and its error
dynamics Φ − L C have every pole at exp(−bandwidth·dt) (Ackermann's formula, one measured
output per axis), in the filtered ("current") form: the estimate used at tick k has already seen
the measurement of tick k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ._measurement import AbstractMeasurement, AccelerometerObserver

#: Largest observer order: d and three of its derivatives (beyond, the estimate is all noise).
MAX_ORDER = 4
#: Where the unmeasured part of the estimate starts (see module).
STARTS = ("steady", "measurement")
#: Poles further out than this would be placed on an ill-conditioned observability matrix.
POLE_MARGIN = 1e-9


class DisturbanceGains(NamedTuple):
    """The discretized observer of one axis, shared by every agent and axis.

    Attributes:
        Phi: (n, n) exp(A dt) of the extended chain, n = r − q + 1 + order.
        Gamma: (n,) the applied v's effect over one period.
        M: (n,) filter gain on the innovation y^(q−1) − ξ₀.
        dt: () the period they were designed for [s].
    """

    Phi: Array
    Gamma: Array
    M: Array
    dt: Array


class DisturbanceState(NamedTuple):
    """State of a :class:`DisturbanceObserver` in the controller's state.

    Attributes:
        xi: (N, n, m), each agent's predicted ξ (see module) for this tick.
        age: (N,), each agent's observer's running time [s] (the warm-up blend reads it).
        gains: the discretized observer (:class:`DisturbanceGains`).
    """

    xi: Array
    age: Array
    gains: DisturbanceGains


def _number(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


@dataclass(frozen=True)
class DisturbanceObserver:
    """Extended-state observer of the matched disturbance d in y^(r) = v + d (see module).

    Compose it with any model and measurement:
    ``FlatnessController(model, measurement=..., disturbance=DisturbanceObserver(30.0))``.

    Args:
        bandwidth: ω [rad/s] > 0: every pole of the sampled observer at exp(−ω·dt); ω·dt ≤ 1.
            Higher rejects faster-varying coupling but passes more measurement noise
            (docs/beyond.md has the trade-off).
        order: 1 estimates a piecewise-constant d; k > 1 also its first k − 1 derivatives
            (a ramp, ...), at most ``MAX_ORDER``.
        measured: q, the flat derivatives y, …, y^(q−1) the vehicle truly measures. None
            (default): those of a sensor measurement (its ``truth_orders``), and under the
            ``model`` measurement y and ẏ (position and velocity from motion capture, which a
            coupling acting from order 2 on, as downwash does, leaves exact).
        start: "steady" (default: the unmeasured derivatives start at zero) or "measurement"
            (at the measurement's own values); see module.
        warmup: seconds over which the estimates are blended in (default 0: from the first
            tick; see module).
    """

    bandwidth: float
    order: int = 1
    measured: int | None = None
    start: str = "steady"
    warmup: float = 0.0

    def __post_init__(self) -> None:
        b = self.bandwidth
        if not _number(b) or b <= 0:
            raise FlatswarmError(
                f"disturbance observer bandwidth must be a positive number, got {b!r}"
            )
        k = self.order
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_ORDER:
            raise FlatswarmError(
                f"disturbance observer order must be an integer in 1..{MAX_ORDER}, got {k!r}"
            )
        q = self.measured
        if q is not None and (isinstance(q, bool) or not isinstance(q, int) or q < 1):
            raise FlatswarmError(
                f"disturbance observer 'measured' must be an integer >= 1, got {q!r}"
            )
        if self.start not in STARTS:
            raise FlatswarmError(
                f"disturbance observer 'start' must be one of {', '.join(STARTS)}, got "
                f"{self.start!r}"
            )
        w = self.warmup
        if not _number(w) or w < 0:
            raise FlatswarmError(
                f"disturbance observer 'warmup' must be a number of seconds >= 0, got {w!r}"
            )

    def measured_orders(self, r: int, measurement: AbstractMeasurement) -> int:
        """q for relative degree r under ``measurement`` (see ``measured``)."""
        if self.measured is not None:
            return self.measured
        if isinstance(measurement, AccelerometerObserver) or measurement.truth_orders(r) > 0:
            return min(r, measurement.truth_orders(r))
        return min(2, r)

    def size(self, r: int, q: int) -> int:
        """n = r − q + 1 + order: the chain from y^(q−1) up, and d with its derivatives."""
        return r - q + 1 + self.order

    def check(self, r: int, q: int, dt: float) -> None:
        """Raise if this observer cannot run on a chain of r orders, q measured, at period dt."""
        if q > r:
            raise FlatswarmError(
                f"disturbance observer measures {q} flat derivatives, but the flat state has "
                f"only r = {r}"
            )
        if not _number(dt) or dt <= 0:
            raise FlatswarmError(f"disturbance observer needs a positive period dt, got {dt!r}")
        if self.bandwidth * dt > 1.0:
            raise FlatswarmError(
                f"disturbance observer bandwidth {self.bandwidth:g} rad/s is too high for "
                f"dt = {dt:g} s: the sampled observer needs bandwidth·dt <= 1 (at most "
                f"{1.0 / dt:g} rad/s)"
            )

    def design(self, r: int, q: int, dt: float) -> DisturbanceGains:
        """Φ, Γ and the filter gain M at period dt (checked: :meth:`check`, then the placed
        error dynamics must be stable, else the error says so)."""
        from scipy.linalg import expm

        self.check(r, q, dt)
        n, top = self.size(r, q), r - q  # top: ξ index of y^(r-1), which v drives
        A = np.eye(n, k=1)  # a chain: y^(r) = v + d, and d^(order) = 0
        B = np.zeros(n)
        B[top] = 1.0
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n] = A * dt, B * dt
        E = expm(aug)
        Phi, Gamma = E[:n, :n], E[:n, n]
        C = np.zeros(n)
        C[0] = 1.0
        lam = math.exp(-self.bandwidth * dt)
        # Ackermann: L = p(Φ) O⁻¹ eₙ with p(z) = (z − λ)ⁿ, for the output ξ₀.
        O = np.stack([C @ np.linalg.matrix_power(Phi, k) for k in range(n)])
        pPhi = np.linalg.matrix_power(Phi - lam * np.eye(n), n)
        L = pPhi @ np.linalg.solve(O, np.eye(n)[:, -1])
        M = np.linalg.solve(Phi, L)
        rho = float(np.max(np.abs(np.linalg.eigvals(Phi - np.outer(L, C)))))
        if not np.all(np.isfinite(M)) or rho >= 1.0 - POLE_MARGIN:
            raise FlatswarmError(
                f"disturbance observer bandwidth {self.bandwidth:g} rad/s at dt = {dt:g} s "
                f"gives unstable error dynamics (spectral radius {rho:.6g}); lower the "
                "bandwidth or the order"
            )
        return DisturbanceGains(
            jnp.asarray(Phi), jnp.asarray(Gamma), jnp.asarray(M), jnp.asarray(dt, jnp.float64)
        )

    # -- one agent (pure; vmapped over agents by the controller) ---------------------------
    def agent_init(self, z: Array, q: int) -> Array:
        """ξ (n, m) at the first tick: the measured y^(q−1), the rest as ``start`` says, d̂ = 0."""
        z = jnp.asarray(z)
        rest = z[q:] if self.start == "measurement" else jnp.zeros_like(z[q:])
        tail = jnp.zeros((self.order, z.shape[-1]), z.dtype)
        return jnp.concatenate([z[q - 1 : q], rest, tail], 0)

    def agent_correct(
        self, xi: Array, age: Array, z: Array, q: int, gains: DisturbanceGains
    ) -> tuple[Array, Array, Array]:
        """(z_fb (r, m), applied d̂ (m,), filtered ξ (n, m)) from the predicted ξ, the
        observer's age [s] and this tick's measurement z (r, m): y, …, y^(q−1) measured, the
        rest estimated, both blended in over the warm-up."""
        r = z.shape[0]
        xf = xi + gains.M[:, None] * (z[q - 1] - xi[0])[None, :]
        w = float(self.warmup)
        sigma = jnp.clip(age / w, 0.0, 1.0) if w > 0 else jnp.ones_like(age)
        z_fb = jnp.concatenate([z[:q], z[q:] + sigma * (xf[1 : r - q + 1] - z[q:])], 0)
        return z_fb, sigma * xf[r - q + 1], xf

    def agent_predict(self, xf: Array, v: Array, gains: DisturbanceGains) -> Array:
        """Next tick's predicted ξ from the filtered one and the applied v (m,)."""
        return gains.Phi @ xf + gains.Gamma[:, None] * v[None, :]
