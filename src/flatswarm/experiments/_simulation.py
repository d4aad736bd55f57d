"""The paper's test bed as a thin composition: scenario → plant → controller → simulate → result.

Choosing Exact, Approximate or Nominal means choosing which coupling model the controller's
network holds; that choice, and every quadrotor word (thrust, downwash, altitude), lives here and
in ``systems``, not in the core.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._coupling import Coupling
from .._network import Network
from .._result import SimulationResult
from .._simulator import Record, finish, rollout
from .._simulator import simulate as run_simulation
from .._types import Array
from ..control import AccelerometerObserver, FlatnessController, LQRWeights, ModelBased
from ..systems import downwash_coupling, load_quadrotor_params, planar_quadrotor, vehicle_params
from ._scenario import Scenario


def reference(sc: Scenario) -> Callable[[Array], tuple[Array, Array]]:
    """Flat reference of the paper: p_ref,1 = (−1)^i (vT/2 − v t) (1-based i), constant altitude."""
    n = sc.vehicles
    sign = jnp.asarray((-1.0) ** np.arange(1, n + 1))
    alt = jnp.asarray(sc.altitude_list())
    v, T = sc.speed, sc.duration

    def ref(t: Array) -> tuple[Array, Array]:
        x = sign * (v * T / 2 - v * t)
        p = jnp.stack([x, alt], axis=-1)
        vel = jnp.stack([-sign * v, jnp.zeros(n)], axis=-1)
        zero = jnp.zeros((n, 2))
        return jnp.stack([p, vel, zero, zero], axis=1), zero

    return ref


def plant_network(sc: Scenario) -> Network:
    """The true network: planar quadrotors under exact downwash (drag torque if ``torque``).

    Built unvalidated: the library's quadrotor and downwash declare their structure in full, and
    the test suite validates these very constructions.
    """
    params = load_quadrotor_params(rho=sc.rho)
    cpl = downwash_coupling(params, mode="exact", torque=sc.torque)
    return Network(
        planar_quadrotor(params), n=sc.vehicles, coupling=cpl,
        params=vehicle_params(params, sc.vehicles), validate=False,
    )  # fmt: skip


def model_coupling(sc: Scenario, cutoff: Array | tuple[float, float]) -> Coupling | None:
    """The controller's coupling model: the plant's (exact), a cut-off one, or none (nominal)."""
    if sc.controller == "nominal":
        return None
    params = load_quadrotor_params(rho=sc.rho)
    mode = "exact" if sc.controller == "exact" else "approximate"
    return downwash_coupling(params, mode=mode, cutoff=cutoff, torque=sc.torque)  # type: ignore[arg-type]


def controller(
    sc: Scenario, cutoff: Array | tuple[float, float] | None = None
) -> FlatnessController:
    """Algorithm 1 with the scenario's model, gains and measurement."""
    params = load_quadrotor_params(rho=sc.rho)
    model = Network(
        planar_quadrotor(params), n=sc.vehicles,
        coupling=model_coupling(sc, sc.cutoff if cutoff is None else cutoff),
        params=vehicle_params(params, sc.vehicles), validate=False,
    )  # fmt: skip
    meas = (
        AccelerometerObserver(bandwidth=sc.observer_bandwidth, measured=3)
        if sc.measurement == "sensor"
        else ModelBased()
    )
    return FlatnessController(model, gain=LQRWeights(sc.lqr_q, sc.lqr_r), measurement=meas)


def initial_state(sc: Scenario, plant: Network | None = None) -> Array:
    """On the reference, attitude and thrust from the plant's exact flat map (NOTES.md item 7)."""
    net = plant if plant is not None else plant_network(sc)
    Z0, V0 = reference(sc)(jnp.asarray(0.0))
    return net.pure_flat_to_state(Z0, V0)[0]


def channels(sc: Scenario, plant: Network) -> dict[str, Callable[[Array, Array], Array]]:
    """Quadrotor signals recorded with every run: thrust [N] and vertical downwash force [N]."""
    cpl, P = plant.coupling, plant.params
    assert cpl is not None

    def thrust(X: Array, U: Array) -> Array:
        return X[:, 2, 0]

    def downwash(X: Array, U: Array) -> Array:
        return cpl.eval(X, P)[:, 1, 1] * P["mass"]

    return {"thrust": thrust, "downwash": downwash}


