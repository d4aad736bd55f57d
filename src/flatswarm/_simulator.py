"""Closed-loop simulation of any network under any controller: RK4 with zero-order hold.

``simulate`` composes the loop once (plant field, sensors, controller, recorder), jits it and scans
it over time; nothing branches on options inside the loop. A long run is scanned in chunks so that
progress can be reported between them; the chunks give the same numbers as one scan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import FlatswarmError, NonFiniteError, ShapeError, SingularityError
from ._flatmap import build_flat_outputs
from ._network import Network
from ._result import SimulationResult
from ._types import Array, JointInput, JointState
from .control import AbstractController, Observation, ReferenceValue

Field = Callable[[JointState, JointInput], JointState]
#: reference(t) -> (Z_ref (N, r, m), V_ref (N, m)), a pure jax function of the time t [s].
Reference = Callable[[Array], ReferenceValue]
#: A named channel: channel(X (N, r, m), U (N, m)) -> (N,) recorded after each step.
Channel = Callable[[JointState, JointInput], Array]
#: Largest number of steps one run may take (a guard against a duration or dt typed wrong).
MAX_STEPS = 10_000_000
#: Largest recorded series, in bytes, before simulate refuses the run.
MAX_RECORD_BYTES = 8 * 2**30


@dataclass(frozen=True)
class Record:
    """What :func:`simulate` keeps at every step.

    Attributes:
        states: the full state X (K, N, r, m); the outputs y, inputs and references always are.
        comm: each agent's communication-set size (from the controller's graph).
    """

    states: bool = True
    comm: bool = True


def rk4_step(field: Field, X: JointState, U: JointInput, dt: float) -> JointState:
    """One classical Runge–Kutta step with U held constant."""
    k1 = field(X, U)
    k2 = field(X + 0.5 * dt * k1, U)
    k3 = field(X + 0.5 * dt * k2, U)
    k4 = field(X + dt * k3, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def step_count(t1: float, dt: float) -> int:
    """t1/dt as an integer, or a :class:`FlatswarmError` naming the fields."""
    for name, v in (("t1", t1), ("dt", dt)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise FlatswarmError(f"{name} must be a positive finite number, got {v!r}")
    steps = round(t1 / dt)
    if steps < 1 or abs(steps * dt - t1) > 1e-9 * t1:
        raise FlatswarmError(
            f"dt = {dt:g} s must divide t1 = {t1:g} s into a whole number of steps "
            f"(t1/dt = {t1 / dt:.6g}); e_pos averages over t1"
        )
    if steps > MAX_STEPS:
        raise FlatswarmError(f"t1/dt = {steps} steps exceeds the limit of {MAX_STEPS}")
    return steps


def simulate(
    plant: Network,
    controller: AbstractController,
    x0: JointState,
    reference: Reference,
    *,
    t1: float,
    dt: float,
    record: Record | bool | None = None,
    channels: Mapping[str, Channel] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Run ``controller`` on ``plant`` from x0 for t1 seconds at control period dt.

    Args:
        plant: the true network (its coupling and per-subsystem parameters).
        controller: any :class:`~flatswarm.control.AbstractController`.
        x0: initial state (N, r, m).
        reference: ``reference(t) -> (Z_ref (N, r, m), V_ref (N, m))``, pure jax.
        t1: duration [s]; dt: RK4 step and control period [s] (dt must divide t1).
        record: what to keep: a :class:`Record` (default ``Record()``), or True / False for
            everything / only the outputs, inputs and references.
        channels: named per-agent signals ``fn(X, U) -> (N,)`` recorded after each step (e.g.
            thrust, downwash); the system that defines them names them.
        progress: ``progress(done, total)`` called between chunks of the compiled loop.

    Returns:
        A :class:`SimulationResult` with samples at t = dt, 2 dt, …, t1.

    Raises:
        FlatswarmError: bad arguments (shapes, a dt that does not divide t1, too many steps).
        SingularityError: the run left the plant's domain or region (named: agent and time).
        NonFiniteError: the run diverged (named: agent and time).
    """
    if isinstance(record, bool):
        rec = Record() if record else Record(states=False, comm=False)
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
    per_step = 8 * N * m * 3 + (8 * N * r * m if rec.states else 0) + (N * N if rec.comm else 0)
    per_step += 8 * N * len(channels or {})
    if steps * per_step > MAX_RECORD_BYTES:
        raise FlatswarmError(
            f"recording {steps} steps of {N} agents needs about {steps * per_step / 2**30:.1f} "
            f"GiB (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB); record less (Record(states=False, "
            "comm=False)) or run fewer steps"
        )
    model = getattr(controller, "model", None)
    if isinstance(model, Network) and model.state_shape != plant.state_shape:
        raise ShapeError(
            f"the controller's model has state shape (N, r, m) = {model.state_shape}, but the "
            f"plant has {plant.state_shape}"
        )
    try:
        ref_shapes = jax.eval_shape(reference, jnp.asarray(0.0))
    except jax.errors.TracerArrayConversionError:
        raise ShapeError(
            "reference(t) must be a pure jax function of t (it converted a traced value to "
            "numpy; use jax.numpy)"
        ) from None
    got = jax.tree_util.tree_map(lambda a: tuple(a.shape), ref_shapes)
    if (
        not isinstance(ref_shapes, (tuple, list))
        or len(ref_shapes) != 2
        or ref_shapes[0].shape != (N, r, m)
        or ref_shapes[1].shape != (N, m)
    ):
        raise ShapeError(
            f"reference(t) must return (Z_ref (N, r, m), V_ref (N, m)) = ({(N, r, m)}, {(N, m)}),"
            f" got {got}"
        )
    q = controller.truth_orders
    if q > r:
        raise FlatswarmError(f"the measurement needs {q} flat derivatives, but r = {r}")

    loop = _compose(plant, controller, reference, dt, q, rec, dict(channels or {}))
    carry = loop.init(X0)
    t_start = time.perf_counter()
    chunk = steps if progress is None else max(1, math.ceil(steps / 20))
    parts: list[dict[str, np.ndarray]] = []
    compile_s = 0.0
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
    run_s = time.perf_counter() - t_start - compile_s
    series = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    res = finish(plant, controller, reference, series, dt, list(channels or {}), comm=rec.comm)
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
) -> dict[str, Array]:
    """The closed loop as a pure, traceable function: the recorded series (K, ...) by name.

    What :func:`simulate` runs, without its checks and chunking; vmap or jit it to run many
    controllers at once (e.g. a sweep over a model parameter), then call :func:`finish`.
    """
    loop = _compose(
        plant, controller, reference, dt, controller.truth_orders, record or Record(),
        dict(channels or {}),
    )  # fmt: skip
    _, series = jax.lax.scan(loop.body, loop.init(jnp.asarray(x0)), jnp.arange(steps))
    return dict(series)


