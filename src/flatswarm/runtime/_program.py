"""What every runtime process computes, built identically from the scenario in each of them.

A vehicle's process calls three pure per-agent functions, each compiled once (the agent index
is an argument, not a constant, so N processes share one compiled program through JAX's
persistent cache):

* :meth:`Program.measure_model` / :meth:`Program.measure_sensor`: its flat state z^i and its
  virtual input v^i = v_ref − K (z^i − z^i_ref);
* :meth:`Program.control`: u^i = Ψ^i from the (z^j, v^j) of its members
  (:meth:`~flatswarm.FlatnessController.agent_input`, the function the simulator vmaps with
  ``per_agent=True``).

The world calls :meth:`Program.step`: the same RK4 step and downwash as ``simulate``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._network import Network
from .._simulator import rk4_step
from ..control import AgentView, FlatnessController
from ..control._measurement import AccelerometerObserver, Observation, ObserverState
from ..experiments import _simulation as crossing
from ..experiments._scenario import ALL_PAIRS_MAX, Scenario
from ._messages import Layouts

#: Reference instants at which the member capacity K is sized.
SIZING_SAMPLES = 64
#: Most vehicles ``fly`` runs (one OS process each).
MAX_VEHICLES = ALL_PAIRS_MAX


#: Resident memory of one vehicle process (JAX, Zenoh and the compiled per-agent functions),
#: measured at 255–320 MiB; the launcher adds about 450 MiB.
VEHICLE_BYTES = 320 * 2**20
LAUNCHER_BYTES = 512 * 2**20


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [bytes], or None where there is none."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


#: Bytes per vehicle-tick that a flight keeps: the world's states, inputs and errors (11 float64
#: for r = 4, m = 2) and each vehicle's timings (three Python floats).
KEPT_PER_VEHICLE_TICK = 8 * 11 + 3 * 32


def check_memory(n: int, steps: int = 0, available: int | None = None) -> None:
    """Raise before anything starts if n vehicle processes (and what a flight of ``steps``
    ticks keeps) would not fit in memory."""
    avail = available_memory() if available is None else available
    need = n * VEHICLE_BYTES + LAUNCHER_BYTES + n * steps * KEPT_PER_VEHICLE_TICK
    if avail is not None and need > 0.8 * avail:
        raise FlatswarmError(
            f"scenario field 'vehicles': {n} vehicle processes for {steps} ticks need about "
            f"{need / 2**30:.1f} GiB ({VEHICLE_BYTES // 2**20} MiB each), but "
            f"{avail / 2**30:.1f} GiB is available; fly fewer vehicles or ticks, or use simulate"
        )


def check_scenario(sc: Scenario) -> None:
    """Raise unless ``fly`` can run ``sc``: at most ``MAX_VEHICLES``, plant over all pairs."""
    if sc.vehicles > MAX_VEHICLES:
        raise FlatswarmError(
            f"scenario field 'vehicles': fly runs one process per vehicle, at most "
            f"{MAX_VEHICLES}, got {sc.vehicles}; use simulate for larger swarms"
        )
    if sc.reach() is not None:
        raise FlatswarmError(
            "scenario field 'plant_reach': the fly world sums the downwash over all pairs; "
            "a truncated plant is for simulate"
        )


@dataclass(frozen=True)
class Program:
    """The compiled pieces of one run (see module).

    Attributes:
        sc: the scenario.
        K: member capacity: the most vehicles (itself included) one vehicle's model reads.
        gain: the feedback gain (m, r·m), or None for the scenario's LQR weights (the launcher
            computes it once and hands it to the vehicles, which then never import
            python-control).
    """

    sc: Scenario
    K: int
    gain: Any = None
    plant: Network = field(init=False, repr=False)
    ctl: FlatnessController = field(init=False, repr=False)
    _jit: dict[str, Any] = field(init=False, default_factory=dict, repr=False)
    _one_hop: bool = field(init=False, default=True, repr=False)

    def __post_init__(self) -> None:
        from .. import _graph

        check_scenario(self.sc)
        object.__setattr__(self, "plant", crossing.plant_network(self.sc))
        gain = None if self.gain is None else np.asarray(self.gain, np.float64)
        object.__setattr__(self, "ctl", crossing.controller(self.sc, gain=gain))
        cpl, r = self.ctl.model.coupling, self.ctl.model.r
        plan = [] if cpl is None else _graph._plan(r, cpl.read_map(r), cpl.structure)
        object.__setattr__(self, "_one_hop", all(set(st) <= {1} for st in plan))

    # -- shapes ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.sc.vehicles

    @property
    def r(self) -> int:
        return self.plant.r

    @property
    def m(self) -> int:
        return self.plant.m

    @property
    def q(self) -> int:
        """True flat derivatives in a measurement (0 for the ``model`` measurement)."""
        return int(self.ctl.truth_orders)

    @property
    def coupled(self) -> bool:
        """Whether the controller's model has a coupling (else no (z, v) is exchanged)."""
        return self.ctl.model.coupling is not None

    @property
    def layouts(self) -> Layouts:
        return Layouts(self.r, self.m, self.q, self.K)

    @property
    def steps(self) -> int:
        return self.sc.steps

    @property
    def dt(self) -> float:
        return float(self.sc.dt)

    def _cached(self, name: str, fn: Any) -> Any:
        if name not in self._jit:
            self._jit[name] = jax.jit(fn)
        return self._jit[name]

    # -- vehicle --------------------------------------------------------------------------
    def _ref(self, i: Any, t: Any) -> tuple[Any, Any]:
        Zr, Vr = crossing.reference(self.sc)(t)
        return Zr[i], Vr[i]

    def measure_model(self, i: Any, ids: Any, mask: Any, xs: Any, t: Any) -> tuple[Any, Any]:
        """(z^i, v^i) from the members' states xs (K, r, m) (its Λ-information set)."""

        def f(i: Any, ids: Any, mask: Any, xs: Any, t: Any) -> tuple[Any, Any]:
            view = AgentView(i, ids, mask, xs, jnp.zeros((xs.shape[0], self.m)))
            z = self.ctl.agent_flat_state(view)
            zr, vr = self._ref(i, t)
            return z, self.ctl.agent_virtual_input(z, zr, vr)

        return self._cached("measure_model", f)(i, ids, mask, xs, t)

    def _observer(self) -> AccelerometerObserver:
        meas = self.ctl.meas
        assert isinstance(meas, AccelerometerObserver)
        return meas

    def observer_init(self, truth: Any) -> Any:
        """The observer's first estimate from the first measured derivatives (q, m)."""
        top = jnp.asarray(truth)[-1]
        n = self.r - self.q + 1
        return jnp.concatenate([top[None], jnp.zeros((n - 1, self.m))], 0)

    def measure_sensor(self, i: Any, truth: Any, xi: Any, t: Any) -> tuple[Any, Any, Any]:
        """(z^i, v^i, next observer estimate) from the measured derivatives truth (q, m)."""
        obs_model = self._observer()
        dt = self.dt

        def f(i: Any, truth: Any, xi: Any, t: Any) -> tuple[Any, Any, Any]:
            obs = Observation(jnp.zeros((1, self.r, self.m)), truth[None])
            st = ObserverState(xi[None])
            z = obs_model.flat_state(st, obs, lambda X: X)[0]
            zr, vr = self._ref(i, t)
            v = self.ctl.agent_virtual_input(z, zr, vr)
            nxt = obs_model.update(st, obs, v[None], dt).xi[0]
            return z, v, nxt

        return self._cached("measure_sensor", f)(i, truth, xi, t)

    def control(self, i: Any, ids: Any, mask: Any, zs: Any, vs: Any) -> Any:
        """u^i = Ψ^i from the members' (z^j, v^j) (K slots, padding masked)."""
        return self._cached("control", self.ctl.agent_input)(AgentView(i, ids, mask, zs, vs))

    def warm_vehicle(self) -> None:
        """Compile (or load from the cache) what a vehicle calls."""
        K, r, m = self.K, self.r, self.m
        ids = np.zeros(K, np.int32)
        mask = np.zeros(K, bool)
        mask[0] = True
        z0 = np.asarray(crossing.reference(self.sc)(jnp.asarray(0.0))[0])
        X0 = np.asarray(crossing.initial_state(self.sc, self.plant))
        zs = np.broadcast_to(z0[0], (K, r, m)).copy()
        if self.q:
            xi = self.observer_init(np.zeros((self.q, m)))
            jax.block_until_ready(
                self.measure_sensor(np.int32(0), zs[0, : self.q], xi, np.float64(0.0))
            )
        else:
            xs = np.broadcast_to(X0[0], (K, r, m)).copy()
            jax.block_until_ready(self.measure_model(np.int32(0), ids, mask, xs, np.float64(0.0)))
        jax.block_until_ready(self.control(np.int32(0), ids, mask, zs, np.zeros((K, m))))

    # -- world ----------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        return np.asarray(crossing.initial_state(self.sc, self.plant))

    def _step(self, X: Any, U: Any, alive: Any | None) -> Any:
        _, _, field_p = self.plant.maps()
        P, dt = self.plant.params, self.dt
        if alive is None:
            return rk4_step(lambda Y, W: field_p(Y, W, P, None, None), X, U, dt)
        Xn = rk4_step(lambda Y, W: field_p(Y, W, P, alive, None), X, U, dt)
        return jnp.where(alive[:, None, None], Xn, X)

    def _truth(self, X: Any) -> Any:
        from .._flatmap import build_flat_outputs

        if not self.q:
            return jnp.zeros((X.shape[0], 0, self.m))
        sensors = build_flat_outputs(self.plant.subsystem, self.plant.coupling, self.q)
        return sensors(X, self.plant.params, None)

    def _members(self, X: Any, alive: Any) -> tuple[Any, Any]:
        K = self.K
        ids, mask = self.ctl.members(X)
        cpl = self.ctl.model.coupling
        if cpl is not None and cpl.is_pairwise and not self._one_hop:
            # members() gives a lower-triangular model everyone (a superset); a vehicle needs
            # only its ancestors (Corollary 1): the transitive closure of G(X)'s in-edges.
            n = X.shape[0]
            struct = cpl.structure_of(X, None)
            edges = cpl.edges(X, struct, self.ctl.model.params) & alive[struct.idx]
            rows = jnp.arange(n)[:, None]
            A = jnp.zeros((n, n), bool).at[rows, struct.idx].max(edges)
            for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
                A = A | ((A.astype(jnp.float32) @ A.astype(jnp.float32)) > 0)
            mask = jnp.concatenate([jnp.ones((n, 1), bool), A[rows, struct.idx]], axis=1)
        mask = mask & alive[ids]
        order = jnp.argsort(~mask, axis=1, stable=True)
        ids = jnp.take_along_axis(ids, order, 1)
        keep = jnp.take_along_axis(mask, order, 1)
        pad = max(K - ids.shape[1], 0)
        ids = jnp.pad(ids, ((0, 0), (0, pad)), mode="edge")[:, :K]
        keep = jnp.pad(keep, ((0, 0), (0, pad)))[:, :K]
        ids = jnp.where(keep, ids, jnp.arange(ids.shape[0])[:, None])
        return ids.astype(jnp.int32), jnp.sum(mask, axis=1).astype(jnp.int32)

    def _checks(self, X: Any, U: Any) -> Any:
        sub, cpl, P = self.plant.subsystem, self.plant.coupling, self.plant.params
        fin = jnp.all(jnp.isfinite(X), axis=(1, 2)) & jnp.all(jnp.isfinite(U), axis=1)
        reg = jax.vmap(sub.in_region)(X, U, P)
        dom = cpl.in_domain(X, P, None) if cpl is not None and cpl.has_domain else fin | True
        return jnp.stack([fin, reg, dom], axis=1)

    def world_view(self, X: Any, alive: Any) -> dict[str, np.ndarray]:
        """What the world publishes at X: members (N, K) (itself first, padding = itself),
        their counts (N,) and the true flat derivatives (N, q, m)."""

        def f(X: Any, alive: Any) -> dict[str, Any]:
            ids, counts = self._members(X, alive)
            return {"ids": ids, "counts": counts, "truth": self._truth(X)}

        return jax.device_get(self._cached("world_view", f)(X, alive))

    def world_tick(self, X: Any, U: Any, alive: Any, k: int, everyone: bool) -> dict[str, Any]:
        """One world tick, fused into one compiled call: X after one period under U held
        (``simulate``'s RK4 step; with ``everyone`` False the dead are removed: their downwash
        vanishes and their state is frozen), its checks (N, 3) (finite, in the region, in the
        coupling's domain), the position errors (N,) and the next :meth:`world_view`."""
        name = "world_tick" if everyone else "world_tick_alive"

        def f(X: Any, U: Any, alive: Any, k: Any) -> dict[str, Any]:
            Xn = self._step(X, U, None if everyone else alive)
            ref = crossing.reference(self.sc)((k + 1) * self.dt)[0][:, 0]
            ids, counts = self._members(Xn, alive)
            return {
                "X": Xn, "checks": self._checks(Xn, U),
                "errors": jnp.linalg.norm(Xn[:, 0] - ref, axis=-1),
                "ids": ids, "counts": counts, "truth": self._truth(Xn),
            }  # fmt: skip

        return jax.device_get(self._cached(name, f)(X, U, alive, np.int32(k)))


def member_capacity(sc: Scenario) -> int:
    """K: the most members (itself included) along the reference, with a margin, at most N;
    the scenario's ``capacity`` (neighbours, itself excluded) when given."""
    n = sc.vehicles
    if sc.capacity is not None:
        return min(n, sc.capacity + 1)
    ctl = crossing.controller(sc)
    if ctl.model.coupling is None:
        return 1
    plant = crossing.plant_network(sc)
    ref = crossing.reference(sc)

    prog = Program(sc, n)  # K = N: nothing is cut while counting

    def count(t: Any) -> Any:
        Z, V = ref(t)
        X = plant.pure_flat_to_state(Z, V)[0]
        return jnp.max(prog._members(X, jnp.ones(n, bool))[1])

    ts = jnp.linspace(0.0, sc.duration, SIZING_SAMPLES)
    most = int(jnp.max(jax.jit(jax.vmap(count))(ts)))
    return min(n, math.ceil(1.15 * most) + 1)
