"""Closed-loop simulation of any network under any controller: RK4 with zero-order hold.

``simulate`` composes the loop once (plant field, sensors, controller, recorder), jits it and scans
it over time; nothing branches on options inside the loop. A long run is scanned in chunks so that
progress can be reported between them; the chunks give the same numbers as one scan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import FlatswarmError, NonFiniteError, ShapeError, SingularityError
from ._flatmap import build_flat_outputs
from ._neighbours import (
    CapacityError,
    CellList,
    Neighbours,
    cache_init,
    cache_update,
    mark_stale,
)
from ._network import Network
from ._result import SimulationResult
from ._setup import (
    Channel,
    Reference,
    Setup,
    check_reference,
    step_count,
    tracked_axes,
)
from ._types import Array, JointInput, JointState
from .control import AbstractController, Observation

Field = Callable[[JointState, JointInput], JointState]
#: Largest recorded series, in bytes, before simulate refuses the run.
MAX_RECORD_BYTES = 8 * 2**30


#: Recorded series smaller than this [bytes] are kept automatically (``Record(series=None)``).
SERIES_AUTO_BYTES = 256 * 2**20
#: Sentinel step of a check that never failed.
_NEVER = 2**31 - 1
#: The in-loop checks, in the order they are named when several fail at one step: the most
#: specific first (a state that leaves its region usually turns non-finite in the same step).
CHECKS = ("x0_region", "x0_domain", "region", "domain", "finite", "order", "lists")


@dataclass(frozen=True)
class Record:
    """What :func:`simulate` keeps at every step.

    Whatever is recorded, the loop reduces in place: per-agent error sums and maxima,
    communication-set statistics and message counts, and the first failure of every check, so
    a run of 10^5 agents needs memory for its state only.

    Attributes:
        series: keep the time series (outputs, inputs, references; ``states`` and ``comm`` if
            set). None (default): keep them when they need less than ``SERIES_AUTO_BYTES``.
        states: with the series, also the full state X (K, N, r, m).
        comm: with the series, each agent's communication-set size at each step (K, N).
    """

    series: bool | None = None
    states: bool = True
    comm: bool = True

    def bytes_per_step(self, n: int, r: int, m: int, channels: int) -> int:
        """Bytes one step adds to the recorded series."""
        return (
            8 * n * m * 2
            + (8 * n * r * m if self.states else 0)
            + (4 * n if self.comm else 0)
            + 8 * n * channels
        )

    def resolve(self, steps: int, n: int, r: int, m: int, channels: int) -> Record:
        """``series`` decided: True if asked, or automatically when small enough."""
        if self.series is not None:
            return self
        size = steps * self.bytes_per_step(n, r, m, channels)
        return replace(self, series=size <= SERIES_AUTO_BYTES)


def rk4_step(field: Field, X: JointState, U: JointInput, dt: float) -> JointState:
    """One classical Runge–Kutta step with U held constant."""
    k1 = field(X, U)
    k2 = field(X + 0.5 * dt * k1, U)
    k3 = field(X + 0.5 * dt * k2, U)
    k4 = field(X + dt * k3, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_stages(
    field: Field, X: JointState, U: JointInput, dt: float
) -> tuple[JointState, JointState]:
    """:func:`rk4_step`'s result, the same arithmetic, and the three intermediate points where it
    evaluates the field, (3, N, r, m): a region left within the step is seen there."""
    k1 = field(X, U)
    y2 = X + 0.5 * dt * k1
    k2 = field(y2, U)
    y3 = X + 0.5 * dt * k2
    k3 = field(y3, U)
    y4 = X + dt * k3
    k4 = field(y4, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), jnp.stack([y2, y3, y4])


def simulate(
    plant: Network | Setup,
    controller: AbstractController | None = None,
    x0: JointState | None = None,
    reference: Reference | None = None,
    *,
    t1: float | None = None,
    dt: float | None = None,
    record: Record | bool | None = None,
    channels: Mapping[str, Channel] | None = None,
    progress: Callable[[int, int], None] | None = None,
    shard: bool | None = None,
    tracked: Sequence[int] | None = None,
) -> SimulationResult:
    """Run ``controller`` on ``plant`` from x0 for t1 seconds at control period dt.

    ``simulate(setup)`` runs a :class:`~flatswarm.Setup` (its channels and tracked coordinates
    included); ``simulate(plant, controller, x0, reference, t1=..., dt=...)`` is the same run
    spelled out.

    Args:
        plant: the true network (its coupling and per-subsystem parameters), or a Setup.
        controller: any :class:`~flatswarm.control.AbstractController`.
        x0: initial state (N, r, m).
        reference: ``reference(t) -> (Z_ref (N, r, m), V_ref (N, m))``, pure jax.
        t1: duration [s]; dt: RK4 step and control period [s] (dt must divide t1).
        record: what to keep: a :class:`Record` (default ``Record()``: series when small), True
            (every series, whatever its size) or False (no states or comm series);
            ``Record(series=False)`` keeps the reductions only.
        channels: named per-agent signals ``fn(X, U) -> (N,)`` (e.g. thrust, downwash); their
            series are kept with the others, and their minimum and maximum always.
        progress: ``progress(done, total)`` called between chunks of the compiled loop.
        shard: split the agent axis over the visible devices (a 1-D ``jax.sharding`` mesh);
            None (default): when there is more than one device and it divides N. XLA
            partitions the loop; a neighbour gather across shards becomes communication.
        tracked: the coordinates of the flat output y that the tracking error ‖y − y_ref‖
            (e_pos, e_max) measures; None (default): all of them. A 3D quadrotor's y = (p, ψ)
            mixes metres and radians: ``tracked=(0, 1, 2)`` is its position error.

    Returns:
        A :class:`SimulationResult` with samples at t = dt, 2 dt, …, t1.

    Raises:
        FlatswarmError: bad arguments (shapes, a dt that does not divide t1, too many steps).
        CapacityError: a neighbour list overflowed (it names the capacity needed).
        SingularityError: the run left the plant's domain or region, or the controller model's
            acyclic order (named: agent and time).
        NonFiniteError: the run diverged (named: agent and time).
    """
    if isinstance(plant, Setup):
        if controller is not None or x0 is not None or reference is not None:
            raise FlatswarmError("simulate(setup) takes no controller, x0 or reference")
        if t1 is not None or dt is not None:
            raise FlatswarmError("simulate(setup): t1 and dt are the Setup's (Setup.with_)")
        st = plant
        plant, controller, x0, reference = st.plant, st.controller, st.x0, st.reference
        t1, dt = st.t1, st.dt
        channels = st.channels if channels is None else channels
        tracked = st.tracked if tracked is None else tracked
    elif controller is None or x0 is None or reference is None or t1 is None or dt is None:
        raise FlatswarmError(
            "simulate needs a Setup, or plant, controller, x0, reference, t1= and dt="
        )
    if isinstance(record, bool):
        rec = Record(series=True) if record else Record(states=False, comm=False)
    elif record is None or isinstance(record, Record):
        rec = record or Record()
    else:
        raise FlatswarmError(f"record must be a Record, True or False, got {type(record).__name__}")
    if not isinstance(plant, Network):
        raise ShapeError("plant must be a flatswarm Network")
    if not isinstance(controller, AbstractController):
        raise ShapeError("controller must be an AbstractController (e.g. FlatnessController)")
    steps = step_count(t1, dt)
    N, r, m = plant.state_shape
    X0 = jnp.asarray(x0, dtype=jnp.float64)
    if X0.shape != (N, r, m):
        raise ShapeError(f"x0 must have shape (N, r, m) = {(N, r, m)}, got {tuple(X0.shape)}")
    if not np.all(np.isfinite(np.asarray(X0))):
        raise NonFiniteError("x0 has non-finite values")
    rec = rec.resolve(steps, N, r, m, len(channels or {}))
    if rec.series and steps * rec.bytes_per_step(N, r, m, len(channels or {})) > MAX_RECORD_BYTES:
        size = steps * rec.bytes_per_step(N, r, m, len(channels or {})) / 2**30
        raise FlatswarmError(
            f"recording {steps} steps of {N} agents needs about {size:.1f} GiB (limit "
            f"{MAX_RECORD_BYTES / 2**30:.0f} GiB); record less (record=False keeps the "
            "reductions only) or run fewer steps"
        )
    shape = controller.state_shape
    if shape is not None and tuple(shape) != plant.state_shape:
        raise ShapeError(
            f"the controller's model has state shape (N, r, m) = {tuple(shape)}, but the "
            f"plant has {plant.state_shape}"
        )
    _controller_lists(controller)
    check_reference(reference, N, r, m)
    q = controller.truth_orders
    if q > r:
        raise FlatswarmError(f"the measurement needs {q} flat derivatives, but r = {r}")
    track = tracked_axes(tracked, m)

    devices = jax.devices()
    use = (len(devices) > 1 and N % len(devices) == 0) if shard is None else bool(shard)
    if use and N % len(devices):
        raise FlatswarmError(
            f"shard=True needs the number of agents ({N}) to be a multiple of the number of "
            f"devices ({len(devices)})"
        )
    if use:
        mesh = jax.sharding.Mesh(np.array(devices), ("agents",))
        X0 = jax.device_put(
            X0, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("agents"))
        )
    loop = _compose(plant, controller, reference, dt, q, rec, dict(channels or {}), track)
    t_start = time.perf_counter()
    t0 = time.perf_counter()
    init = jax.jit(loop.init).lower(X0).compile()
    compile_s = time.perf_counter() - t0
    carry = init(X0)
    chunk = steps if progress is None else max(1, math.ceil(steps / 20))
    parts: list[dict[str, np.ndarray]] = []
    done = 0
    while done < steps:
        n = min(chunk, steps - done)
        ks = jnp.arange(done, done + n)
        exe = loop.cache.get(n)
        if exe is None:  # at most two lengths: the chunk and the remainder
            t0 = time.perf_counter()
            exe = loop.run.lower(carry, ks).compile()
            loop.cache[n] = exe
            compile_s += time.perf_counter() - t0
        carry, out = exe(carry, ks)
        parts.append({k: np.asarray(v) for k, v in out.items()})
        done += n
        if progress is not None:
            progress(done, steps)
    jax.block_until_ready(carry)
    run_s = time.perf_counter() - t_start - compile_s
    series = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    series.update({k: np.asarray(v) for k, v in loop.reductions(carry).items()})
    res = finish(plant, controller, reference, series, dt, list(channels or {}), tracked=track)
    return replace(res, timing={"compile_s": compile_s, "run_s": run_s})


def rollout(
    plant: Network,
    controller: AbstractController,
    x0: JointState,
    reference: Reference,
    *,
    steps: int,
    dt: float,
    record: Record | None = None,
    channels: Mapping[str, Channel] | None = None,
    tracked: Sequence[int] | None = None,
) -> dict[str, Array]:
    """The closed loop as a pure, traceable function: the recorded series (K, ...) by name.

    What :func:`simulate` runs, without its checks and chunking; vmap or jit it to run many
    controllers at once (e.g. a sweep over a model parameter), then call :func:`finish`.
    """
    rec = (record or Record()).resolve(
        steps, *plant.state_shape, len(channels or {})
    )  # fmt: skip
    loop = _compose(
        plant, controller, reference, dt, controller.truth_orders, rec, dict(channels or {}),
        tracked_axes(tracked, plant.state_shape[2]),
    )  # fmt: skip
    carry, series = jax.lax.scan(loop.body, loop.init(jnp.asarray(x0)), jnp.arange(steps))
    return {**series, **loop.reductions(carry)}


def finish(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    series: Mapping[str, np.ndarray],
    dt: float,
    channel_names: list[str],
    *,
    comm: bool = True,
    tracked: Sequence[int] | None = None,
) -> SimulationResult:
    """Check a run (raising at the first invalid step, or on a neighbour overflow) and build
    its result from the series and reductions of :func:`rollout`."""
    series = {k: np.asarray(v) for k, v in series.items()}
    steps = int(series["messages"].shape[0])
    N = plant.n
    ts = dt * np.arange(1, steps + 1)
    # A list that dropped a neighbour invalidates what follows it, and a run that diverged
    # overflows its lists: report whichever came first.
    fail = np.asarray(series["acc:fail"])
    lists_at = int(fail[CHECKS.index("lists"), 0])
    others_at = int(np.delete(fail[:, 0], CHECKS.index("lists")).min())
    if lists_at <= others_at:
        _check_capacity(plant, controller, series, dt)
    _check_run(plant, controller, series, ts)
    has = "y" in series
    refs = None
    if has:
        refs = np.asarray(jax.jit(jax.vmap(lambda t: reference(t)[0][:, 0]))(jnp.asarray(ts)))
    chans = {name: series[f"ch:{name}"] for name in channel_names if f"ch:{name}" in series}
    comm_steps = series.get("comm") if comm else None
    counted = int(series["acc:comm_max"]) >= 0
    if not counted:
        comm_steps = None
    return SimulationResult(
        t=ts,
        outputs=series["y"] if has else None,
        references=refs,
        inputs=series["U"] if has else None,
        states=series.get("X"),
        comm=comm_steps,
        channels=chans,
        dt=dt,
        error_sum=series["acc:err_sum"],
        error_max=float(series["acc:err_max"]),
        comm_mean=series["acc:comm_sum"] / steps if counted else None,
        comm_max=int(series["acc:comm_max"]) if counted else None,
        messages=series["messages"] if counted else None,
        comm_truncated=bool(series["acc:comm_over"]),
        message_bytes=int(controller.message_bytes),
        channel_range={
            name: (float(series[f"acc:min:{name}"]), float(series[f"acc:max:{name}"]))
            for name in channel_names
        },
        neighbours=_neighbour_meta(plant, controller, series),
        n=N,
        diagnostics={k[5:]: series[k] for k in series if k.startswith("diag:")},
        tracked=tracked_axes(tracked, plant.state_shape[2]),
    )


PlantStep = Callable[..., JointState]


def plant_step(plant: Network, dt: float, stages: bool = False) -> PlantStep:
    """The plant's step, shared by :func:`simulate` and the runtime's world:
    ``step(X, U, nb=None, alive=None) -> X`` after one period dt under U held (RK4).

    ``nb``: the plant's neighbour list for this step (else the coupling sums over all pairs, or
    searches its own list at every stage). ``alive`` (N,) bool: the others are removed (their
    coupling vanishes and their state is frozen), as when a vehicle dies in flight.
    ``stages=True``: ``(X, points)``, with the step's intermediate points (:func:`rk4_stages`).
    """
    integrate: Callable[..., Any] = rk4_stages if stages else rk4_step
    _, _, field_p = plant.maps()
    P, cpl = plant.params, plant.coupling
    fbar = jax.vmap(plant.subsystem.vector_field, in_axes=(0, 0, None if P is None else 0))

    def step(
        X: JointState, U: JointInput, nb: Neighbours | None = None, alive: Array | None = None
    ) -> Any:
        if alive is not None:
            assert not stages
            Xn = rk4_step(lambda Y, W: field_p(Y, W, P, alive, nb), X, U, dt)
            return jnp.where(alive[:, None, None], Xn, X)

        def field(Y: Array, W: Array) -> Array:
            if nb is None or cpl is None:
                return field_p(Y, W, P, None, nb)
            # Not under jet: the coupling may be summed block by block (cache-sized).
            return fbar(Y, W, P) + cpl.blocked_delta(Y, nb, P)

        return integrate(field, X, U, dt)

    return step


def plant_checks(plant: Network) -> Callable[..., tuple[Array, Array, Array]]:
    """``checks(X, U, nb=None) -> (finite, domain, region)``, each (N,) bool, after a step:
    the state and input finite, inside the coupling's domain, inside the subsystem's region.
    Domain and region are reported True where the state is not finite (that check names it),
    but evaluated where only the input is (a controller's NaN input from outside its region)."""
    P, cpl, sub = plant.params, plant.coupling, plant.subsystem
    region = jax.vmap(sub.in_region, in_axes=(0, 0, None if P is None else 0))

    def checks(X: JointState, U: JointInput, nb: Neighbours | None = None) -> Any:
        xok = jnp.all(jnp.isfinite(X), axis=(1, 2))
        ok = xok & jnp.all(jnp.isfinite(U), axis=1)
        dom = cpl.in_domain(X, P, nb) if cpl is not None and cpl.has_domain else ok | True
        return ok, dom | ~xok, region(X, U, P) | ~xok

    return checks


@dataclass
class _Loop:
    init: Callable[[Array], Any]
    body: Callable[[Any, Array], tuple[Any, dict[str, Array]]]
    run: Any
    cache: dict[int, Any]
    reductions: Callable[[Any], dict[str, Array]]


def _controller_lists(controller: AbstractController) -> dict[str, CellList]:
    """The controller's :meth:`~flatswarm.control.AbstractController.neighbour_lists`, checked:
    names that are not the plant's ("plant"), each a CellList."""
    lists = controller.neighbour_lists()
    if not isinstance(lists, Mapping):
        raise FlatswarmError(
            f"{type(controller).__name__}.neighbour_lists() must return a dict of CellLists by "
            f"name, got {type(lists).__name__}"
        )
    for name, cells in lists.items():
        if not isinstance(name, str) or not name or name == "plant" or ":" in name:
            raise FlatswarmError(
                f"{type(controller).__name__}.neighbour_lists(): list names must be non-empty "
                f"strings without ':', other than 'plant' (the plant's list), got {name!r}"
            )
        if not isinstance(cells, CellList):
            raise FlatswarmError(
                f"{type(controller).__name__}.neighbour_lists()[{name!r}] must be a CellList, "
                f"got {type(cells).__name__}"
            )
    return dict(lists)


def _compose(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    dt: float,
    q: int,
    rec: Record,
    channels: dict[str, Channel],
    tracked: tuple[int, ...] | None = None,
) -> _Loop:
    """The loop, composed once from the options: no branch on them runs inside the scan."""
    P = plant.params
    sensors = build_flat_outputs(plant.subsystem, plant.coupling, q) if q else None
    cpl = plant.coupling
    cells = None if cpl is None else cpl.neighbours
    step_plant = plant_step(plant, dt, stages=True)
    check_plant = plant_checks(plant)
    region = jax.vmap(plant.subsystem.in_region, in_axes=(0, 0, None if P is None else 0))
    N = plant.n
    series = bool(rec.series)
    if cells is not None and cells.skin <= 0:
        raise FlatswarmError(
            f"{cpl.name if cpl else 'plant'}: a plant's neighbour list needs skin > 0, since the "
            "vehicles move during each step (CellList(skin=...))"
        )

    def boxed(Y: Array) -> Array:
        return Y if cells is None else cells.project(Y)

    def observe(X: Array, nb: Neighbours | None) -> Observation:
        return Observation(X, None if sensors is None else sensors(X, P, nb))

    def init(X0: Array) -> Any:
        pc = None if cells is None else cache_init(cells, X0[:, 0])
        nb = None if pc is None else pc.nb
        acc: dict[str, Array] = {
            "err_sum": jnp.zeros(N),
            "err_max": jnp.asarray(0.0),
            "comm_sum": jnp.zeros(N),
            "comm_max": jnp.asarray(0, jnp.int32),  # −1 once a step was not counted
            "fail": jnp.full((len(CHECKS), 2), _NEVER, jnp.int32),
            "move": jnp.asarray(0.0),
            "comm_over": jnp.asarray(False),
        }
        for name in channels:
            acc[f"min:{name}"] = jnp.asarray(jnp.inf)
            acc[f"max:{name}"] = jnp.asarray(-jnp.inf)
        return (X0, controller.init(observe(X0, nb), dt), pc, acc)

    def first(fail: Array, row: int, k: Array, bad: Array) -> Array:
        hit = jnp.any(bad) & (fail[row, 0] == _NEVER)
        new = jnp.stack([k, jnp.argmax(bad)]).astype(jnp.int32)
        return fail.at[row].set(jnp.where(hit, new, fail[row]))

    def body(carry: Any, k: Array) -> tuple[Any, dict[str, Array]]:
        X, c, pc, acc = carry
        if pc is not None:
            assert cells is not None
            # Valid through this step if nobody ends it beyond skin/2: leave room for twice the
            # last step's move (checked after the step by mark_stale).
            pc = cache_update(cells, pc, X[:, 0], cells.skin / 2 - 2.0 * acc["move"])
        nb = None if pc is None else pc.nb
        obs = observe(X, nb)
        U, c, info = controller.step(c, k * dt, obs, reference(k * dt))

        Xn, Ys = step_plant(X, U, nb)
        if pc is not None:
            assert cells is not None
            pc = mark_stale(cells, pc, Xn[:, 0])
        y_ref = reference((k + 1) * dt)[0][:, 0]
        gap = Xn[:, 0] - y_ref
        err = jnp.linalg.norm(gap if tracked is None else gap[:, jnp.asarray(tracked)], axis=-1)
        comm = info.get("comm", jnp.zeros(N, jnp.int32))
        ok, dom, reg = check_plant(Xn, U, nb)
        # The state and input applied (x0 at k = 0), and the step's RK4 points: a region left
        # within the step is named, not just the NaN that follows it.
        _, dom0, reg0 = check_plant(X, U, nb)
        fin = jnp.all(jnp.isfinite(Ys), axis=(2, 3))
        reg_s = jnp.all(jax.vmap(lambda Y: region(Y, U, P))(Ys) | ~fin, axis=0)
        dom, reg = dom & dom0, reg & reg0 & reg_s
        valid = info.get("valid", ok | True)
        fail = acc["fail"]
        fail = first(fail, CHECKS.index("x0_region"), k, ~reg0 & (k == 0))
        fail = first(fail, CHECKS.index("x0_domain"), k, ~dom0 & (k == 0))
        fail = first(fail, CHECKS.index("region"), k, ~reg)
        fail = first(fail, CHECKS.index("domain"), k, ~dom)
        fail = first(fail, CHECKS.index("finite"), k, ~ok)
        fail = first(fail, CHECKS.index("order"), k, ~valid)
        lists = jnp.asarray(False)
        if pc is not None:
            assert cells is not None
            lists = lists | cells.overflow(pc.nb) | (pc.worst[3] > 0)
        lists = lists | jnp.asarray(info.get("lists_overflow", False), bool)
        fail = first(fail, CHECKS.index("lists"), k, lists[None])
        new_acc = {
            "err_sum": acc["err_sum"] + jnp.where(ok, err, 0.0),
            "err_max": jnp.maximum(acc["err_max"], jnp.max(jnp.where(ok, err, 0.0))),
            "comm_sum": acc["comm_sum"] + comm,
            "comm_max": jnp.where(
                jnp.any(comm < 0), -1, jnp.maximum(acc["comm_max"], jnp.max(comm))
            ).astype(jnp.int32),
            "fail": fail,
            "move": jnp.max(jnp.linalg.norm(boxed(Xn[:, 0]) - boxed(X[:, 0]), axis=-1)),
            "comm_over": acc["comm_over"] | info.get("comm_over", jnp.asarray(False)),
        }
        out: dict[str, Array] = {"messages": jnp.sum(comm)}
        # A controller's own per-step scalars (e.g. an NMPC's solve time), always kept: (K,).
        diag: dict[str, Array] = info.get("diag", {})  # type: ignore[assignment]
        for name, v in diag.items():
            out[f"diag:{name}"] = jnp.asarray(v)
        for name, ch in channels.items():
            v = ch(Xn, U)
            new_acc[f"min:{name}"] = jnp.minimum(acc[f"min:{name}"], jnp.min(v))
            new_acc[f"max:{name}"] = jnp.maximum(acc[f"max:{name}"], jnp.max(v))
            if series:
                out[f"ch:{name}"] = v
        if series:
            out["y"] = Xn[:, 0]
            out["U"] = U
            if rec.states:
                out["X"] = Xn
            if rec.comm:
                out["comm"] = comm
        return (Xn, c, pc, new_acc), out

    def reductions(carry: Any) -> dict[str, Array]:
        _, c, pc, acc = carry
        red = {f"acc:{k}": v for k, v in acc.items()}
        if pc is not None:
            red["nb:plant"] = pc.stats
        for name, stats in controller.list_stats(c).items():
            red[f"nb:{name}"] = jnp.asarray(stats, jnp.int32)
        return red

    run = jax.jit(lambda carry, ks: jax.lax.scan(body, carry, ks))
    return _Loop(init=init, body=body, run=run, cache={}, reductions=reductions)


def _lists(plant: Network, controller: AbstractController) -> list[tuple[str, str, CellList]]:
    """(series key, name in messages, CellList) of every neighbour list in the loop: the plant's
    and the controller's (:meth:`~flatswarm.control.AbstractController.neighbour_lists`)."""
    out = []
    if plant.coupling is not None and plant.coupling.neighbours is not None:
        out.append(("nb:plant", plant.coupling.name, plant.coupling.neighbours))
    own = _controller_lists(controller)
    model = controller.model_name
    for name, cells in own.items():
        if model is None:
            label = f"controller list '{name}'"
        elif len(own) == 1:
            label = f"controller model {model}"
        else:
            label = f"controller model {model}, list '{name}'"
        out.append((f"nb:{name}", label, cells))
    return out


def _neighbour_meta(
    plant: Network, controller: AbstractController, series: Mapping[str, np.ndarray]
) -> dict[str, Any]:
    meta = {}
    for key, name, cells in _lists(plant, controller):
        if key not in series:  # a controller list without statistics (list_stats)
            continue
        w = series[key]
        meta[key.split(":")[1]] = {
            "coupling": name,
            "capacity": cells.capacity,
            "cell_capacity": cells.cell_capacity,
            "skin": cells.skin,
            "edge_capacity": cells.edge_capacity,
            "most_neighbours": int(w[0]),
            "fullest_cell": int(w[1]),
            "most_edges": int(w[2]),
            "builds": int(w[4]),
        }
    return meta


def _check_capacity(
    plant: Network, controller: AbstractController, series: Mapping[str, np.ndarray], dt: float
) -> None:
    """Raise :class:`CapacityError` if any neighbour list dropped a candidate during the run."""
    needed: dict[str, tuple[int, int, int, bool]] = {}
    words = []
    for key, name, cells in _lists(plant, controller):
        if key not in series:
            continue
        w = np.asarray(series[key])
        most, cell, total, stale = int(w[0]), int(w[1]), int(w[2]), bool(w[3])
        E = cells.edge_capacity
        if most > cells.capacity or cell > cells.cell_capacity or stale or (E and total > E):
            needed[key.split(":")[1]] = (most, cell, total, stale)
            what = []
            if most > cells.capacity:
                what.append(f"capacity {most} (had {cells.capacity})")
            if cell > cells.cell_capacity:
                what.append(f"cell_capacity {cell} (had {cells.cell_capacity})")
            if E is not None and total > E:
                what.append(f"edge_capacity {total} (had {E})")
            if stale:
                what.append(f"a skin larger than {cells.skin:g} (a list was used beyond it)")
            words.append(f"{name} needed {' and '.join(what)}")
    if needed:
        raise CapacityError(
            "neighbour list overflow, the run is invalid (a dropped neighbour is a wrong "
            f"controller): {'; '.join(words)}",
            needed,
        )
    k = int(np.asarray(series["acc:fail"])[CHECKS.index("lists"), 0])
    if k != _NEVER:  # reported in info["lists_overflow"], with no statistics that name it
        own = ", ".join(f"'{n}'" for n in _controller_lists(controller)) or "none declared"
        raise CapacityError(
            "neighbour list overflow, the run is invalid (a dropped neighbour is a wrong "
            f"controller): {type(controller).__name__} reported one at t={(k + 1) * dt:.2f} s "
            f"(info['lists_overflow']; its lists: {own}), without statistics (list_stats) "
            "that name the capacity needed",
            {},
        )


def _check_run(
    plant: Network, controller: AbstractController, series: dict[str, np.ndarray], ts: np.ndarray
) -> None:
    """Raise at the first step that failed a check, in time order.

    Leaving the coupling's domain (e.g. vehicles meeting in altitude under downwash) usually
    causes the divergence that follows, so at the same step it is named first.
    """
    fail = np.asarray(series["acc:fail"])[: CHECKS.index("lists")]
    ks = fail[:, 0]
    if (ks == _NEVER).all():
        return
    row = int(np.lexsort((np.arange(len(ks)), ks))[0])
    k, i = int(fail[row, 0]), int(fail[row, 1])
    name = CHECKS[row]
    sub, cpl = plant.subsystem, plant.coupling
    if name == "x0_region":
        raise SingularityError(
            f"x0: {sub.name} i={i} starts outside its region (with its first input): "
            f"{sub.region_help or 'region is False there'}"
        )
    if name == "x0_domain":
        assert cpl is not None
        raise SingularityError(
            f"x0: {sub.name} i={i} starts outside the domain of {cpl.name}: "
            f"{cpl.domain_help or 'domain(X) is False there'}"
        )
    if name == "domain":
        assert cpl is not None
        raise SingularityError(
            f"{sub.name} i={i} left the domain of {cpl.name} at t={ts[k]:.2f} s: "
            f"{cpl.domain_help or 'domain(X) is False there'}"
        )
    if name == "finite":
        raise NonFiniteError(
            f"simulation diverged: {sub.name} i={i} is non-finite at t={ts[k]:.2f} s"
        )
    if name == "region":
        raise SingularityError(
            f"{sub.name} i={i} left its region at t={ts[k]:.2f} s: "
            f"{sub.region_help or 'region is False there'}"
        )
    model = controller.model_name
    raise SingularityError(
        f"the controller's model{'' if model is None else ' ' + model} lost its acyclic order at "
        f"t={k * (ts[0]):.2f} s: {sub.name} i={i} is acted on by a vehicle that comes later in "
        "the index order (a lower-triangular model needs every interacting pair in index "
        "order; use a model that needs no order, e.g. the approximate one)"
    )