def finish(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    series: Mapping[str, np.ndarray],
    dt: float,
    channel_names: list[str],
    *,
    comm: bool = True,
) -> SimulationResult:
    """Check a recorded run (raising at the first invalid step) and build its result."""
    series = {k: np.asarray(v) for k, v in series.items()}
    steps, N = series["y"].shape[:2]
    ts = dt * np.arange(1, steps + 1)
    refs = np.asarray(jax.jit(jax.vmap(lambda t: reference(t)[0][:, 0]))(jnp.asarray(ts)))
    _check_run(plant, series, ts)
    sizes = None
    if comm:
        g = series.get("graph")
        sizes = controller.comm_sizes(g) if g is not None else np.zeros((steps, N), np.int64)
    return SimulationResult(
        t=ts,
        outputs=series["y"],
        references=refs,
        inputs=series["U"],
        states=series.get("X"),
        comm=sizes,
        channels={name: series[f"ch:{name}"] for name in channel_names},
        dt=dt,
    )


@dataclass
class _Loop:
    init: Callable[[Array], Any]
    body: Callable[[Any, Array], tuple[Any, dict[str, Array]]]
    run: Any
    cache: dict[int, Any]


def _compose(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    dt: float,
    q: int,
    rec: Record,
    channels: dict[str, Channel],
) -> _Loop:
    """The loop, composed once from the options: no branch on them runs inside the scan."""
    _, _, field_p = plant.maps()
    P = plant.params
    sensors = build_flat_outputs(plant.subsystem, plant.coupling, q) if q else None
    domain = plant.coupling.in_domain if plant.coupling is not None else None
    sub = plant.subsystem
    region = jax.vmap(sub.in_region, in_axes=(0, 0, None if P is None else 0))

    def field(X: Array, U: Array) -> Array:
        return field_p(X, U, P, None)

    def observe(X: Array) -> Observation:
        return Observation(X, None if sensors is None else sensors(X, P))

    def init(X0: Array) -> Any:
        return (X0, controller.init(observe(X0), dt))

    def body(carry: Any, k: Array) -> tuple[Any, dict[str, Array]]:
        X, c = carry
        obs = observe(X)
        U, c, _ = controller.step(c, k * dt, obs, reference(k * dt))
        Xn = rk4_step(field, X, U, dt)
        out: dict[str, Array] = {"y": Xn[:, 0], "U": U}
        if rec.states:
            out["X"] = Xn
        if rec.comm:
            G = controller.communication_graph(obs)
            if G is not None:
                out["graph"] = G
        for name, ch in channels.items():
            out[f"ch:{name}"] = ch(Xn, U)
        ok = jnp.all(jnp.isfinite(Xn), axis=(1, 2)) & jnp.all(jnp.isfinite(U), axis=1)
        out["finite"] = ok
        out["domain"] = domain(Xn, P) if domain is not None else jnp.ones(Xn.shape[0], bool)
        out["region"] = region(Xn, U, P)
        return (Xn, c), out

    run = jax.jit(lambda carry, ks: jax.lax.scan(body, carry, ks))
    return _Loop(init=init, body=body, run=run, cache={})


