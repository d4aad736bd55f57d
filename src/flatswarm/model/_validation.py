"""The probes a :class:`Network` runs at construction: the maps' shapes, Assumption 2, the
coupling's structure (its Jacobian pattern, inferred or checked) and that jet can trace the maps.

Kept apart from the network's composition (``_network``): these functions only read a network
and raise, naming the map, subsystem and order that fail; they return the resolved coupling.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, ShapeError, StructureError
from .._types import Array
from . import _jetcompat, _structure, _sums
from ._coupling import Coupling
from ._flatmap import build_flat_to_state, build_state_to_flat
from ._signature import params_or_empty, slice_params, trace_shape

if TYPE_CHECKING:
    from ._network import Network

#: Largest N·r·m at which the whole Jacobian of Δ is probed; above it, a sample of rows is.
FULL_PATTERN_SIZE = 1024
#: Rows of Δ differentiated when the network is larger than ``FULL_PATTERN_SIZE``.
SAMPLED_ROWS = 16
#: Number of sampled states at which the structure and the inverses are probed.
PROBE_STATES = 3


def check_parts(sub: Any, n: Any, cpl: Any) -> None:
    """A Network's parts by type, and a declared graph's edges against N (even unvalidated)."""
    from ._subsystem import PureFeedbackSystem

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ShapeError(f"n (number of subsystems) must be an integer >= 1, got {n!r}")
    if not isinstance(sub, PureFeedbackSystem):
        raise ShapeError("subsystem must be a PureFeedbackSystem")
    if cpl is not None and not isinstance(cpl, Coupling):
        raise ShapeError("coupling must be a Coupling or None")
    if cpl is not None:
        cpl.static_lists(int(n))


def validate(net: Network, P: Any) -> tuple[Coupling | None, tuple[str, ...]]:
    """Every construction-time probe in one compiled call (see :class:`Network`).

    Returns the coupling with its structure resolved, and the names of the fields inferred.
    """
    sub, cpl, n = net.subsystem, net.coupling, int(net.n)
    r, m = sub.relative_degree, sub.block_dim
    sub.check_shapes(slice_params(P, 0))
    who = np.unique(np.linspace(0, n - 1, min(n, 4)).round().astype(int))
    rows: np.ndarray | None = None
    if cpl is not None:
        check_coupling_shape(net, cpl, P)
        if n * r * m > FULL_PATTERN_SIZE:
            rng = np.random.default_rng(net.seed)
            rest = rng.choice(np.arange(1, n - 1), size=min(n - 2, SAMPLED_ROWS - 2), replace=False)
            rows = np.unique(np.concatenate([[0, n - 1], rest])).astype(int)
    sampler = None if cpl is None else cpl.sampler
    shape = net.state_shape

    def bundle(key: Array, P: Any) -> dict[str, Array]:
        k_inv, k_states = jax.random.split(key)
        xs, us = jax.vmap(lambda k: sub.sample(k, slice_params(P, 0)))(
            jax.random.split(k_inv, PROBE_STATES)
        )
        Pw = slice_params(P, jnp.asarray(who))
        per_point = jax.vmap(sub.inverse_residuals, in_axes=(0, 0, None))
        if Pw is None:
            out = {"inv": per_point(xs, us, None)[None]}
        else:
            out = {"inv": jax.vmap(per_point, in_axes=(None, None, 0))(xs, us, Pw)}
        if cpl is None:
            return out
        keys = jax.random.split(k_states, PROBE_STATES)
        if sampler is not None:
            probes = jax.vmap(
                lambda k: jnp.asarray(sampler(k, n, params_or_empty(P)), jnp.float64)
            )(keys)
        else:
            probes = jax.random.normal(k_states, (PROBE_STATES, *shape), dtype=jnp.float64)
        out["probes"] = probes
        out["delta"] = jax.vmap(lambda X: cpl.eval(X, P))(probes)
        if cpl.row is not None:
            out["rows"] = jax.vmap(
                lambda X: jax.vmap(lambda i: cpl.eval_row(X, i, P))(jnp.arange(n))
            )(probes)
        out["pattern"] = _structure.pattern_fn(cpl, rows)(probes, P)
        return out

    res = {k: np.asarray(v) for k, v in jax.jit(bundle)(jax.random.PRNGKey(net.seed), P).items()}
    sub.raise_for_inverse_residuals(res["inv"])
    if cpl is None:
        probe_jet(net, cpl, P)
        return None, ()
    for b in range(PROBE_STATES):
        _structure.check_delta_values(
            cpl, res["delta"][b], res["rows"][b] if "rows" in res else None
        )
    values = np.abs(res["delta"]).max(axis=(0, 1, 3))
    pts = res["pattern"]
    dep = np.asarray(pts.any(axis=1))
    # Against what was declared, before anything is inferred.
    _structure.check_pattern(cpl, dep, r, rows)
    resolved = _structure.infer(cpl, dep, values, r) if not cpl.declared else cpl
    inferred = tuple(name for name in ("acts_on", "reads") if getattr(cpl, name) is None)
    _structure.check_pattern(resolved, dep, r, rows)
    if rows is None:  # a state-dependent graph is checked at the states themselves
        for b in range(PROBE_STATES):
            _structure.check_graph(cpl, res["probes"][b], pts[b, 0], P)
    probe_jet(net, resolved, P)
    return resolved, inferred


def check_coupling_shape(net: Network, cpl: Coupling, P: Any) -> None:
    """Trace ``pair`` (if any) and Δ abstractly; raise naming the map that fails."""
    rm, shape = (net.r, net.m), net.state_shape
    if cpl.is_pairwise:
        x = jax.ShapeDtypeStruct(rm, jnp.float64)
        p0 = slice_params(P, 0)
        trace_shape(
            lambda a, b: _sums.pair_value(cpl, a, b, p0, p0), (x, x),
            what=f"{cpl.name}: pair(x_j, x_i, p_j, p_i)", want=rm, params=p0, network=True,
            fails=lambda e: f"{cpl.name}: pair(x_j, x_i, p_j, p_i) fails on x of shape (r, m) = "
            f"{rm}: {e}",
            wrong=lambda got: f"{cpl.name}: pair(x_j, x_i, p_j, p_i) must return shape (r, m) = "
            f"{rm}, got {got}",
        )  # fmt: skip
    trace_shape(
        lambda X: cpl.eval(X, P), (jax.ShapeDtypeStruct(shape, jnp.float64),),
        what=f"{cpl.name}: delta(X, P)", want=shape, params=P, network=True,
        fails=lambda e: f"{cpl.name}: delta(X, P) fails on X of shape (N, r, m) = {shape}: {e}",
        wrong=lambda got: f"{cpl.name}: delta(X, P) must return shape (N, r, m) = {shape}, "
        f"got {got}",
    )  # fmt: skip


def probe_states(net: Network, key: Array, cpl: Coupling) -> Array:
    keys = jax.random.split(key, PROBE_STATES)
    if cpl.sampler is not None:
        sampler, n = cpl.sampler, int(net.n)
        P = params_or_empty(net.params)
        return jax.jit(jax.vmap(lambda k: jnp.asarray(sampler(k, n, P))))(keys)
    return jax.random.normal(key, (PROBE_STATES, *net.state_shape), dtype=jnp.float64)


def probe_jet(net: Network, cpl: Coupling | None, P: Any) -> None:
    """Trace the maps abstractly; on failure, find and name the function jet cannot handle."""
    sub = net.subsystem
    X = jax.ShapeDtypeStruct(net.state_shape, jnp.float64)
    V = jax.ShapeDtypeStruct((net.n, net.m), jnp.float64)
    try:
        jax.eval_shape(lambda X: build_state_to_flat(sub, cpl)(X, None, P, None), X)
        jax.eval_shape(lambda X, U: build_state_to_flat(sub, cpl)(X, U, P, None), X, V)
        jax.eval_shape(lambda Z, V: build_flat_to_state(sub, cpl)(Z, V, P, None), X, V)
    except FlatswarmError:
        raise
    except Exception as exc:
        name_jet_culprit(net, cpl, P)
        raise StructureError(
            "the flat map cannot be traced with Taylor-mode AD (jax.experimental.jet), and no "
            f"single map was found to blame: {type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:200]}"
        ) from None


def name_jet_culprit(net: Network, cpl: Coupling | None, P: Any) -> None:
    """Probe each map alone, vmapped over two subsystems as the flat map runs it."""
    sub, r = net.subsystem, net.r
    p2 = slice_params(P, jnp.asarray([0, 0]))
    x, u = sub.sample(jax.random.PRNGKey(net.seed), slice_params(P, 0))
    blocks = [jnp.stack([x[k], x[k]]) for k in range(r)] + [jnp.stack([u, u])]
    axes = None if p2 is None else 0

    def batched(fn: Callable[..., Array]) -> Callable[..., Array]:
        return lambda *b: jax.vmap(lambda p, *bb: fn(*bb, params=p), in_axes=(axes, *[0] * len(b)))(
            p2, *b
        )

    for k in range(1, r + 1):
        f_k = batched(lambda *b, params, k=k: sub.f(k, *b, params=params))
        label = f"of subsystem '{sub.name}' (order k={k})"
        _jetcompat.probe(f_k, tuple(blocks[: k + 1]), label=f"f̄_{k} {label}")
        w = f_k(*blocks[: k + 1])
        h_k = batched(lambda *b, params, k=k: sub.h(k, *b, params=params))
        _jetcompat.probe(h_k, (*blocks[:k], w), label=f"h_{k} {label}")
    if cpl is not None:
        X0 = probe_states(net, jax.random.PRNGKey(net.seed), cpl)[0]
        for k in cpl.orders(r):
            _jetcompat.probe(
                lambda X, k=k: cpl.eval(X, P)[:, k - 1],
                (X0,),
                label=f"Δ_{k} of coupling '{cpl.name}' (order k={k})",
            )
            if cpl.has_row:
                _jetcompat.probe(
                    lambda X, k=k: cpl.eval_row(X, jnp.asarray(0), P)[k - 1],
                    (X0,),
                    label=f"row Δ^i_{k} of coupling '{cpl.name}' (order k={k})",
                )
