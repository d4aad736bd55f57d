"""Faults for robustness studies: noisy sensors and lost messages, as pure wrappers.

Both wrappers draw their randomness with ``jax.random`` from a key folded with a step counter
kept in their own state, so a run is a pure function of its key: the key may be traced, and a
study vmaps one compiled loop over many seeds. With the fault switched off (σ = 0, loss = 0) each
reproduces the run it wraps bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, ShapeError
from .._types import Array, FlatState, JointInput, VirtualInput
from ..model._network import Network
from ..neighbours._cells import CellList, NeighbourCache
from ._controller import FlatnessController
from ._interface import AbstractController, AgentView, ControllerState, ReferenceValue
from ._measurement import AbstractMeasurement, FlatMapOfModel, ModelBased, Observation

#: Most agents :class:`LossyLinks` holds buffers for: each keeps every sender's last (z, v), an
#: (N, N, r, m) array, 64 MiB for the planar quadrotor at this N.
LOSSY_MAX_AGENTS = 1024
#: Relative degree used to ask a measurement, at construction, how many orders it can measure at
#: most (the real r is checked again when the controller starts).
_PROBE_R = 64


def _traced(x: Any) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


class NoisyState(NamedTuple):
    """State of a :class:`NoisySensor`.

    Attributes:
        inner: the wrapped measurement's state.
        step: () int32, the control step the next observation belongs to (folded into the key).
    """

    inner: Any
    step: Array


@dataclass(frozen=True, eq=False)
class NoisySensor(AbstractMeasurement):
    """Gaussian sensor noise on the measured flat derivatives, around any measurement.

    The measured derivative of order k (``obs.truth[:, k]``: p, v, a for the planar quadrotor
    with ``AccelerometerObserver(measured=3)``) gets N(0, σ_k²) noise, independent per agent,
    component and control step, k < len(σ). The noise of step k is drawn from
    ``fold_in(key, k)``, so ``flat_state`` and ``update`` at one step see the same reading, and
    ``init`` sees the reading of step 0.

    Args:
        inner: the measurement to corrupt; it must measure at least len(σ) orders.
        sigma: σ_k ≥ 0 per order, in the units of that derivative ([m], [m/s], [m/s²], …); a
            traced array (a vmapped study) is taken unchecked.
        key: a ``jax.random`` key (may be traced).
    """

    inner: AbstractMeasurement
    sigma: Any
    key: Any

    def __post_init__(self) -> None:
        if not isinstance(self.inner, AbstractMeasurement):
            raise FlatswarmError("NoisySensor(inner=...) must be an AbstractMeasurement")
        if isinstance(self.sigma, (int, float)) and not isinstance(self.sigma, bool):
            raise FlatswarmError(
                "NoisySensor 'sigma' must be one σ per measured order, e.g. (σ_p, σ_v, σ_a), "
                f"got the number {self.sigma!r}"
            )
        if not _traced(self.sigma):
            try:
                s = np.asarray(self.sigma, dtype=np.float64)
            except (TypeError, ValueError):
                raise FlatswarmError(
                    f"NoisySensor 'sigma' must be numbers, got {self.sigma!r}"
                ) from None
            if s.ndim != 1 or s.size == 0:
                raise FlatswarmError(
                    f"NoisySensor 'sigma' must be a non-empty sequence, got shape {s.shape}"
                )
            if not np.all(np.isfinite(s)) or np.any(s < 0):
                raise FlatswarmError(
                    f"NoisySensor 'sigma' must be finite and >= 0, got {tuple(s.tolist())}"
                )
            object.__setattr__(self, "sigma", tuple(float(v) for v in s))
        else:
            sig = jnp.asarray(jnp.stack(list(self.sigma)) if isinstance(self.sigma, (tuple, list))
                              else self.sigma, jnp.float64)  # fmt: skip
            if sig.ndim != 1 or sig.shape[0] == 0:
                raise FlatswarmError("NoisySensor 'sigma' must be 1-D (one σ per measured order)")
            object.__setattr__(self, "sigma", sig)
        self._check_orders(self.inner.truth_orders(_PROBE_R))

    @property
    def orders(self) -> int:
        """len(σ): the number of noisy orders."""
        return len(self.sigma) if isinstance(self.sigma, tuple) else int(self.sigma.shape[0])

    def _check_orders(self, measured: int) -> None:
        if measured >= self.orders:
            return
        if measured == 0:
            why = " (it rebuilds Z from the state)" if isinstance(self.inner, ModelBased) else ""
            raise FlatswarmError(
                f"NoisySensor: noise on {self.orders} orders (p, v, a, …) needs a measurement "
                f"that measures them, e.g. AccelerometerObserver(measured={self.orders}); "
                f"{type(self.inner).__name__} measures none{why}"
            )
        raise FlatswarmError(
            f"NoisySensor: 'sigma' has {self.orders} orders, but {type(self.inner).__name__} "
            f"measures only {measured}"
        )

    def truth_orders(self, r: int) -> int:
        """The wrapped measurement's (the noise adds no order)."""
        return self.inner.truth_orders(r)

    def check(self, r: int, dt: float) -> None:
        """Raise if the wrapped measurement cannot run, or measures fewer than len(σ) orders."""
        self._check_orders(self.inner.truth_orders(r))
        inner_check = getattr(self.inner, "check", None)
        if inner_check is not None:
            inner_check(r, dt)

    def noisy(self, obs: Observation, step: Array) -> Observation:
        """``obs`` with the noise of control step ``step`` on its measured orders."""
        if obs.truth is None:
            raise FlatswarmError("NoisySensor: the observation carries no measured derivatives")
        sig = jnp.asarray(self.sigma, dtype=jnp.float64)
        q = sig.shape[0]
        n, _, m = obs.truth.shape
        w = jax.random.normal(jax.random.fold_in(self.key, step), (n, q, m), dtype=jnp.float64)
        # x + (−0.0) is x for every x, signed zeros included: σ = 0 leaves the reading exact.
        noise = jnp.where(sig[None, :, None] > 0, sig[None, :, None] * w, -0.0)
        return obs._replace(truth=obs.truth.at[:, :q].add(noise))

    def init(self, obs: Observation, flat_map: FlatMapOfModel, dt: float) -> NoisyState:
        step = jnp.asarray(0, jnp.int32)
        return NoisyState(self.inner.init(self.noisy(obs, step), flat_map, dt), step)

    def flat_state(self, state: Any, obs: Observation, flat_map: FlatMapOfModel) -> FlatState:
        return self.inner.flat_state(state.inner, self.noisy(obs, state.step), flat_map)

    def update(self, state: Any, obs: Observation, V: VirtualInput, dt: Array | float) -> Any:
        inner = self.inner.update(state.inner, self.noisy(obs, state.step), V, dt)
        return NoisyState(inner, state.step + 1)


