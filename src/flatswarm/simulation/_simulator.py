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

from .._errors import FlatswarmError, NonFiniteError, ShapeError
from .._types import Array, JointState
from ..control import AbstractController, Observation
from ..model._flatmap import build_flat_outputs
from ..model._network import Network
from ..neighbours._cells import (
    Neighbours,
    cache_init,
    cache_update,
    mark_stale,
)
from ._finish import _NEVER, CHECKS, _controller_lists, finish
from ._plant import held_remainder, held_shape, plant_checks, plant_step
from ._processes import agent_devices, place, to_host
from ._record import MAX_RECORD_BYTES, Record
from ._result import SimulationResult
from ._setup import (
    Channel,
    Reference,
    Setup,
    check_reference,
    step_count,
    tracked_axes,
)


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
        t1: duration [s]; dt: RK4 step and control period [s] (dt must divide t1). A plant
            summed on neighbour lists evaluates its coupling at two RK4 stages of four
            (``_plant.rk4_split``: second order in the coupling, at half its cost).
        record: what to keep: a :class:`Record` (default ``Record()``: series when small), True
            (every series, whatever its size) or False (no states or comm series);
            ``Record(series=False)`` keeps the reductions only.
        channels: named per-agent signals ``fn(X, U) -> (N,)`` (e.g. thrust, downwash); their
            series are kept with the others, and their minimum and maximum always.
        progress: ``progress(done, total)`` called between chunks of the compiled loop.
        shard: split the agent axis over the devices (a 1-D ``jax.sharding`` mesh; every
            process's after ``jax.distributed``, see ``_processes.py``); None (default): when
            there is more than one device and it divides N (across processes: always). XLA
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

    devices = agent_devices()  # every process's (jax.distributed), each owning a slab
    split = N % len(devices) == 0 or jax.process_count() > 1  # across processes: must split
    use = (len(devices) > 1 and split) if shard is None else bool(shard)
    if use and N % len(devices):
        raise FlatswarmError(
            f"shard=True needs the number of agents ({N}) to be a multiple of the number of "
            f"devices ({len(devices)})"
        )
    if use:
        mesh = jax.sharding.Mesh(np.array(devices), ("agents",))
        X0 = place(X0, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("agents")))
    # Sharded, the plant sums its rows in one pass: a loop over row blocks is not split
    # over the devices, and its gathers cost a collective per block.
    loop = _compose(
        plant, controller, reference, dt, q, rec, dict(channels or {}), track, blocked=not use
    )  # fmt: skip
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
        ks = np.arange(done, done + n)  # a host value: the same in every process
        exe = loop.cache.get(n)
        if exe is None:  # at most two lengths: the chunk and the remainder
            t0 = time.perf_counter()
            exe = loop.run.lower(carry, ks).compile()
            loop.cache[n] = exe
            compile_s += time.perf_counter() - t0
        if use:  # a sharded carry may come back laid out otherwise than the chunk compiled for
            carry = jax.device_put(carry, exe.input_shardings[0][0])
        carry, out = exe(carry, ks)
        parts.append({k: to_host(v) for k, v in out.items()})
        done += n
        if progress is not None:
            progress(done, steps)
    jax.block_until_ready(carry)
    run_s = time.perf_counter() - t_start - compile_s
    series = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    series.update({k: to_host(v) for k, v in loop.reductions(carry).items()})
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


@dataclass
class _Loop:
    init: Callable[[Array], Any]
    body: Callable[[Any, Array], tuple[Any, dict[str, Array]]]
    run: Any
    cache: dict[int, Any]
    reductions: Callable[[Any], dict[str, Array]]


