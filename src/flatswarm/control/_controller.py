"""Algorithm 1 as an object: linear feedback in flat space, then Ψ from the information set.

A controller is a pure object with explicit state, in the manner of diffrax's solvers:
``init(obs, dt) -> state`` and ``step(state, t, obs, reference) -> (U, state, info)``. The whole
network's step is what the simulator scans; the per-agent pieces (:meth:`agent_virtual_input`,
:meth:`agent_input`, :meth:`agent_flat_state`) are pure functions of one agent's local view, in
fixed-capacity padded arrays, that a vehicle's own process calls and that the tests compare with
the network's rows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ShapeError
from .._types import Array, FlatState, JointInput, VirtualInput
from ..model._coupling import Coupling
from ..model._network import Network
from ..neighbours._cells import (
    CellList,
    NeighbourCache,
    Neighbours,
    cache_init,
    cache_update,
)
from . import _members
from ._disturbance import DisturbanceObserver, DisturbanceState
from ._gain import as_gain
from ._interface import AbstractController, AgentView, ControllerState, ReferenceValue
from ._measurement import AbstractMeasurement, ModelBased, Observation


def _measurement(
    model: Network, meas: AbstractMeasurement | None, disturbance: Any
) -> AbstractMeasurement:
    """The measurement in use: ``ModelBased()`` by default; a coupling alone given as its model
    measures on the controller's own subsystems and parameters. Checks the disturbance
    observer's type too."""
    if disturbance is not None and not isinstance(disturbance, DisturbanceObserver):
        raise ShapeError(
            f"disturbance must be a DisturbanceObserver (or None), got {type(disturbance).__name__}"
        )
    meas = meas if meas is not None else ModelBased()
    if not isinstance(meas, AbstractMeasurement):
        raise ShapeError("measurement must be an AbstractMeasurement (ModelBased(), ...)")
    if isinstance(meas, ModelBased) and isinstance(meas.model, Coupling):
        m = model
        bound = Network(m.subsystem, m.n, meas.model, params=m.params, validate=m.validate,
                        guard=m.guard, seed=m.seed)  # fmt: skip
        meas = replace(meas, model=bound)
    return meas


def _disturbance_init(do: DisturbanceObserver, Z: FlatState, q: int, dt: float) -> DisturbanceState:
    """The disturbance observer's first state, from the measured flat state Z (N, r, m)."""
    gains = do.design(Z.shape[1], q, float(dt))
    xi = jax.vmap(lambda z: do.agent_init(z, q))(Z)
    return DisturbanceState(xi, jnp.zeros(Z.shape[0]), gains)


