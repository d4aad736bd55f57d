"""The paper's test bed as a thin composition: scenario → plant → controller → simulate → result.

Choosing Exact, Approximate or Nominal means choosing which coupling model the controller's
network holds; that choice, and every quadrotor word (thrust, downwash, altitude), lives here and
in ``systems``, not in the core. The composition is the same for every vehicle: what differs
(subsystem, downwash, reference, up axis) comes from the scenario's vehicle bundle
(``_vehicles.py``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from .._types import Array
from ..control import (
    AccelerometerObserver,
    DisturbanceObserver,
    FlatnessController,
    LQRWeights,
    ModelBased,
)
from ..model._coupling import Coupling
from ..model._network import Network
from ..neighbours import _allocate
from ..neighbours._allocate import SIZING_SAMPLES, Sizes, allocate, sample_outputs
from ..neighbours._cells import all_others
from ..simulation._remainder import RemainderPlant
from ..simulation._result import SimulationResult
from ..simulation._simulator import Record, finish, rollout
from ..simulation._simulator import simulate as run_simulation
from ..systems._farfield import FAR_TAPER, FarFieldOptions
from ._reach import far_field_on, far_plant, far_trim
from ._scenario import ALL_PAIRS_MAX, MAX_CAPACITY, Scenario

R = TypeVar("R")


def reference(sc: Scenario) -> Callable[[Array], tuple[Array, Array]]:
    """The scenario's flat reference t ↦ (Z_ref, v_ref), its vehicle's (see :class:`Scenario`)."""
    return sc.vehicle.reference(sc)


@dataclass(frozen=True)
class Capacities:
    """Neighbour-list capacities (K, M, E) of the plant and of the controller model, and the
    lists' skin [m] (rebuild margin): the scenario's two lists, under the names the simulator
    gives them ("plant" and the :class:`FlatnessController`'s "model")."""

    plant: Sizes = (16, 8, None)
    model: Sizes = (16, 8, None)
    skin: float = 0.2

    @property
    def lists(self) -> dict[str, Sizes]:
        """``{"plant": plant, "model": model}``, as :func:`flatswarm.run_growing` takes them."""
        return {"plant": self.plant, "model": self.model}

    def with_lists(self, lists: Mapping[str, Sizes], skin: float) -> Capacities:
        """These capacities with the plant's and model's from ``lists`` and the given skin."""
        return Capacities(
            lists.get("plant", self.plant), lists.get("model", self.model), float(skin)
        )

    def run_growing(self, run: Callable[[Capacities], R], fixed: bool = False) -> tuple[R, int]:
        """``run(self)``, redone with the capacities a neighbour-list overflow asked for
        (:func:`flatswarm.run_growing`: at most ``MAX_RERUNS`` times, the skin doubled if a list
        went stale); ``fixed``: raise at once. Returns the result and the number of reruns."""
        return _allocate.run_growing(
            lambda lists, skin: run(self.with_lists(lists, skin)), self.lists, self.skin,
            fixed=fixed,
        )  # fmt: skip


def default_skin(sc: Scenario) -> float:
    """0.2 m, or more for fast runs: a plant list must outlast twice a step's move (v·τ)."""
    return max(0.2, 8.0 * sc.speed * sc.dt)


def size_capacities(sc: Scenario) -> Capacities:
    """Capacities from the neighbours seen along the reference (plus a margin), or the
    scenario's fixed ``capacity``. Cheap next to a run: a few searches of O(N log N)."""
    skin = default_skin(sc)
    if sc.capacity is not None:
        fixed = (sc.capacity, max(sc.capacity, 8), None)
        return Capacities(fixed, fixed, skin)
    big = Capacities((64, 64, None), (64, 64, None), skin)
    found = measure_capacities(
        reference(sc), sc.duration,
        {"plant": _plant_coupling(sc, big), "model": _model(sc, big)},
    )  # fmt: skip
    return Capacities(found["plant"], found["model"], skin)


def measure_capacities(
    ref: Callable[[Array], tuple[Array, Array]],
    duration: float,
    couplings: dict[str, Coupling | None],
) -> dict[str, Sizes]:
    """(K, M, E) of each coupling's neighbour list from the neighbours seen along the
    reference at ``SIZING_SAMPLES`` instants, plus ``CAPACITY_MARGIN``
    (:func:`flatswarm.allocate`; the default :class:`Capacities` for a coupling without a
    list). A list of more than ``MAX_CAPACITY`` candidates is refused."""
    Ys = sample_outputs(ref, duration, SIZING_SAMPLES)
    found: dict[str, Sizes] = {}
    for key, cpl in couplings.items():
        cells = None if cpl is None else cpl.neighbours
        if cells is None:
            found[key] = Capacities().plant
            continue
        found[key] = allocate(cells, Ys, limit=MAX_CAPACITY, name=f"{key} neighbour list")
    return found


def _params(sc: Scenario) -> Any:
    return sc.vehicle.load_params(rho=sc.rho)


def _plant_coupling(sc: Scenario, caps: Capacities, role: str = "plant") -> Coupling:
    downwash, params, reach = sc.vehicle.downwash, _params(sc), sc.reach()
    if reach is None:
        return downwash(sc, params, mode="exact", ordering=sc.ordering)
    cap = caps.plant if role == "plant" else caps.model
    # Under a far field the plant's near part tapers wider (smooth remainder); the exact
    # model keeps the truncated plant's coupling.
    far = role == "plant" and far_field_on(sc.plant_reach, sc.vehicles, sc.vehicle)
    # The plant sums block by block over its padded rows, so it keeps no edge list.
    return downwash(
        sc, params, mode="exact", reach=reach, capacity=cap[0], cell_capacity=cap[1],
        edge_capacity=None if role == "plant" else cap[2], skin=caps.skin, ordering=sc.ordering,
        **({"taper": FAR_TAPER} if far else {}),
    )  # fmt: skip


def _model(sc: Scenario, caps: Capacities, cutoff: Any = None) -> Coupling | None:
    if sc.controller == "nominal":
        return None
    if sc.controller == "exact":
        return _plant_coupling(sc, caps, "model")
    cap = caps.model
    downwash, params = sc.vehicle.downwash, _params(sc)
    cut = sc.cutoff if cutoff is None else cutoff
    if sc.vehicles <= ALL_PAIRS_MAX or (cutoff is not None and isinstance(cutoff, jax.Array)):
        return downwash(sc, params, mode="approximate", cutoff=cut)
    return downwash(
        sc, params, mode="approximate", cutoff=cut, capacity=cap[0], cell_capacity=cap[1],
        edge_capacity=cap[2], skin=caps.skin,
    )  # fmt: skip


def _network(sc: Scenario, coupling: Coupling | None) -> Network:
    """N of the scenario's vehicles under ``coupling``, built unvalidated: the library's
    vehicles and downwash declare their structure in full, and the test suite validates these
    very constructions."""
    v, params = sc.vehicle, _params(sc)
    return Network(
        v.subsystem(params), n=sc.vehicles, coupling=coupling,
        params=v.vehicle_params(params, sc.vehicles), validate=False,
    )  # fmt: skip


def plant_network(
    sc: Scenario, caps: Capacities | None = None, far: FarFieldOptions | None = None
) -> Network:
    """The true network: the scenario's vehicles under exact downwash (planar: drag torque if
    ``torque``), over all pairs or neighbour lists (a finite ``plant_reach``); with a far field
    ("far", or "auto" above ``ALL_PAIRS_MAX`` planar vehicles) a :class:`RemainderPlant` adding
    it on a mesh of options ``far`` (default :class:`FarFieldOptions`) over the run's extent."""
    cpl = _plant_coupling(sc, caps or Capacities())
    if not far_field_on(sc.plant_reach, sc.vehicles, sc.vehicle):
        return _network(sc, cpl)
    return far_plant(sc, cpl, far)


def model_coupling(
    sc: Scenario, cutoff: Array | tuple[float, float] | None = None, caps: Capacities | None = None
) -> Coupling | None:
    """The controller's coupling model: the plant's (exact), a cut-off one, or none (nominal).

    The approximate model sums over neighbour lists above ``ALL_PAIRS_MAX`` vehicles (its
    cut-off box is its support); a traced cut-off (a sweep) always sums over all pairs.
    """
    return _model(sc, caps or Capacities(), cutoff)


def controller(
    sc: Scenario,
    cutoff: Array | tuple[float, float] | None = None,
    caps: Capacities | None = None,
    gain: Any = None,
) -> FlatnessController:
    """Algorithm 1 with the scenario's model, gains and measurement (``gain``: a gain matrix
    (m, r·m) instead of the scenario's LQR weights, e.g. one computed elsewhere)."""
    model = _network(sc, model_coupling(sc, cutoff, caps))
    meas = (
        AccelerometerObserver(bandwidth=sc.observer_bandwidth, measured=3)
        if sc.measurement == "sensor"
        else ModelBased()
    )
    weights = LQRWeights(sc.lqr_q, sc.lqr_r) if gain is None else gain
    bw = sc.disturbance_observer
    dist = None if bw is None else DisturbanceObserver(bw)
    return FlatnessController(model, gain=weights, measurement=meas, disturbance=dist)


def initial_state(sc: Scenario, plant: Network | None = None) -> Array:
    """On the reference, attitude and thrust from the plant's exact flat map (NOTES.md item 7)."""
    net = plant if plant is not None else plant_network(sc)
    Z0, V0 = reference(sc)(jnp.asarray(0.0))
    X0 = net.pure_flat_to_state(Z0, V0)[0]
    if not isinstance(net, RemainderPlant) or net.remainder is None:
        return X0
    # The flat map knows the near part only: trim the thrust for the far field too.
    return far_trim(net, X0, Z0[:, 2])


def channels(sc: Scenario, plant: Network) -> dict[str, Callable[[Array, Array], Array]]:
    """Quadrotor signals recorded with every run: thrust [N] and vertical downwash force [N]
    (along the vehicle's ``up`` axis)."""
    cpl, P, up = plant.coupling, plant.params, sc.vehicle.up
    assert cpl is not None

    def thrust(X: Array, U: Array) -> Array:
        return X[:, 2, 0]

    # All pairs up to ALL_PAIRS_MAX (the reach is inside pair, and no list can overflow); above,
    # a fresh list per call (channels are off there by default).
    everyone = all_others(plant.n) if plant.n <= ALL_PAIRS_MAX else None

    rem = plant.remainder if isinstance(plant, RemainderPlant) else None

    def downwash(X: Array, U: Array) -> Array:
        # All pairs (the reach is inside pair): a list here would go unchecked for overflow.
        near = cpl.eval(X, P, everyone)[:, 1, up] * P["mass"]
        return near if rem is None else near + rem(X, P)[:, 1, up] * P["mass"]

    return {"thrust": thrust, "downwash": downwash}


@dataclass(frozen=True)
class CrossingResult:
    """One run of the crossing scenario, of any vehicle: the generic result plus the scenario
    and its words.

    The errors measure the position: the whole output (planar) or its position coordinates
    alone (3D, ``tracked=(0, 1, 2)``: y = (p, ψ) mixes metres and radians), so ``e_pos``,
    ``e_max`` and ``errors`` are in metres; yaw, where the output has one, is reported as
    :attr:`yaw_error_max`.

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
        """Positions (K, N, d) [m], d = 2 (planar) or 3."""
        assert self.result.outputs is not None, "this run kept no series"
        return self.result.outputs[..., : self.scenario.vehicle.position]

    @property
    def references(self) -> np.ndarray:
        """Reference positions (K, N, d) [m]."""
        assert self.result.references is not None, "this run kept no series"
        return self.result.references[..., : self.scenario.vehicle.position]

    @property
    def inputs(self) -> np.ndarray:
        """Inputs (K, N, m): planar (T̈ [N/s²], τ [N m]), 3D (T̈, and the three torques)."""
        assert self.result.inputs is not None, "this run kept no series"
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
        """Full states (K, N, r, n_r)."""
        assert self.result.states is not None
        return self.result.states

    @property
    def errors(self) -> np.ndarray:
        """‖p^i(kτ) − p^i_ref(kτ)‖, shape (K, N) [m]."""
        return self.result.errors

    @property
    def e_pos(self) -> float:
        """The paper's mean position error [m] (from the series, or the loop's sums)."""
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
    def mean_comm_set(self) -> float | None:
        """Mean communication-set size (None where it was not counted)."""
        return self.result.mean_comm_set

    @property
    def yaw_error_max(self) -> float | None:
        """Largest |ψ − ψ_ref| [rad], or None when the output has no yaw or the run kept no
        series."""
        out, ref, k = self.result.outputs, self.result.references, self.scenario.vehicle.yaw
        if out is None or ref is None or k is None:
            return None
        return float(np.abs(out[..., k] - ref[..., k]).max())

    def summary(self) -> dict[str, Any]:
        """Scalars for JSON output: the generic summary, the system, yaw (where the output has
        one) and the scenario."""
        out = {**self.result.summary(), "system": self.scenario.system}
        if self.scenario.vehicle.yaw is not None:
            out["yaw_error_max"] = self.yaw_error_max
        return {**out, "scenario": self.scenario.to_dict()}

    def save(self, path: str | Path) -> Path:
        """Write the summary and every series (states included) to a JSON file."""
        p = self.result.save(path)
        data = json.loads(p.read_text())
        data["scenario"] = self.scenario.to_dict()
        p.write_text(json.dumps(data))
        return p

    def plot(self, path: str | Path) -> Path:
        """The vehicle's figure of the run, as PNG (planar: trajectories with references, left,
        and per-vehicle error over time, right; 3D: :func:`plot3d`)."""
        return self.scenario.vehicle.plot(self, path)


def simulate(
    sc: Scenario,
    *,
    progress: Callable[[int, int], None] | None = None,
    record: Record | bool | None = None,
    channels_on: bool | None = None,
    shard: bool | None = None,
    far: FarFieldOptions | None = None,
) -> CrossingResult:
    """Run one closed loop of ``sc``. Deterministic: no randomness enters.

    Neighbour lists are sized along the reference; if one still overflows, the run is redone
    with the capacity it needed (at most ``MAX_RERUNS`` times; ``result.meta["reruns"]``), or,
    with a fixed ``capacity``, the :class:`CapacityError` is raised.

    Args:
        record: as :func:`flatswarm.simulate` (default: series when small).
        channels_on: record thrust and downwash (default: only when N ≤ ``ALL_PAIRS_MAX``; the
            downwash channel costs one more coupling evaluation per step).
        shard: as :func:`flatswarm.simulate` (default: over all devices when there are several).
        far: the far field's mesh options, where the plant has one (:func:`plant_network`).
    """
    with_channels = sc.vehicles <= ALL_PAIRS_MAX if channels_on is None else channels_on

    def run(caps: Capacities) -> SimulationResult:
        plant = plant_network(sc, caps, far)
        return run_simulation(
            plant, controller(sc, caps=caps), initial_state(sc, plant), reference(sc),
            t1=sc.steps * sc.dt, dt=sc.dt,
            channels=channels(sc, plant) if with_channels else None,
            progress=progress, record=record, shard=shard, tracked=sc.vehicle.tracked,
        )  # fmt: skip

    res, reruns = size_capacities(sc).run_growing(run, fixed=sc.capacity is not None)
    meta = {**res.meta, "controller": sc.controller, "reruns": reruns}
    return CrossingResult(sc, replace(res, meta=meta))


def simulate_cutoffs(sc: Scenario, cutoffs: list[tuple[float, float]]) -> list[CrossingResult]:
    """Run ``sc`` once per cut-off, vmapped in one compiled loop (approximate controller)."""
    plant = plant_network(sc)
    x0, ref, ch = initial_state(sc, plant), reference(sc), channels(sc, plant)
    tracked = sc.vehicle.tracked

    def run(cutoff: Array) -> dict[str, Array]:
        return rollout(plant, controller(sc, cutoff), x0, ref, steps=sc.steps, dt=sc.dt,
                       record=Record(), channels=ch, tracked=tracked)  # fmt: skip

    raw = jax.jit(jax.vmap(run))(jnp.asarray(cutoffs, dtype=float))
    raw = {k: np.asarray(v) for k, v in raw.items()}
    out = []
    for b, c in enumerate(cutoffs):
        cut = (float(c[0]), float(c[1]))
        series = {k: v[b] for k, v in raw.items()}
        ctrl = controller(sc, cut)
        res = finish(plant, ctrl, ref, series, sc.dt, list(ch), tracked=tracked)
        out.append(CrossingResult(sc.with_(cutoff=cut), res))
    return out