def _check_run(plant: Network, series: dict[str, np.ndarray], ts: np.ndarray) -> None:
    """Raise at the first step that left the plant's valid region, in time order.

    Leaving the coupling's domain (e.g. vehicles meeting in altitude under downwash) usually
    causes the divergence that follows, so at the same step it is named first.
    """
    finite, domain, region = series["finite"], series["domain"], series["region"]
    K = finite.shape[0]
    first = {
        name: (int(np.argmax(bad.any(axis=1))) if bad.any() else K)
        for name, bad in (
            ("domain", ~domain & finite),
            ("finite", ~finite),
            ("region", ~region & finite),
        )
    }
    name = min(first, key=lambda n: (first[n], ("domain", "finite", "region").index(n)))
    k = first[name]
    if k == K:
        return
    sub, cpl = plant.subsystem, plant.coupling
    if name == "domain":
        i = int(np.flatnonzero(~domain[k])[0])
        assert cpl is not None
        raise SingularityError(
            f"{sub.name} i={i} left the domain of {cpl.name} at t={ts[k]:.2f} s: "
            f"{cpl.domain_help or 'domain(X) is False there'}"
        )
    if name == "finite":
        i = int(np.flatnonzero(~finite[k])[0])
        raise NonFiniteError(
            f"simulation diverged: {sub.name} i={i} is non-finite at t={ts[k]:.2f} s"
        )
    i = int(np.flatnonzero(~region[k])[0])
    raise SingularityError(
        f"{sub.name} i={i} left its region at t={ts[k]:.2f} s: "
        f"{sub.region_help or 'region is False there'}"
    )