def _compose(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    dt: float,
    q: int,
    rec: Record,
    channels: dict[str, Channel],
    tracked: tuple[int, ...] | None = None,
    blocked: bool = True,
) -> _Loop:
    """The loop, composed once from the options: no branch on them runs inside the scan."""
    P = plant.params
    sensors = build_flat_outputs(plant.subsystem, plant.coupling, q) if q else None
    cpl = plant.coupling
    cells = None if cpl is None else cpl.neighbours
    region = jax.vmap(plant.subsystem.in_region, in_axes=(0, 0, None if P is None else 0))

    def probe(Y: Array, U: Array) -> Array:  # in the region, or not finite (named as such)
        return region(Y, U, P) | ~jnp.all(jnp.isfinite(Y), axis=(1, 2))

    step_plant = plant_step(plant, dt, probe, blocked=blocked)
    hold = held_remainder(plant)
    check_plant = plant_checks(plant)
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
        if hold is not None:  # the remainder's last two evaluations (step 0 makes both)
            acc["held"] = jnp.zeros(held_shape(plant, N), X0.dtype)
        for name in channels:
            acc[f"min:{name}"] = jnp.asarray(jnp.inf)
            acc[f"max:{name}"] = jnp.asarray(-jnp.inf)
        return (X0, controller.init(observe(X0, nb), dt), pc, acc)

    def first_of(fail: Array, k: Array, bads: list[Array]) -> Array:
        """Each check's first failure (step, agent), one row of CHECKS per (N,) mask in
        ``bads``, in that order: two reductions for all of them, not two per check."""
        B = jnp.stack(bads)  # (C, N)
        C = B.shape[0]
        hit = jnp.any(B, axis=1) & (fail[:C, 0] == _NEVER)
        new = jnp.stack([jnp.full(C, k), jnp.argmax(B, axis=1)], axis=1).astype(jnp.int32)
        return fail.at[:C].set(jnp.where(hit[:, None], new, fail[:C]))

    def body(carry: Any, k: Array) -> tuple[Any, dict[str, Array]]:
        X, c, pc, acc = carry
        # The named scopes label the compiled loop's kernels for a profile (bench_profile.py).
        if pc is not None:
            assert cells is not None
            # Valid through this step if nobody ends it beyond skin/2: leave room for twice the
            # last step's move (checked after the step by mark_stale).
            pc = cache_update(cells, pc, X[:, 0], cells.skin / 2 - 2.0 * acc["move"])
        nb = None if pc is None else pc.nb
        with jax.named_scope("sensors"):
            obs = observe(X, nb)
        with jax.named_scope("controller"):
            U, c, info = controller.step(c, k * dt, obs, reference(k * dt))
        with jax.named_scope("plant"):
            held, last = (None, None) if hold is None else hold(X, k, acc["held"])
            Xn, reg_s = step_plant(X, U, nb, held=held)
        if pc is not None:
            assert cells is not None
            pc = mark_stale(cells, pc, Xn[:, 0])
        y_ref = reference((k + 1) * dt)[0][:, 0]
        gap = Xn[:, 0] - y_ref
        err = jnp.linalg.norm(gap if tracked is None else gap[:, jnp.asarray(tracked)], axis=-1)
        comm = info.get("comm", jnp.zeros(N, jnp.int32))
        with jax.named_scope("checks"):
            ok, dom, reg = check_plant(Xn, U, nb)
            # The state and input applied (x0 at k = 0), and the step's RK4 points: a region
            # left within the step is named, not just the NaN that follows it. The domain needs
            # no input, and X's was checked as the last step's end: it is evaluated at x0 only.
            reg0 = region(X, U, P) | ~jnp.all(jnp.isfinite(X), axis=(1, 2))
            dom0 = jax.lax.cond(k == 0, lambda: check_plant(X, U, nb)[1], lambda: jnp.ones(N, bool))
        dom, reg = dom & dom0, reg & reg0 & reg_s
        valid = info.get("valid", ok | True)
        lists = jnp.asarray(False)
        if pc is not None:
            assert cells is not None
            lists = lists | cells.overflow(pc.nb) | (pc.worst[3] > 0)
        lists = lists | jnp.asarray(info.get("lists_overflow", False), bool)
        at0 = k == 0
        # In the order of CHECKS; a list's overflow is the network's, reported at agent 0.
        bads = [~reg0 & at0, ~dom0 & at0, ~reg, ~dom, ~ok, ~valid, jnp.broadcast_to(lists, (N,))]
        fail = first_of(acc["fail"], k, bads)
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
        if last is not None:
            new_acc["held"] = last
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
        red = {f"acc:{k}": v for k, v in acc.items() if k != "held"}
        if pc is not None:
            red["nb:plant"] = pc.stats
        for name, stats in controller.list_stats(c).items():
            red[f"nb:{name}"] = jnp.asarray(stats, jnp.int32)
        return red

    run = jax.jit(lambda carry, ks: jax.lax.scan(body, carry, ks))
    return _Loop(init=init, body=body, run=run, cache={}, reductions=reductions)
