"""3D crossing: layers of quadrotors that cross over one another under axisymmetric downwash.

The same composition as the planar test bed (``_simulation.py``): scenario → plant (exact 3D
downwash) → controller (Algorithm 1 on an exact, cut-off or uncoupled model) → ``simulate`` →
result, with every quadrotor word kept here and in ``systems``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._coupling import Coupling
from .._errors import FlatswarmError
from .._neighbours import all_others
from .._network import Network
from .._result import SimulationResult
from .._simulator import Record
from .._simulator import simulate as run_simulation
from .._types import Array
from ..control import FlatnessController, LQRWeights, ModelBased
from ..systems._downwash3d import NODES, NODES_RANGE, downwash3d_coupling
from ..systems._quadrotor3d import load_quadrotor3d_params, quadrotor3d, vehicle3d_params
from ._scenario import (
    ALL_PAIRS_MAX,
    ControllerKind,
    OrderingKind,
    _read_toml,
    controller_field,
    plant_reach_field,
    quote,
    resolve_reach,
)
from ._simulation import Capacities, measure_capacities

#: Largest N of a 3D scenario. Above ``ALL_PAIRS_MAX`` the plant's downwash is truncated at
#: ``DEFAULT_REACH3D`` (``plant_reach = "auto"``) and every sum runs over neighbour lists.
MAX_VEHICLES3D = 10**5
#: Reach (R_h, R_z) [m] of the truncated 3D plant downwash when ``plant_reach = "auto"`` and
#: N > ``ALL_PAIRS_MAX``: full force within (2.25, 4.25) m, tapered to zero at the reach (the
#: planar default); at most 0.0022 N dropped per pair at hover (downwash3d_tail_bound).
DEFAULT_REACH3D = (2.75, 4.75)
#: Most vehicles whose plant may sum the 3D downwash over all N² pairs (``plant_reach = "all"``):
#: each pair is a quadrature, and all pairs at N = 512 hold about 1 GiB of intermediates.
ALL_PAIRS_MAX3D = 512
#: Most steps of a 3D run.
MAX_STEPS3D = 10**6

# (low, high, low end open) of every number.
_RANGES3D: dict[str, tuple[float, float, bool]] = {
    "cutoff": (0.0, 1e3, True),
    "speed": (0.0, 100.0, False),
    "duration": (0.0, 1e4, True),
    "dt": (1e-6, 1.0, False),
    "rho": (0.0, 2e4, False),
    "layer_spacing": (0.0, 1e3, True),
    "lane_spacing": (0.0, 1e3, False),
    "turn": (-360.0, 360.0, False),
    "stagger": (0.0, 1e3, False),
    "lqr_q": (1e-8, 1e8, False),
    "lqr_r": (1e-8, 1e8, False),
}


def _num(name: str, v: Any) -> float:
    lo, hi, lo_open = _RANGES3D[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise FlatswarmError(f"scenario field '{name}' must be a finite number, got {quote(v)}")
    x = float(v)
    if (lo_open and x <= lo) or (not lo_open and x < lo) or x > hi:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise FlatswarmError(f"scenario field '{name}' must lie in {rng}, got {quote(v)}")
    return x


@dataclass(frozen=True)
class Scenario3D:
    """Layers of 3D quadrotors crossing over one another (defaults: N = 4 in 2 layers, 5 s).

    Vehicle i (0-based) flies in layer l = i // C and lane c = i % C, C = ``per_layer``, of
    L = ceil(N / C) layers. Layer l heads at l·``turn`` degrees from +x (default 90: each layer
    crosses the one below at right angles) along the unit vector e_l, its lanes abreast at
    o_c = ``lane_spacing``·(c − (C−1)/2) along e_l rotated by +90°, at altitude
    ``layer_spacing``·(L − l) − ``stagger``·c; position p = v (t − T/2) e_l + o_c e_l⊥, yaw the
    heading (wrapped to (−π, π]). Every layer passes over the origin at t = T/2; with the
    default 2 × 2, vehicle 0 passes directly over vehicle 3 at T/2 − 0.5 s and vehicle 1 over
    vehicle 2 at T/2 + 0.5 s, 1 m apart (where downwash is strongest), and the other two pairs
    pass 0.71 m aside. Index order is altitude order (highest first).

    Attributes:
        vehicles: N in [1, ``MAX_VEHICLES3D``]; per_layer: C ≥ 1 lanes per layer (default 2).
        controller: "exact", "approximate" or "nominal" (the model Algorithm 1 holds).
        cutoff: (R_h, R_z) [m] of the approximate model's cylinder (default (1.0, 2.5)). The
            axisymmetric wake 1 m below is wide, its pressure e-folds at δz/√(2 C2) = 0.85 m,
            so the paper's planar δ̄x = 0.5 keeps too little of it (e_pos 7.2e-3 against
            Nominal's 9.9e-3 at the defaults, against 2.9e-3 with 1.0).
        speed: v [m/s] (default 1); duration: T [s] (default 5); dt: control period and RK4
            step [s] (default 0.01), dividing T.
        rho: air density [kg/m³] (default 1.0, as in the planar runs).
        layer_spacing [m] (default 1), lane_spacing [m] (default 1; above the 0.3 m footprint
            when C > 1), turn [deg] (default 90), stagger [m] between lanes (default 0.01, so
            that index order is altitude order; stagger·(C−1) < layer_spacing).
        lqr_q, lqr_r: flat-space LQR weights Q = q·I_16, R = r·I_4 (default 100, 1).
        plant_reach: the plant's downwash range: "all" (every vehicle above), [R_h, R_z] [m]
            (truncated and tapered, see :func:`~flatswarm.systems.downwash3d_coupling`), or
            "auto" (default): "all" up to N = ``ALL_PAIRS_MAX``, else ``DEFAULT_REACH3D``. A
            truncated plant, and the approximate model above ``ALL_PAIRS_MAX``, sum over
            neighbour lists sized along the reference.
        ordering: the exact model's acyclic order, "index" (default; the layout's index order
            is altitude order) or "altitude" (re-derived from the state at every step).
        nodes: points of the downwash's disk quadrature, in the plant and in both models
            (default 48; 16 keep 1e-10 where vehicles stay 0.5 m apart vertically, at a third
            of the cost: see :func:`~flatswarm.systems.downwash3d_coupling`).

    The measurement is model-based (Z = Λ through the controller's own model), the planar
    default; the initial state is on the reference, trimmed by the plant's exact flat map.
    """

    vehicles: int = 4
    per_layer: int = 2
    controller: ControllerKind = "exact"
    cutoff: tuple[float, float] = (1.0, 2.5)
    speed: float = 1.0
    duration: float = 5.0
    dt: float = 0.01
    rho: float = 1.0
    layer_spacing: float = 1.0
    lane_spacing: float = 1.0
    turn: float = 90.0
    stagger: float = 0.01
    lqr_q: float = 100.0
    lqr_r: float = 1.0
    plant_reach: str | tuple[float, float] = "auto"
    ordering: OrderingKind = "index"
    nodes: int = NODES

    def __post_init__(self) -> None:
        for name, hi in (("vehicles", MAX_VEHICLES3D), ("per_layer", MAX_VEHICLES3D)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
                raise FlatswarmError(
                    f"scenario field '{name}' must be an integer in [1, {hi}], got {quote(v)}"
                )
        controller_field(self.controller)
        if not isinstance(self.cutoff, (tuple, list)) or len(self.cutoff) != 2:
            raise FlatswarmError(
                f"scenario field 'cutoff' must be two numbers, got {quote(self.cutoff)}"
            )
        object.__setattr__(self, "cutoff", tuple(_num("cutoff", c) for c in self.cutoff))
        for name in _RANGES3D:
            if name != "cutoff":
                object.__setattr__(self, name, _num(name, getattr(self, name)))
        if self.dt > self.duration:
            raise FlatswarmError(
                f"scenario field 'dt' ({quote(self.dt)}) exceeds 'duration' "
                f"({quote(self.duration)})"
            )
        if self.steps > MAX_STEPS3D or abs(self.steps * self.dt - self.duration) > 1e-9 * max(
            self.duration, 1.0
        ):
            raise FlatswarmError(
                f"scenario field 'dt' ({quote(self.dt)}) must divide 'duration' "
                f"({quote(self.duration)}) into at most {MAX_STEPS3D} whole steps"
            )
        object.__setattr__(self, "plant_reach", plant_reach_field(self.plant_reach, "[R_h, R_z]"))
        lo, hi = NODES_RANGE
        n = self.nodes
        if isinstance(n, bool) or not isinstance(n, int) or not lo <= n <= hi:
            raise FlatswarmError(
                f"scenario field 'nodes' must be an integer in [{lo}, {hi}], got {quote(n)}"
            )
        if self.reach() is None and self.vehicles > ALL_PAIRS_MAX3D:
            raise FlatswarmError(
                f"scenario field 'plant_reach' = \"all\" sums the 3D downwash over all N² pairs, "
                f"at most {ALL_PAIRS_MAX3D} vehicles (got {self.vehicles}); give a reach "
                '[R_h, R_z] or "auto"'
            )
        if not isinstance(self.ordering, str) or self.ordering not in ("index", "altitude"):
            raise FlatswarmError(
                "scenario field 'ordering' must be one of index, altitude, "
                f"got {quote(self.ordering)}"
            )
        C = min(self.per_layer, self.vehicles)
        if C > 1 and self.lane_spacing <= 0.3:
            raise FlatswarmError(
                f"scenario field 'lane_spacing' ({quote(self.lane_spacing)}) must exceed a "
                "vehicle's footprint (0.3 m) with several lanes: vehicles of one layer would meet"
            )
        if C > 1 and self.stagger * (C - 1) >= self.layer_spacing:
            raise FlatswarmError(
                f"scenario fields 'stagger' ({quote(self.stagger)}) and 'layer_spacing' "
                f"({quote(self.layer_spacing)}): the lanes of a layer span stagger·(C−1) = "
                f"{self.stagger * (C - 1):.6g} m, which must stay below the layer spacing"
            )

    @property
    def steps(self) -> int:
        """T/τ."""
        return max(1, round(self.duration / self.dt))

    @property
    def layers(self) -> int:
        """L = ceil(N / C)."""
        return -(-self.vehicles // self.per_layer)

    def reach(self) -> tuple[float, float] | None:
        """The plant's downwash reach (R_h, R_z) [m], or None for all pairs."""
        return resolve_reach(self.plant_reach, self.vehicles, DEFAULT_REACH3D)

    def with_(self, **changes: Any) -> Scenario3D:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON."""
        d = asdict(self)
        d["cutoff"] = list(self.cutoff)
        if isinstance(self.plant_reach, tuple):
            d["plant_reach"] = list(self.plant_reach)
        return d

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> Scenario3D:
        """Read a scenario file (field names at the top level or in one ``[scenario]`` table)."""
        name, data = _read_toml(path)
        table = data.get("scenario", data)
        if not isinstance(table, dict):
            raise FlatswarmError(f"scenario file {name}: 'scenario' must be a table")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in {*table, *overrides} - known)
        if unknown:
            raise FlatswarmError(
                f"scenario file {name}: unknown field(s) {', '.join(unknown[:5])}; "
                f"known: {', '.join(sorted(known))}"
            )
        args = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        return cls(**{**args, **overrides})

    def layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per vehicle: heading e_l (N, 2), lane offset o_c e_l⊥ (N, 2), altitude (N,) and yaw
        (N,) of the reference."""
        n, C, L = self.vehicles, self.per_layer, self.layers
        layer, lane = np.arange(n) // C, np.arange(n) % C
        h = np.deg2rad(self.turn) * layer
        e = np.stack([np.cos(h), np.sin(h)], axis=-1)
        perp = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        off = (self.lane_spacing * (lane - (C - 1) / 2))[:, None] * perp
        alt = self.layer_spacing * (L - layer) - self.stagger * lane
        yaw = np.angle(np.exp(1j * h))
        return e, off, alt, yaw


def reference3d(sc: Scenario3D) -> Callable[[Array], tuple[Array, Array]]:
    """Flat reference: y = (p, ψ), p = v (t − T/2) e_l + lane offset at constant altitude."""
    e, off, alt, yaw = (jnp.asarray(a) for a in sc.layout())
    n, v, T = sc.vehicles, sc.speed, sc.duration

    def ref(t: Array) -> tuple[Array, Array]:
        xy = v * (t - T / 2) * e + off
        p = jnp.concatenate([xy, alt[:, None], yaw[:, None]], axis=-1)
        vel = jnp.concatenate([v * e, jnp.zeros((n, 2))], axis=-1)
        zero = jnp.zeros((n, 4))
        return jnp.stack([p, vel, zero, zero], axis=1), zero

    return ref


def _params(sc: Scenario3D) -> Any:
    return load_quadrotor3d_params(rho=sc.rho)


def _plant_coupling3d(sc: Scenario3D, caps: Capacities, role: str = "plant") -> Coupling:
    reach = sc.reach()
    if reach is None:
        return downwash3d_coupling(_params(sc), mode="exact", ordering=sc.ordering, nodes=sc.nodes)
    K, M, E = caps.plant if role == "plant" else caps.model
    # The plant sums block by block over its padded rows, so it keeps no edge list.
    return downwash3d_coupling(
        _params(sc), mode="exact", reach=reach, capacity=K, cell_capacity=M,
        edge_capacity=None if role == "plant" else E, skin=caps.skin, ordering=sc.ordering,
        nodes=sc.nodes,
    )  # fmt: skip


def model_coupling3d(sc: Scenario3D, caps: Capacities | None = None) -> Coupling | None:
    """The controller's model: the plant's exact downwash, the cut-off one (over neighbour
    lists above ``ALL_PAIRS_MAX``), or none."""
    c = caps or Capacities()
    if sc.controller == "nominal":
        return None
    if sc.controller == "exact":
        return _plant_coupling3d(sc, c, "model")
    if sc.vehicles <= ALL_PAIRS_MAX:
        return downwash3d_coupling(
            _params(sc), mode="approximate", cutoff=sc.cutoff, nodes=sc.nodes
        )
    K, M, E = c.model
    return downwash3d_coupling(
        _params(sc), mode="approximate", cutoff=sc.cutoff, capacity=K, cell_capacity=M,
        edge_capacity=E, skin=c.skin, nodes=sc.nodes,
    )  # fmt: skip


def size_capacities3d(sc: Scenario3D) -> Capacities:
    """Neighbour-list capacities from the neighbours seen along the reference, plus a margin
    (as the planar :func:`~flatswarm.experiments.size_capacities`)."""
    skin = max(0.2, 8.0 * sc.speed * sc.dt)  # a plant list outlasts twice a step's move
    big = Capacities((64, 64, None), (64, 64, None), skin)
    found = measure_capacities(
        reference3d(sc), sc.duration,
        {"plant": _plant_coupling3d(sc, big), "model": model_coupling3d(sc, big)},
    )  # fmt: skip
    return Capacities(found["plant"], found["model"], skin)


def plant_network3d(sc: Scenario3D, caps: Capacities | None = None) -> Network:
    """The true network: 3D quadrotors under exact downwash, over all pairs or, with a finite
    reach, over neighbour lists (unvalidated: the library's maps declare their structure, and
    the tests validate this very construction)."""
    p = _params(sc)
    return Network(
        quadrotor3d(p), n=sc.vehicles, coupling=_plant_coupling3d(sc, caps or Capacities()),
        params=vehicle3d_params(p, sc.vehicles), validate=False,
    )  # fmt: skip


def controller3d(sc: Scenario3D, caps: Capacities | None = None) -> FlatnessController:
    """Algorithm 1 with the scenario's model, LQR weights and the model-based measurement."""
    p = _params(sc)
    model = Network(
        quadrotor3d(p), n=sc.vehicles, coupling=model_coupling3d(sc, caps),
        params=vehicle3d_params(p, sc.vehicles), validate=False,
    )  # fmt: skip
    return FlatnessController(model, gain=LQRWeights(sc.lqr_q, sc.lqr_r), measurement=ModelBased())


def initial_state3d(sc: Scenario3D, plant: Network | None = None) -> Array:
    """On the reference, attitude and thrust from the plant's exact flat map."""
    net = plant if plant is not None else plant_network3d(sc)
    Z0, V0 = reference3d(sc)(jnp.asarray(0.0))
    return net.pure_flat_to_state(Z0, V0)[0]


def channels3d(plant: Network) -> dict[str, Callable[[Array, Array], Array]]:
    """Thrust [N] and vertical downwash force [N] of each vehicle, recorded with every run."""
    cpl, P = plant.coupling, plant.params
    assert cpl is not None
    # All pairs (the reach is inside pair): a list here would go unchecked for overflow.
    everyone = all_others(plant.n) if plant.n <= ALL_PAIRS_MAX else None

    def thrust(X: Array, U: Array) -> Array:
        return X[:, 2, 0]

    def downwash(X: Array, U: Array) -> Array:
        return cpl.eval(X, P, everyone)[:, 1, 2] * P["mass"]

    return {"thrust": thrust, "downwash": downwash}


@dataclass(frozen=True)
class Crossing3DResult:
    """One 3D run: the generic result plus the scenario and its words.

    The run tracks the position error alone (``tracked=(0, 1, 2)``: y = (p, ψ) mixes metres
    and radians), so ``e_pos``, ``e_max`` and ``errors`` are in metres; yaw, which no force here
    disturbs, is reported as :attr:`yaw_error_max` (when the series were kept).
    """

    scenario: Scenario3D
    result: SimulationResult

    @property
    def t(self) -> np.ndarray:
        """(K,) [s]."""
        return self.result.t

    @property
    def positions(self) -> np.ndarray:
        """(K, N, 3) [m]."""
        assert self.result.outputs is not None, "this run kept no series"
        return self.result.outputs[..., :3]

    @property
    def references(self) -> np.ndarray:
        """Reference positions (K, N, 3) [m]."""
        assert self.result.references is not None, "this run kept no series"
        return self.result.references[..., :3]

    @property
    def downwash(self) -> np.ndarray:
        """Vertical downwash force on each vehicle (K, N) [N]."""
        return self.result.channels["downwash"]

    @property
    def errors(self) -> np.ndarray:
        """‖p − p_ref‖ (K, N) [m] (needs the series)."""
        return np.linalg.norm(self.positions - self.references, axis=-1)

    @property
    def e_pos(self) -> float:
        """Mean position error τ/(N T) Σ_i Σ_k ‖p^i − p^i_ref‖ [m] (from the series, or the
        loop's sums of a run that tracked the position, ``tracked=(0, 1, 2)``)."""
        if self.result.has_series:
            return float(self.errors.mean())
        return self._tracked().e_pos

    @property
    def e_max(self) -> float:
        """Largest position error [m]."""
        if self.result.has_series:
            return float(self.errors.max())
        return self._tracked().e_max

    def _tracked(self) -> SimulationResult:
        if self.result.tracked != (0, 1, 2):
            raise ValueError("this run kept no series and did not track the position alone")
        return self.result

    @property
    def yaw_error_max(self) -> float | None:
        """Largest |ψ − ψ_ref| [rad], or None when the run kept no series."""
        out, ref = self.result.outputs, self.result.references
        if out is None or ref is None:
            return None
        return float(np.abs(out[..., 3] - ref[..., 3]).max())

    def summary(self) -> dict[str, Any]:
        """The generic summary (position-only errors), yaw, and the scenario."""
        out = self.result.summary()
        out.update(
            e_pos=self.e_pos, e_max=self.e_max, yaw_error_max=self.yaw_error_max,
            system="quadrotor3d",
            scenario=self.scenario.to_dict(),
        )  # fmt: skip
        return out


def simulate3d(
    sc: Scenario3D,
    *,
    progress: Callable[[int, int], None] | None = None,
    record: bool | None = None,
) -> Crossing3DResult:
    """Run one closed loop of ``sc`` (deterministic).

    ``record``: None (default) keeps the series when they fit ``SERIES_AUTO_BYTES`` (256 MiB)
    and the loop's reductions always; True keeps them whatever their size, False only the
    reductions. The thrust and downwash channels are recorded up to ``ALL_PAIRS_MAX`` vehicles.
    Neighbour lists are sized along the reference and regrown after an overflow, as the
    planar ``simulate`` does (``result.meta["reruns"]``).
    """
    small = sc.vehicles <= ALL_PAIRS_MAX
    rec: Record | bool | None = Record(series=False) if record is False else record

    def run(caps: Capacities) -> SimulationResult:
        plant = plant_network3d(sc, caps)
        return run_simulation(
            plant, controller3d(sc, caps), initial_state3d(sc, plant), reference3d(sc),
            t1=sc.steps * sc.dt, dt=sc.dt, channels=channels3d(plant) if small else None,
            progress=progress, record=rec, tracked=(0, 1, 2),
        )  # fmt: skip

    caps = size_capacities3d(sc) if sc.reach() is not None or not small else Capacities()
    res, reruns = caps.run_growing(run, fixed=False)
    meta = {**res.meta, "controller": sc.controller, "reruns": reruns}
    return Crossing3DResult(sc, replace(res, meta=meta))


def table3d(
    sc: Scenario3D | None = None, controllers: tuple[str, ...] = ("exact", "approximate", "nominal")
) -> dict[str, dict[str, Any]]:
    """The 3D table: per controller, e_pos and e_max [m], mean communication set, the largest
    downward force [N] and wall times [s]."""
    base = sc if sc is not None else Scenario3D()
    out: dict[str, dict[str, Any]] = {}
    for name in controllers:
        r = simulate3d(base.with_(controller=name))
        out[name] = {
            "e_pos": r.e_pos,
            "e_max": r.e_max,
            "yaw_error_max": r.yaw_error_max,
            "mean_comm_set": r.result.mean_comm_set,
            "max_downwash": (
                -r.result.channel_range["downwash"][0]
                if "downwash" in r.result.channel_range
                else None
            ),
            "wall_s": dict(r.result.timing),
        }
    return out


def _views(axes: Any) -> tuple[Any, Any]:
    ax1, ax2 = axes
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("altitude z [m]")
    ax1.set_title("side view (x–z)")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view (x–y)")
    ax2.set_aspect("equal", adjustable="datalim")
    return ax1, ax2


def plot3d(res: Crossing3DResult, path: str | Path) -> Path:
    """Two-view projection (x–z and x–y) of trajectories (solid) and references (dotted), and
    the altitude error z − z_ref over time (the downwash's mark, too small to see in metres), PNG.
    """
    from matplotlib.figure import Figure  # here: a vehicle's process never draws

    fig = Figure(figsize=(13, 4.2))
    ax1, ax2 = _views(fig.subplots(1, 3)[:2])
    ax3 = fig.axes[2]
    P, R = res.positions, res.references
    every = max(1, P.shape[0] // 20)  # markers: a layer flying along y is a point in x–z
    for i in range(P.shape[1]):
        (line,) = ax1.plot(P[:, i, 0], P[:, i, 2], lw=1.2, marker=".", markevery=every,
                           label=f"vehicle {i}")  # fmt: skip
        ax1.plot(R[:, i, 0], R[:, i, 2], ":", color="grey", lw=0.8)
        ax2.plot(P[:, i, 0], P[:, i, 1], lw=1.2, color=line.get_color())
        ax2.plot(R[:, i, 0], R[:, i, 1], ":", color="grey", lw=0.8)
        ax3.plot(res.t, 1e3 * (P[:, i, 2] - R[:, i, 2]), lw=1.2, color=line.get_color())
    ax1.set_ylim(R[..., 2].min() - 0.5, R[..., 2].max() + 0.5)
    ax1.legend(fontsize=7, loc="lower right")
    ax3.set_xlabel("t [s]")
    ax3.set_ylabel("z − z_ref [mm]")
    ax3.set_title("altitude error")
    fig.suptitle(f"3D crossing, {res.scenario.controller}: e_pos = {res.e_pos:.3g} m")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    return out


def animate3d(res: Crossing3DResult, path: str | Path, frames: int = 40) -> Path:
    """GIF of the crossing in both views, with downwash arrows in the side view (the largest
    force drawn 0.5 m long: 3D forces are a few hundredths of a newton)."""
    from matplotlib import animation
    from matplotlib.figure import Figure

    P, R, F = res.positions, res.references, res.downwash
    peak = max(float(np.abs(F).max()), 1e-12)
    F = F * (0.5 / peak)
    K, N, _ = P.shape
    idx = np.linspace(0, K - 1, frames).astype(int)
    fig = Figure(figsize=(8, 3.4))
    ax1, ax2 = _views(fig.subplots(1, 2))
    for i in range(N):
        ax1.plot(R[:, i, 0], R[:, i, 2], ":", color="grey", lw=0.8)
        ax2.plot(R[:, i, 0], R[:, i, 1], ":", color="grey", lw=0.8)
    ax1.set_ylim(R[..., 2].min() - 0.7, R[..., 2].max() + 0.5)
    side = ax1.scatter(P[0, :, 0], P[0, :, 2], c="k", s=16, zorder=3)
    top = ax2.scatter(P[0, :, 0], P[0, :, 1], c="k", s=16, zorder=3)
    quiv = ax1.quiver(P[0, :, 0], P[0, :, 2], np.zeros(N), F[0], color="tab:red",
                      angles="xy", scale_units="xy", scale=1.0)  # fmt: skip
    label = ax1.text(0.02, 0.92, "", transform=ax1.transAxes)
    fig.suptitle(
        f"3D crossing, {res.scenario.controller} controller (downwash: 0.5 m = {peak:.2g} N)"
    )
    fig.tight_layout()

    def update(f: int) -> tuple[Any, ...]:
        k = idx[f]
        side.set_offsets(P[k][:, [0, 2]])
        top.set_offsets(P[k][:, :2])
        quiv.set_offsets(P[k][:, [0, 2]])
        quiv.set_UVC(np.zeros(N), F[k])
        label.set_text(f"t = {res.t[k]:.2f} s")
        return side, top, quiv, label

    anim = animation.FuncAnimation(fig, update, frames=frames, blit=False)
    out = Path(path)
    anim.save(out, writer=animation.PillowWriter(fps=10), dpi=70)
    return out
