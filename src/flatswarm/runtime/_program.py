"""What every runtime process computes, built identically from the Setup in each of them.

A vehicle's process calls three pure per-agent functions, each compiled once (the agent index
is an argument, not a constant, so N processes share one compiled program through JAX's
persistent cache):

* :meth:`Program.measure_model` / :meth:`Program.measure_sensor`: its flat state z^i and its
  virtual input v^i = v_ref − K (z^i − z^i_ref) (with a disturbance observer, the corrected
  v^i − d̂^i and the observer's next state, which the vehicle carries from tick to tick);
* :meth:`Program.control`: u^i = Ψ^i from the (z^j, v^j) of its members
  (:meth:`~flatswarm.FlatnessController.agent_input`, the function the simulator vmaps with
  ``per_agent=True``).

The world calls :meth:`Program.world_tick`: the simulator's own plant step and checks
(:func:`flatswarm.simulation._plant.plant_step`), so ``fly`` and ``simulate`` integrate one plant.

What a flight must satisfy before it starts is in ``_checks.py``; the member sets the world
publishes and their capacity K are in ``_membership.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..control import AgentView, FlatnessController
from ..control._measurement import AccelerometerObserver, Observation, ObserverState
from ..model._flatmap import build_flat_outputs
from ..model._graph import one_hop
from ..model._network import Network
from ..simulation._plant import held_remainder, held_shape, plant_checks, plant_step
from ..simulation._setup import Setup
from ._checks import check_setup
from ._membership import member_sets
from ._messages import Layouts


@dataclass(frozen=True)
class Program:
    """The compiled pieces of one run (see module).

    Attributes:
        setup: the run.
        K: member capacity: the most vehicles (itself included) one vehicle's model reads.
    """

    setup: Setup
    K: int
    plant: Network = field(init=False, repr=False)
    ctl: FlatnessController = field(init=False, repr=False)
    _jit: dict[str, Any] = field(init=False, default_factory=dict, repr=False)
    _one_hop: bool = field(init=False, default=True, repr=False)

    def __post_init__(self) -> None:
        check_setup(self.setup)
        object.__setattr__(self, "plant", self.setup.plant)
        ctl = self.setup.controller
        assert isinstance(ctl, FlatnessController)
        object.__setattr__(self, "ctl", ctl)
        object.__setattr__(self, "_one_hop", one_hop(ctl.model.coupling, ctl.model.r))

    # -- shapes ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.setup.n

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
        return self.setup.steps

    @property
    def dt(self) -> float:
        return float(self.setup.dt)

    def _cached(self, name: str, fn: Any) -> Any:
        if name not in self._jit:
            self._jit[name] = jax.jit(fn)
        return self._jit[name]

    # -- vehicle --------------------------------------------------------------------------
    def _ref(self, i: Any, t: Any) -> tuple[Any, Any]:
        Zr, Vr = self.setup.reference(t)
        return Zr[i], Vr[i]

    @property
    def observed(self) -> bool:
        """Whether the controller has a disturbance observer (whose state a vehicle carries)."""
        return self.ctl.disturbance is not None

    def disturbance_init(self) -> tuple[np.ndarray, np.float64]:
        """A placeholder observer state (ξ (n, m), age); the first tick replaces it
        (``fresh``)."""
        do = self.ctl.disturbance
        assert do is not None
        return np.zeros((do.size(self.r, self.ctl.disturbance_measured), self.m)), np.float64(0)

    def _command(self, i: Any, z: Any, t: Any, xd: Any, fresh: Any) -> tuple[Any, Any]:
        """(v^i, next observer state) from z^i: :meth:`FlatnessController.agent_disturbed_input`
        (the network's step, per agent), or plain feedback and ``xd`` unchanged without one."""
        zr, vr = self._ref(i, t)
        do = self.ctl.disturbance
        if do is None:
            return self.ctl.agent_virtual_input(z, zr, vr), xd
        q = self.ctl.disturbance_measured
        if "gains" not in self._jit:  # designed once, at the flight's period, as init does
            self._jit["gains"] = do.design(self.r, q, self.dt)
        xd = (jnp.where(fresh, do.agent_init(z, q), xd[0]), jnp.where(fresh, 0.0, xd[1]))
        return self.ctl.agent_disturbed_input(xd, z, zr, vr, self._jit["gains"])

    def measure_model(
        self, i: Any, ids: Any, mask: Any, xs: Any, t: Any, xd: Any = None, fresh: Any = False
    ) -> Any:
        """(z^i, v^i) from the members' states xs (K, r, m) (its Λ-information set), as one
        (r·m + m,) array: z^i flattened, then v^i (the body of the (z, v) message). With a
        disturbance observer, ((z^i, v^i), the observer's next state) from its state ``xd``
        (ξ (n, m), age) (``fresh``: the first tick, which starts it from z^i)."""

        def f(i: Any, ids: Any, mask: Any, xs: Any, t: Any, xd: Any, fresh: Any) -> Any:
            view = AgentView(i, ids, mask, xs, jnp.zeros((xs.shape[0], self.m)))
            z = self.ctl.agent_flat_state(view)
            v, xd = self._command(i, z, t, xd, fresh)
            return jnp.concatenate([z.ravel(), v]), xd

        zv, nxt = self._cached("measure_model", f)(i, ids, mask, xs, t, xd, fresh)
        return zv if xd is None else (zv, nxt)

    def _observer(self) -> AccelerometerObserver:
        meas = self.ctl.meas
        assert isinstance(meas, AccelerometerObserver)
        return meas

    def observer_init(self, truth: Any) -> Any:
        """The observer's first estimate from the first measured derivatives (q, m)."""
        top = jnp.asarray(truth)[-1]
        n = self.r - self.q + 1
        return jnp.concatenate([top[None], jnp.zeros((n - 1, self.m))], 0)

    def measure_sensor(
        self, i: Any, truth: Any, xi: Any, t: Any, xd: Any = None, fresh: Any = False
    ) -> Any:
        """((z^i, v^i) as in :meth:`measure_model`, next observer estimate) from the measured
        derivatives truth (q, m); with a disturbance observer, also its next state (a triple;
        ``xd`` and ``fresh`` as in :meth:`measure_model`)."""
        obs_model = self._observer()
        dt = self.dt

        def f(i: Any, truth: Any, xi: Any, t: Any, xd: Any, fresh: Any) -> Any:
            obs = Observation(jnp.zeros((1, self.r, self.m)), truth[None])
            st = ObserverState(xi[None])
            z = obs_model.flat_state(st, obs, lambda X: X)[0]
            v, xd = self._command(i, z, t, xd, fresh)
            nxt = obs_model.update(st, obs, v[None], dt).xi[0]
            return jnp.concatenate([z.ravel(), v]), nxt, xd

        zv, nxt, xd_next = self._cached("measure_sensor", f)(i, truth, xi, t, xd, fresh)
        return (zv, nxt) if xd is None else (zv, nxt, xd_next)

    def control(self, i: Any, ids: Any, mask: Any, zs: Any, vs: Any) -> Any:
        """u^i = Ψ^i from the members' (z^j, v^j) (K slots, padding masked)."""
        return self._cached("control", self.ctl.agent_input)(AgentView(i, ids, mask, zs, vs))

    def warm_vehicle(self) -> None:
        """Compile (or load from the cache) what a vehicle calls."""
        K, r, m = self.K, self.r, self.m
        ids = np.zeros(K, np.int32)
        mask = np.zeros(K, bool)
        mask[0] = True
        z0 = np.asarray(self.setup.reference(jnp.asarray(0.0))[0])
        X0 = self.initial_state()
        zs = np.broadcast_to(z0[0], (K, r, m)).copy()
        xd = self.disturbance_init() if self.observed else None
        if self.q:
            xi = self.observer_init(np.zeros((self.q, m)))
            jax.block_until_ready(
                self.measure_sensor(np.int32(0), zs[0, : self.q], xi, np.float64(0.0), xd, True)
            )
        else:
            xs = np.broadcast_to(X0[0], (K, r, m)).copy()
            jax.block_until_ready(
                self.measure_model(np.int32(0), ids, mask, xs, np.float64(0.0), xd, True)
            )
        jax.block_until_ready(self.control(np.int32(0), ids, mask, zs, np.zeros((K, m))))

    # -- world ----------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        return np.asarray(self.setup.x0)

    def _truth(self, X: Any) -> Any:
        if not self.q:
            return jnp.zeros((X.shape[0], 0, self.m))
        sensors = build_flat_outputs(self.plant.subsystem, self.plant.coupling, self.q)
        return sensors(X, self.plant.params, None)

    def _members(self, X: Any, alive: Any) -> tuple[Any, Any]:
        return member_sets(self.ctl, self._one_hop, self.K, X, alive)

    def world_view(self, X: Any, alive: Any) -> dict[str, np.ndarray]:
        """What the world publishes at X: members (N, K) (itself first, padding = itself),
        their counts (N,) and the true flat derivatives (N, q, m)."""

        def f(X: Any, alive: Any) -> dict[str, Any]:
            ids, counts = self._members(X, alive)
            return {"ids": ids, "counts": counts, "truth": self._truth(X)}

        return jax.device_get(self._cached("world_view", f)(X, alive))

    def world_tick(
        self, X: Any, U: Any, alive: Any, k: int, everyone: bool, last: Any = None
    ) -> dict[str, Any]:
        """One world tick, fused into one compiled call: X after one period under U held
        (``simulate``'s plant step; with ``everyone`` False the dead are removed: their coupling
        vanishes and their state is frozen), its checks (N, 3) (finite, in the coupling's
        domain, in the region), the tracking errors (N,) and the next :meth:`world_view`, as
        read-only numpy arrays. A remainder evaluated every few steps (a far field's
        ``every``) is held as ``simulate`` holds it: ``last`` is the previous tick's
        ``"last"``; None evaluates it afresh (tick 0, or after a vehicle was removed)."""
        name = "world_tick" if everyone else "world_tick_alive"
        fn = self._jit.get(name)
        if fn is None:
            step, checks = plant_step(self.plant, self.dt), plant_checks(self.plant)
            hold = held_remainder(self.plant)
            track = self.setup.tracked

            def f(X: Any, U: Any, alive: Any, k: Any, last: Any, reset: Any) -> dict[str, Any]:
                some = None if everyone else alive
                held, last = (None, last) if hold is None else hold(X, k, last, some, reset)
                Xn = step(X, U, None, some, held=held)
                gap = Xn[:, 0] - self.setup.reference((k + 1) * self.dt)[0][:, 0]
                if track is not None:
                    gap = gap[:, jnp.asarray(track)]
                ids, counts = self._members(Xn, alive)
                return {
                    "X": Xn, "checks": jnp.stack(checks(Xn, U), axis=1),
                    "errors": jnp.linalg.norm(gap, axis=-1),
                    "ids": ids, "counts": counts, "truth": self._truth(Xn), "last": last,
                }  # fmt: skip

            fn = self._cached(name, f)
        reset = last is None
        if last is None:
            last = np.zeros(held_shape(self.plant, np.shape(X)[0]))
        # each output as a numpy view of its buffer (jax.device_get costs 7x more here)
        out = fn(X, U, alive, np.int32(k), last, np.bool_(reset))
        return {key: np.asarray(val) for key, val in out.items()}

    def failure_text(self, checks: np.ndarray, i: int, t: float) -> str:
        """What a failed world check means, in the Setup's own words (its region and domain
        help), as ``simulate`` says it."""
        sub, cpl = self.plant.subsystem, self.plant.coupling
        col = int(np.argmin(checks[i]))
        if col == 0:
            return f"{sub.name} i={i} diverged (non-finite state or input) at t = {t:g} s"
        if col == 1:
            help_ = (cpl.domain_help if cpl is not None else None) or "domain(X, P) is False there"
            name = cpl.name if cpl is not None else "the coupling"
            return f"{sub.name} i={i} left the domain of {name} at t = {t:g} s: {help_}"
        return f"{sub.name} i={i} left its region at t = {t:g} s: " + (
            sub.region_help or "region is False there"
        )