@dataclass(frozen=True)
class FlatnessController(AbstractController):
    """Algorithm 1 for any :class:`Network` model, any r, m and coupling.

    Args:
        model: the controller's model of the network. Exact, Approximate and Nominal are three
            constructions of it: the plant's own coupling, a cut-off model, or no coupling.
        gain: None (``control.lqr`` on the Brunovsky chain with Q = 100·I, R = I, the paper's),
            :class:`LQRWeights`, or a gain matrix K (m, r·m) acting on ``z.reshape(-1)``.
        measurement: None (:class:`ModelBased`: Z = Λ through this model) or another
            :class:`AbstractMeasurement`, e.g. :class:`AccelerometerObserver`.
        per_agent: evaluate u^i with the per-agent function :meth:`agent_input`, vmapped over
            the agents, each from the padded (z^j, v^j) of its own communication set: what N
            vehicle processes compute. Needs one-hop communication sets (a strongly
            lower-triangular model reading positions, e.g. the approximate downwash), or an
            all-pairs model or one on a declared graph (``edges``; every agent then holds
            everyone). Default False: the whole-network
            Ψ, the same numbers (tested) at less cost.
        disturbance: None, or a :class:`DisturbanceObserver`: each agent estimates the matched
            disturbance d in y^(r) = v + d from what it measures and the v it applied, feeds
            back its estimated chain and applies v − d̂ (its state: ``ControllerState.disturbance``).

    Attributes:
        K: the gain (m, r·m) in use.
    """

    model: Network
    gain: Any = None
    measurement: AbstractMeasurement | None = None
    per_agent: bool = False
    disturbance: DisturbanceObserver | None = None
    K: np.ndarray = field(init=False, repr=False, compare=False)
    _fns: dict[str, Callable[..., Any]] = field(
        init=False, default_factory=dict, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not isinstance(self.model, Network):
            raise ShapeError("model must be a flatswarm Network")
        object.__setattr__(self, "K", as_gain(self.gain, self.model.r, self.model.m))
        meas = _measurement(self.model, self.measurement, self.disturbance)
        object.__setattr__(self, "measurement", meas)
        self._fns["f2s"], self._fns["s2f"], _ = self.model.maps()
        if self.per_agent:
            _members.check_per_agent(self.model)

    # -- whole network --------------------------------------------------------------------
    @property
    def truth_orders(self) -> int:
        """True flat derivatives the measurement needs from the plant."""
        assert self.measurement is not None
        return self.measurement.truth_orders(self.model.r)

    @property
    def meas(self) -> AbstractMeasurement:
        """The measurement in use."""
        assert self.measurement is not None
        return self.measurement

    def flat_map(self, X: Array, nb: Neighbours | None = None) -> FlatState:
        """Λ of this controller's model: X (N, r, m) -> Z (N, r, m)."""
        return self._fns["s2f"](X, None, self.model.params, None, nb)[0]

    @property
    def message_bytes(self) -> int:
        """One (z^j, v^j) message: r·m + m float64 values, plus sender id and tick (int32)."""
        r, m = self.model.r, self.model.m
        return 0 if self.model.coupling is None else 8 * (r * m + m) + 8

    def neighbour_lists(self) -> dict[str, CellList]:
        """``{"model": CellList}`` when the model's coupling sums over neighbour lists."""
        cells = None if self.model.coupling is None else self.model.coupling.neighbours
        return {} if cells is None else {"model": cells}

    def list_stats(self, state: ControllerState) -> dict[str, Array]:
        """``{"model": state.neighbours.stats}`` when the model keeps a list."""
        return {} if state.neighbours is None else {"model": state.neighbours.stats}

    @property
    def model_name(self) -> str | None:
        """The model's coupling name (None: an uncoupled model)."""
        return None if self.model.coupling is None else self.model.coupling.name

    @property
    def state_shape(self) -> tuple[int, int, int]:
        """The model's (N, r, m)."""
        return self.model.state_shape

    @property
    def disturbance_measured(self) -> int:
        """q: the flat derivatives the disturbance observer reads (0: no observer)."""
        do = self.disturbance
        return 0 if do is None else do.measured_orders(self.model.r, self.meas)

    def init(self, obs: Observation, dt: float) -> ControllerState:
        """Initial state (the measurement's, and the disturbance observer's); checks that both
        fit this model and dt."""
        check = getattr(self.meas, "check", None)
        if check is not None:
            check(self.model.r, float(dt))
        cpl = self.model.coupling
        cache = None
        if cpl is not None and cpl.neighbours is not None:
            cache = cache_init(cpl.neighbours, obs.X[:, 0])
        nb = None if cache is None else cache.nb
        meas = self.meas.init(obs, lambda X: self.flat_map(X, nb), dt)
        dist = None
        if self.disturbance is not None:
            Z = self.meas.flat_state(meas, obs, lambda X: self.flat_map(X, nb))
            dist = _disturbance_init(self.disturbance, Z, self.disturbance_measured, dt)
        return ControllerState(meas, jnp.asarray(dt, float), cache, dist)

    def virtual_inputs(
        self, Z: FlatState, reference: ReferenceValue, dist: DisturbanceState | None = None
    ) -> VirtualInput:
        """v^i = v_ref − K (z^i − z_ref) for every agent, (N, m); with the disturbance
        observer's state ``dist``, :meth:`agent_disturbed_input`'s v − d̂."""
        Zr, Vr = reference
        if dist is None:
            return jax.vmap(self.agent_virtual_input)(Z, Zr, Vr)
        return self.disturbed_inputs(dist, Z, reference)[0]

    def disturbed_inputs(
        self, dist: DisturbanceState, Z: FlatState, reference: ReferenceValue
    ) -> tuple[VirtualInput, DisturbanceState]:
        """(V (N, m), next observer state): :meth:`agent_disturbed_input` for every agent."""
        Zr, Vr = reference
        V, (xi, age) = jax.vmap(self.agent_disturbed_input, in_axes=(0, 0, 0, 0, None))(
            (dist.xi, dist.age), Z, Zr, Vr, dist.gains
        )
        return V, DisturbanceState(xi, age, dist.gains)

    def next_disturbance(
        self, state: ControllerState, Z: FlatState, reference: ReferenceValue
    ) -> DisturbanceState | None:
        """The disturbance observer's state for the next tick (None without one)."""
        if state.disturbance is None:
            return None
        return self.disturbed_inputs(state.disturbance, Z, reference)[1]

    def inputs(self, Z: FlatState, V: VirtualInput, nb: Neighbours | None = None) -> JointInput:
        """U = Ψ(Z, V) of the model for the whole network, (N, m)."""
        return self._fns["f2s"](Z, V, self.model.params, None, nb)[1]

    def flat_feedback(
        self, state: ControllerState, obs: Observation, reference: ReferenceValue
    ) -> tuple[FlatState, VirtualInput, NeighbourCache | None, Neighbours | None]:
        """The first half of a step, shared by every way of evaluating Ψ: the model's neighbour
        lists refreshed, Z measured and V = v_ref − K (Z − Z_ref). -> (Z, V, cache, nb)."""
        cache = state.neighbours
        cpl = self.model.coupling
        if cache is not None:
            assert cpl is not None and cpl.neighbours is not None
            cache = cache_update(cpl.neighbours, cache, obs.X[:, 0], cpl.neighbours.skin / 2)
        nb = None if cache is None else cache.nb
        with jax.named_scope("flat_map"):
            Z = self.meas.flat_state(state.measurement, obs, lambda X: self.flat_map(X, nb))
        return Z, self.virtual_inputs(Z, reference, state.disturbance), cache, nb

    def step(
        self, state: ControllerState, t: Array, obs: Observation, reference: ReferenceValue
    ) -> tuple[JointInput, ControllerState, dict[str, Array]]:
        """One control instant: measure, feed back in flat space, evaluate Ψ. ``info`` holds Z,
        V, ``comm`` (each agent's |S^i_{r+1} \\ {i}|, from the neighbour lists: no (N, N)
        array), ``valid`` (False where the model's acyclic order is broken) and, for a model on
        neighbour lists, ``lists_overflow`` (:meth:`comm_info`)."""
        Z, V, cache, nb = self.flat_feedback(state, obs, reference)
        with jax.named_scope("psi"):
            U = self.agent_inputs(obs.X, Z, V, nb) if self.per_agent else self.inputs(Z, V, nb)
        meas = self.meas.update(state.measurement, obs, V, state.dt)
        info = {"Z": Z, "V": V, **self.comm_info(obs.X, nb)}
        dist = self.next_disturbance(state, Z, reference)
        return U, ControllerState(meas, state.dt, cache, dist), info

    def members(self, X: Array, nb: Neighbours | None = None) -> tuple[Array, Array]:
        """Padded members (N, C) and mask of every agent's communication set, itself first.

        One hop: the agent and its in-neighbours on the model's lists. An all-pairs model, or
        one on a declared graph, without one-hop sets: everyone (a superset, exact for
        :meth:`agent_input`).
        """
        return _members.members(self.model, X, nb)

    def agent_inputs(
        self, X: Array, Z: FlatState, V: VirtualInput, nb: Neighbours | None = None
    ) -> JointInput:
        """U from :meth:`agent_input` vmapped over agents, each on its own padded view, (N, m)."""
        ids, mask = self.members(X, nb)
        N = ids.shape[0]
        views = AgentView(jnp.arange(N, dtype=jnp.int32), ids, mask, Z[ids], V[ids])
        return jax.vmap(self.agent_input)(views)

    def comm_info(self, X: Array, nb: Neighbours | None = None) -> dict[str, Array]:
        """``comm`` (N,) int32 (−1 where not counted: a dense coupling, or a lower-triangular one
        beyond ``BITSET_MAX_N``), ``valid`` (N,) bool and ``comm_over`` (a padded set of more than
        ``SET_CAPACITY`` was cut) at X, on the model's neighbour lists ``nb``; with a list, also
        ``lists_overflow`` (``nb`` dropped a candidate: a capacity was too small)."""
        return _members.comm_info(self.model, X, nb)

    # -- one agent ------------------------------------------------------------------------
    def agent_virtual_input(self, z: Array, z_ref: Array, v_ref: Array) -> Array:
        """One agent's v = v_ref − K (z − z_ref). z, z_ref: (r, m); v_ref: (m,) -> (m,)."""
        return v_ref - jnp.asarray(self.K) @ (z - z_ref).reshape(-1)

    def agent_disturbed_input(
        self, obs_state: tuple[Array, Array], z: Array, z_ref: Array, v_ref: Array, gains: Any
    ) -> tuple[Array, tuple[Array, Array]]:
        """One agent's (v − d̂ (m,), next observer state) under the disturbance observer:
        feedback on its measured y, …, y^(q−1) and estimated rest of the chain, minus d̂.
        obs_state: (predicted ξ (n, m), age [s] ()); z (r, m): this tick's measured flat state;
        gains: ``DisturbanceGains``."""
        do = self.disturbance
        assert do is not None, "agent_disturbed_input needs a disturbance observer"
        xi, age = obs_state
        z_fb, d_hat, xf = do.agent_correct(xi, age, z, self.disturbance_measured, gains)
        v = self.agent_virtual_input(z_fb, z_ref, v_ref) - d_hat
        dt = gains.dt
        return v, (do.agent_predict(xf, v, gains), age + dt)

    def agent_input(self, view: AgentView) -> Array:
        """u^i = Ψ^i from the members' (z^j, v^j) alone, (m,).

        Exact whenever the members include the information set S^i_{r+1} (ancestors for a
        lower-triangular model, in-neighbours for the cut-off model). Pure; jit it once
        (:meth:`jitted_agent_input`) and call it with any membership of the same capacity.
        """
        loc = _members.local(self.model, view)
        mask = loc.mask if self.model.coupling is not None else None
        return self._fns["f2s"](loc.z, loc.v, loc.P, mask, loc.nb)[1][loc.slot]

    def agent_flat_state(self, view: AgentView) -> Array:
        """z^i = Λ^i of the model from the members' physical states ``view.z`` alone, (r, m).

        The model-based measurement of one vehicle: the members must include every subsystem
        that Λ^i reads (e.g. its ancestors under exact downwash).
        """
        loc = _members.local(self.model, view._replace(v=jnp.zeros(view.z.shape[::2])))
        mask = loc.mask if self.model.coupling is not None else None
        return self._fns["s2f"](loc.z, None, loc.P, mask, loc.nb)[0][loc.slot]

    def jitted_agent_input(self) -> Callable[[AgentView], Array]:
        """:meth:`agent_input`, compiled once per capacity K (kept on this controller)."""
        if "agent_input" not in self._fns:
            self._fns["agent_input"] = jax.jit(self.agent_input)
        return self._fns["agent_input"]

    def view(
        self, i: int, members: list[int] | np.ndarray, Z: Array, V: Array, capacity: int
    ) -> AgentView:
        """Agent i's padded view of (Z, V) for the given members (numpy helper, outside jit)."""
        return _members.pack_view(self.model, i, members, Z, V, capacity)
