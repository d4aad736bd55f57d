"""How a controller obtains its flat state Z = (y, ẏ, …, y^(r-1)) from what a vehicle measures.

A measurement is a pure object with explicit state (``init`` / ``flat_state`` / ``update``), in the
manner of diffrax's solvers. The simulator hands it an :class:`Observation`: the physical state X
and, when the measurement asks for them (``truth_orders`` > 0), the true flat derivatives
y, ẏ, … up to order ``truth_orders`` − 1 that sensors would report (an accelerometer gives ÿ).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._errors import FlatswarmError
from .._types import Array, FlatState, JointState, VirtualInput
from ..model._coupling import Coupling
from ..model._network import Network


class Observation(NamedTuple):
    """What the vehicles measure at one control instant.

    Attributes:
        X: physical state (N, r, m) (positions, velocities, attitude and thrust for a quadrotor).
        truth: true flat derivatives (N, q, m), q = the measurement's ``truth_orders``, or None.
    """

    X: JointState
    truth: Array | None = None


class ObserverState(NamedTuple):
    """Luenberger observer on the top of the flat chain.

    Attributes:
        xi: estimates (N, n, m) of y^(q-1), …, y^(r-1), n = r − q + 1.
    """

    xi: Array


class AbstractMeasurement(ABC):
    """Turns an :class:`Observation` into the flat state Z (N, r, m) a controller feeds back."""

    def truth_orders(self, r: int) -> int:
        """How many true flat derivatives (y, ẏ, …) it needs, for relative degree r."""
        return 0

    @abstractmethod
    def init(self, obs: Observation, flat_map: FlatMapOfModel, dt: float) -> Any:
        """Initial measurement state."""

    @abstractmethod
    def flat_state(self, state: Any, obs: Observation, flat_map: FlatMapOfModel) -> FlatState:
        """Z (N, r, m) at this instant."""

    @abstractmethod
    def update(self, state: Any, obs: Observation, V: VirtualInput, dt: Array | float) -> Any:
        """State after the control period dt, given the virtual input V (N, m) applied."""


#: Λ of the controller's own model: X -> Z (N, r, m).
FlatMapOfModel = Callable[[JointState], FlatState]


@dataclass(frozen=True)
class ModelBased(AbstractMeasurement):
    """Z = Λ_model(X): the flat state rebuilt from the physical state through a coupling model.

    Args:
        model: the network whose Λ is used; None (default) is the controller's *own* model, the
            paper's reading (NOTES.md item 6a): a Nominal controller then believes its
            acceleration is f̄₂(T, θ), blind to the coupling it does not model. Another network,
            or just another :class:`Coupling` on the controller's subsystems (say the exact
            one), separates what the controller measures from what it cancels.
    """

    model: Network | Coupling | None = None

    def __post_init__(self) -> None:
        if self.model is not None and not isinstance(self.model, (Network, Coupling)):
            raise FlatswarmError("ModelBased(model=...) takes a Network, a Coupling or None")

    def init(self, obs: Observation, flat_map: FlatMapOfModel, dt: float) -> None:
        return None

    def flat_state(self, state: Any, obs: Observation, flat_map: FlatMapOfModel) -> FlatState:
        if self.model is None:
            return flat_map(obs.X)
        net = self.model
        assert isinstance(net, Network), "a Coupling is bound to a network by the controller"
        if tuple(obs.X.shape) != net.state_shape:
            raise FlatswarmError(
                f"ModelBased(model=...) has state shape {net.state_shape}, but the observed "
                f"state is {tuple(obs.X.shape)}"
            )
        _, s2f, _ = net.maps()
        return s2f(obs.X, None, net.params, None)[0]

    def update(self, state: Any, obs: Observation, V: VirtualInput, dt: Array | float) -> None:
        return None


@dataclass(frozen=True)
class AccelerometerObserver(AbstractMeasurement):
    """Measured y, …, y^(q−1) (q = ``measured``) and a Luenberger observer for the rest.

    The observer runs on the chain ŷ^(q−1) → … → ŷ^(r−1) → V with all poles at −``bandwidth``
    (gains from (s + ω)^n, n = r − q + 1), driven by the commanded V and the innovation
    y^(q−1) − ŷ^(q−1), discretized by explicit Euler at the control period. For the planar
    quadrotor (r = 4) the default q = r − 1 = 3 measures position, velocity and acceleration and
    estimates the jerk with a double pole: the paper's "state observer" (NOTES.md item 6b).

    Args:
        bandwidth: ω [rad/s] > 0; explicit Euler needs ω·dt ≤ 1.
        measured: q ≥ 1, the number of measured flat derivatives. None (default): r − 1, all
            but the top one, which the observer estimates (y^(r-1): the jerk for r = 4); q = r
            measures everything and leaves the observer nothing to do.
    """

    bandwidth: float = 20.0
    measured: int | None = None

    def __post_init__(self) -> None:
        b = self.bandwidth
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0:
            raise FlatswarmError(f"observer bandwidth must be a positive number, got {b!r}")
        q = self.measured
        if q is not None and (isinstance(q, bool) or not isinstance(q, int) or q < 1):
            raise FlatswarmError(f"observer 'measured' must be an integer >= 1, got {q!r}")

    def truth_orders(self, r: int) -> int:
        """q: the measured flat derivatives for relative degree r."""
        return max(1, r - 1) if self.measured is None else self.measured

    def gains(self, n: int) -> tuple[float, ...]:
        """L_j = C(n, j+1) ω^(j+1), j = 0..n−1: the characteristic polynomial (s + ω)^n."""
        w = float(self.bandwidth)
        return tuple(math.comb(n, j + 1) * w ** (j + 1) for j in range(n))

    def check(self, r: int, dt: float) -> None:
        """Raise if this observer cannot run on a chain of r orders at period dt."""
        if self.truth_orders(r) > r:
            raise FlatswarmError(
                f"observer measures {self.truth_orders(r)} flat derivatives, but the flat state "
                f"has only r = {r}"
            )
        if self.bandwidth * dt > 1.0:
            raise FlatswarmError(
                f"observer bandwidth {self.bandwidth:g} rad/s is too high for dt = {dt:g} s: "
                f"explicit Euler needs bandwidth·dt <= 1 (at most {1.0 / dt:g} rad/s)"
            )

    def init(self, obs: Observation, flat_map: FlatMapOfModel, dt: float) -> ObserverState:
        assert obs.truth is not None, "the simulator supplies truth_orders flat derivatives"
        r = flat_map_r(obs.X)
        self.check(r, dt)
        top = obs.truth[:, -1]
        n = r - self.truth_orders(r) + 1
        xi = jnp.concatenate([top[:, None], jnp.zeros((top.shape[0], n - 1, top.shape[1]))], 1)
        return ObserverState(xi)

    def flat_state(self, state: Any, obs: Observation, flat_map: FlatMapOfModel) -> FlatState:
        assert obs.truth is not None
        return jnp.concatenate([obs.truth, state.xi[:, 1:]], axis=1)

    def update(
        self, state: Any, obs: Observation, V: VirtualInput, dt: Array | float
    ) -> ObserverState:
        assert obs.truth is not None
        xi = state.xi
        n = xi.shape[1]
        L = self.gains(n)
        innov = obs.truth[:, -1] - xi[:, 0]
        nxt = [xi[:, j + 1] if j + 1 < n else V for j in range(n)]
        rates = jnp.stack([nxt[j] + L[j] * innov for j in range(n)], axis=1)
        return ObserverState(xi + dt * rates)


def flat_map_r(X: JointState) -> int:
    """r from a joint state (N, r, m)."""
    return int(X.shape[1])


def observe(X: JointState, truth: Array | None) -> Observation:
    """An :class:`Observation` (for users driving a controller by hand)."""
    return Observation(jnp.asarray(X), None if truth is None else jnp.asarray(truth))