@dataclass(frozen=True)
class CrossingResult:
    """One run of the crossing scenario: the generic result plus the scenario and its words.

    Attributes:
        scenario: the scenario that ran (with the cut-off actually used).
        result: the generic :class:`~flatswarm.SimulationResult`.
    """

    scenario: Scenario
    result: SimulationResult

    @property
    def t(self) -> np.ndarray:
        """(K,) [s]."""
        return self.result.t

    @property
    def positions(self) -> np.ndarray:
        """Positions (K, N, 2) [m]."""
        return self.result.outputs

    @property
    def references(self) -> np.ndarray:
        """Reference positions (K, N, 2) [m]."""
        return self.result.references

    @property
    def inputs(self) -> np.ndarray:
        """(T̈ [N/s²], τ [N m]), (K, N, 2)."""
        return self.result.inputs

    @property
    def thrust(self) -> np.ndarray:
        """Thrust (K, N) [N]."""
        return self.result.channels["thrust"]

    @property
    def downwash(self) -> np.ndarray:
        """Vertical downwash force on each vehicle (K, N) [N]."""
        return self.result.channels["downwash"]

    @property
    def comm(self) -> np.ndarray:
        """Communication-set sizes (K, N)."""
        assert self.result.comm is not None
        return self.result.comm

    @property
    def states(self) -> np.ndarray:
        """Full states (K, N, 4, 2)."""
        assert self.result.states is not None
        return self.result.states

    @property
    def errors(self) -> np.ndarray:
        """‖p^i(kτ) − p^i_ref(kτ)‖, shape (K, N) [m]."""
        return self.result.errors

    @property
    def e_pos(self) -> float:
        """The paper's mean position error [m]."""
        return self.result.e_pos

    @property
    def e_pos_per_vehicle(self) -> np.ndarray:
        """Per-vehicle mean position error (N,) [m]."""
        return self.result.e_pos_per_vehicle

    @property
    def e_max(self) -> float:
        """Largest position error [m]."""
        return self.result.e_max

    @property
    def mean_comm_set(self) -> float:
        """Mean communication-set size."""
        return self.result.mean_comm_set

    def summary(self) -> dict[str, Any]:
        """Scalars for JSON output."""
        out = self.result.summary()
        return {**out, "min_thrust": float(self.thrust.min()), "scenario": self.scenario.to_dict()}

    def save(self, path: str | Path) -> Path:
        """Write the summary and every series (states included) to a JSON file."""
        p = self.result.save(path)
        data = json.loads(p.read_text())
        data["scenario"] = self.scenario.to_dict()
        p.write_text(json.dumps(data))
        return p

    def plot(self, path: str | Path) -> Path:
        """Trajectories with references (left) and per-vehicle error over time (right), as PNG."""
        fig = self.result.figure(f"{self.scenario.controller}: e_pos = {self.e_pos:.3g} m")
        ax1, ax2 = fig.axes
        ax1.set_xlabel("x [m]")
        ax1.set_ylabel("altitude y [m]")
        ax2.set_ylabel("position error [m]")
        out = Path(path)
        fig.savefig(out, dpi=110)
        return out


def simulate(sc: Scenario, *, progress: Callable[[int, int], None] | None = None) -> CrossingResult:
    """Run one closed loop of ``sc``. Deterministic: no randomness enters."""
    plant = plant_network(sc)
    res = run_simulation(
        plant, controller(sc), initial_state(sc, plant), reference(sc),
        t1=sc.steps * sc.dt, dt=sc.dt, channels=channels(sc, plant), progress=progress,
    )  # fmt: skip
    return CrossingResult(sc, res)


def simulate_cutoffs(sc: Scenario, cutoffs: list[tuple[float, float]]) -> list[CrossingResult]:
    """Run ``sc`` once per cut-off, vmapped in one compiled loop (approximate controller)."""
    plant = plant_network(sc)
    x0, ref, ch = initial_state(sc, plant), reference(sc), channels(sc, plant)

    def run(cutoff: Array) -> dict[str, Array]:
        return rollout(plant, controller(sc, cutoff), x0, ref, steps=sc.steps, dt=sc.dt,
                       record=Record(), channels=ch)  # fmt: skip

    raw = jax.jit(jax.vmap(run))(jnp.asarray(cutoffs, dtype=float))
    raw = {k: np.asarray(v) for k, v in raw.items()}
    out = []
    for b, c in enumerate(cutoffs):
        cut = (float(c[0]), float(c[1]))
        series = {k: v[b] for k, v in raw.items()}
        ctrl = controller(sc, cut)
        res = finish(plant, ctrl, ref, series, sc.dt, list(ch))
        out.append(CrossingResult(sc.with_(cutoff=cut), res))
    return out