class LossyState(NamedTuple):
    """State of :class:`LossyLinks`.

    Attributes:
        inner: the wrapped controller's :class:`ControllerState`.
        z: (N, N, r, m), z[i, j] = the last z^j agent i received (its own: always current).
        v: (N, N, m), the same for v^j.
        step: () int32, the control step (folded into the key).
    """

    inner: ControllerState
    z: Array
    v: Array
    step: Array

    @property
    def neighbours(self) -> NeighbourCache | None:
        """The wrapped controller's model list (reported through :meth:`LossyLinks.list_stats`)."""
        return self.inner.neighbours


@dataclass(frozen=True, eq=False)
class LossyLinks(AbstractController):
    """Algorithm 1 with lost (z^j, v^j) messages, under the runtime's ``--on-missing hold``.

    Every agent keeps the last (z^j, v^j) it received from every sender j. At control step k the
    message from j to i is lost when a uniform draw from ``fold_in(key, k)``, one per (receiver,
    sender), is below ``loss``; agent i then uses its held copy. Its own data is never lost, and
    step 0 always delivers, so that every agent holds a value of every sender (the runtime
    leaves out a member it never heard from; here there is none). u^i is the per-agent Ψ^i of
    the wrapped controller (:meth:`FlatnessController.agent_input`) on its held view of its
    members; with loss = 0 it is ``per_agent=True``'s run bit for bit.

    The runtime's vehicle only holds what its members sent; here every sender is held, as if
    each agent heard the whole broadcast: a new member's lost message is replaced by its last
    broadcast, not left out.

    Args:
        controller: the wrapped controller (its model must allow ``per_agent=True``).
        loss: probability in [0, 1) that one message is lost (a traced value: unchecked).
        key: a ``jax.random`` key (may be traced).
    """

    controller: FlatnessController
    loss: Any
    key: Any
    _ctrl: FlatnessController = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.controller, FlatnessController):
            raise ShapeError("LossyLinks(controller=...) must be a FlatnessController")
        if not _traced(self.loss):
            q = self.loss
            ok = isinstance(q, (int, float, np.floating, np.integer, jax.Array))
            ok = ok and not isinstance(q, bool) and np.ndim(q) == 0
            if not ok or not (math.isfinite(float(q)) and 0.0 <= float(q) < 1.0):
                raise FlatswarmError(f"LossyLinks 'loss' must be a number in [0, 1), got {q!r}")
        n = self.controller.model.n
        if n > LOSSY_MAX_AGENTS:
            raise FlatswarmError(
                f"LossyLinks holds every sender's last message per agent, (N, N, r, m) values; "
                f"N = {n} exceeds its limit of {LOSSY_MAX_AGENTS} agents"
            )
        # per_agent=True runs the wrapped controller's own checks of per-agent evaluation.
        ctrl = self.controller
        if not ctrl.per_agent:
            ctrl = replace(ctrl, per_agent=True)
        object.__setattr__(self, "_ctrl", ctrl)

    @property
    def model(self) -> Network:
        """The wrapped controller's model (the simulator checks shapes and order against it)."""
        return self.controller.model

    @property
    def truth_orders(self) -> int:
        return self._ctrl.truth_orders

    @property
    def message_bytes(self) -> int:
        return self._ctrl.message_bytes

    # The wrapped controller's lists and model, through the interface the simulator reads.
    def neighbour_lists(self) -> dict[str, CellList]:
        return self._ctrl.neighbour_lists()

    def list_stats(self, state: Any) -> dict[str, Array]:
        return self._ctrl.list_stats(state.inner)

    @property
    def model_name(self) -> str | None:
        return self._ctrl.model_name

    @property
    def state_shape(self) -> tuple[int, int, int]:
        return self._ctrl.state_shape

    def init(self, obs: Observation, dt: float) -> LossyState:
        """The wrapped controller's state and empty buffers (step 0 fills them)."""
        inner = self._ctrl.init(obs, dt)
        n, r, m = self.model.state_shape
        z = jnp.zeros((n, n, r, m), jnp.float64)
        v = jnp.zeros((n, n, m), jnp.float64)
        return LossyState(inner, z, v, jnp.asarray(0, jnp.int32))

    def delivered(self, step: Array) -> Array:
        """(N, N) bool, [i, j]: agent i receives j's message at ``step``."""
        n = self.model.n
        u = jax.random.uniform(jax.random.fold_in(self.key, step), (n, n), dtype=jnp.float64)
        return (u >= self.loss) | jnp.eye(n, dtype=bool) | (step == 0)

    def step(
        self, state: LossyState, t: Array, obs: Observation, reference: ReferenceValue
    ) -> tuple[JointInput, LossyState, dict[str, Array]]:
        """As :meth:`FlatnessController.step`, with each u^i from agent i's held view.

        ``info`` adds ``lost``: () int32, the messages lost among the members' this step.
        """
        c, inner = self._ctrl, state.inner
        Z, V, cache, nb = c.flat_feedback(inner, obs, reference)
        got = self.delivered(state.step)
        held_z = jnp.where(got[:, :, None, None], Z[None], state.z)
        held_v = jnp.where(got[:, :, None], V[None], state.v)
        ids, mask = c.members(obs.X, nb)
        n = ids.shape[0]
        rows = jnp.arange(n)[:, None]
        view = AgentView(jnp.arange(n, dtype=jnp.int32), ids, mask, held_z[rows, ids],
                         held_v[rows, ids])  # fmt: skip
        U = jax.vmap(c.agent_input)(view)
        meas = c.meas.update(inner.measurement, obs, V, inner.dt)
        lost = jnp.sum(mask & ~got[rows, ids]).astype(jnp.int32)
        info = {"Z": Z, "V": V, **c.comm_info(obs.X, nb), "lost": lost}
        dist = c.next_disturbance(inner, Z, reference)
        new = LossyState(ControllerState(meas, inner.dt, cache, dist), held_z, held_v,
                         state.step + 1)  # fmt: skip
        return U, new, info
