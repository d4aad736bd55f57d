"""A network of N pure-feedback subsystems joined by a coupling: the user-facing shell.

The maps are pure functions composed and jitted once at construction; the methods here only check
input, call them, and turn a non-finite, singular or inconsistent result into an error naming
where it occurred.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _graph, _jetcompat
from ._coupling import Coupling
from ._errors import FlatswarmError, NonFiniteError, ShapeError, SingularityError, StructureError
from ._flatmap import build_flat_to_state, build_state_to_flat, build_vector_field, stage_kinds
from ._subsystem import SINGULAR_RCOND, PureFeedbackSystem
from ._types import Array, FlatState, JointInput, JointState, VirtualInput

#: Largest N·r·m at which the whole Jacobian of Δ is probed; above it, a sample of rows is.
FULL_PATTERN_SIZE = 1024
#: Rows of Δ differentiated when the network is larger than ``FULL_PATTERN_SIZE``.
SAMPLED_ROWS = 16
#: Number of sampled states at which the structure and the inverses are probed.
PROBE_STATES = 3
#: Relative tolerance of the residual guard (Λ∘Φ = id, Φ∘Λ = id) in the checked maps.
GUARD_RTOL = 1e-6


def _as_float(name: str, a: object, shape: tuple[int, ...]) -> Array:
    try:
        arr = jnp.asarray(a, dtype=jnp.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a float array of shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {tuple(arr.shape)}")
    bad = ~np.isfinite(np.asarray(arr))
    if bad.any():
        idx = tuple(int(v) for v in np.argwhere(bad)[0])
        raise NonFiniteError(f"{name} has a non-finite value at index {idx}")
    return arr


def _leaf_name(path: tuple[Any, ...]) -> str:
    return "params" + "".join(str(p) for p in path)


def broadcast_params(sub: PureFeedbackSystem, n: int, params: Any) -> Any:
    """Per-subsystem parameters with a leading N axis, checked; None if nobody takes any."""
    if params is None:
        if sub.params is None:
            return None
        return jax.tree_util.tree_map(
            lambda a: jnp.broadcast_to(jnp.asarray(a, dtype=jnp.float64), (n, *jnp.shape(a))),
            sub.params,
        )
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    if not leaves:
        raise ShapeError("params must be a pytree of arrays with a leading N axis, got no leaves")
    out = []
    for path, leaf in leaves:
        name = _leaf_name(path)
        try:
            arr = jnp.asarray(leaf, dtype=jnp.float64)
        except (TypeError, ValueError):
            raise ShapeError(f"{name} must be numeric, got {type(leaf).__name__}") from None
        if arr.ndim == 0 or arr.shape[0] != n:
            raise ShapeError(
                f"{name} must have a leading axis of length N = {n} (one value per subsystem), "
                f"got shape {tuple(arr.shape)}"
            )
        if not isinstance(arr, jax.core.Tracer):  # a traced sweep parameter is checked by its run
            bad = ~np.isfinite(np.asarray(arr))
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise NonFiniteError(f"{name} is non-finite at subsystem i={i}")
        out.append(arr)
    return jax.tree_util.tree_unflatten(treedef, out)


def _slice(P: Any, i: int | Array) -> Any:
    return None if P is None else jax.tree_util.tree_map(lambda a: a[i], P)


@dataclass(frozen=True)
class Network:
    """N pure-feedback subsystems coupled by Δ (Theorems 1–2).

    Args:
        subsystem: the :class:`PureFeedbackSystem` every node runs.
        n: number of subsystems N ≥ 1. Index order is the acyclic order of the coupling.
        coupling: a :class:`Coupling`, or None for the uncoupled network.
        params: per-subsystem parameters, a pytree whose leaves have a leading N axis (e.g.
            ``{"mass": (N,), "inertia": (N,)}``). Subsystem i's slice is passed to its f̄_k and h_k
            (and to a coupling with ``uses_params``). Default: the subsystem's own ``params``,
            repeated N times.
        validate: probe at construction, at a few sampled states: the maps' shapes, Assumption 2
            (h_k inverts f̄_k), the coupling's structure (its Jacobian pattern: the whole of it when
            N·r·m ≤ 1024, else a sample of rows), and that jet can trace the maps. ``acts_on`` and
            ``reads`` that the coupling leaves out are inferred from that pattern. Default True;
            False skips all of it (undeclared structure then defaults to everything Def. 1/2
            allows, which is correct but slower).
        guard: the checked maps also verify their own result by the round trip (Φ∘Λ = id, or
            Λ∘(Φ, Ψ) = id) and raise, naming subsystem and order, where it fails: an inverse that
            is right only on part of the state space, or a structure the probes missed.
        seed: seed of the probe states.

    Attributes:
        coupling: the coupling with its structure resolved (declared fields kept, missing ones
            inferred); ``inferred`` lists which fields were inferred.
    """

    subsystem: PureFeedbackSystem
    n: int
    coupling: Coupling | None = None
    params: Any = None
    validate: bool = True
    guard: bool = True
    seed: int = 0
    inferred: tuple[str, ...] = field(init=False, default=())
    _maps: dict[str, Callable[..., Any]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ShapeError(f"n (number of subsystems) must be an integer >= 1, got {self.n!r}")
        sub, cpl = self.subsystem, self.coupling
        if not isinstance(sub, PureFeedbackSystem):
            raise ShapeError("subsystem must be a PureFeedbackSystem")
        if cpl is not None and not isinstance(cpl, Coupling):
            raise ShapeError("coupling must be a Coupling or None")
        if self.params is not None and sub.params is None and not (cpl and cpl.uses_params):
            raise ShapeError(
                "params were given, but neither the subsystem (PureFeedbackSystem(params=...)) nor "
                "the coupling (uses_params=True) takes parameters"
            )
        P = broadcast_params(sub, int(self.n), self.params)
        if cpl is not None and cpl.uses_params and P is None:
            raise ShapeError(f"{cpl.name} uses params, but the network has none: pass params=")
        object.__setattr__(self, "params", P)
        if self.validate:
            cpl = self._validate(P)
            object.__setattr__(self, "coupling", cpl)
        self._build(P)

    # -- construction ---------------------------------------------------------------------
    def _build(self, P: Any) -> None:
        sub, cpl = self.subsystem, self.coupling
        f2s = build_flat_to_state(sub, cpl)
        s2f = build_state_to_flat(sub, cpl)
        field_ = build_vector_field(sub, cpl)
        reg = jax.vmap(sub.regularity, in_axes=(0, 0, None if P is None else 0))

        maps: dict[str, Callable[..., Any]] = {
            "flat_to_state": jax.jit(lambda Z, V: f2s(Z, V, P, None)),
            "state_to_flat": jax.jit(lambda X, U: s2f(X, U, P, None)),
            "vector_field": jax.jit(lambda X, U: field_(X, U, P, None)),
            "regularity": jax.jit(lambda X, U: reg(X, U, P)),
            "domain": jax.jit(lambda X: cpl.in_domain(X, P)) if cpl else (lambda X: None),
            "order": jax.jit(lambda X: cpl.order_ok(X, None, P)) if cpl else (lambda X: None),
        }
        object.__setattr__(self, "_maps", maps)

    def _validate(self, P: Any) -> Coupling | None:
        """Every construction-time probe in one compiled call (see the class docstring)."""
        sub, cpl, n = self.subsystem, self.coupling, int(self.n)
        r, m = sub.relative_degree, sub.block_dim
        sub.check_shapes(_slice(P, 0))
        who = np.unique(np.linspace(0, n - 1, min(n, 4)).round().astype(int))
        rows: np.ndarray | None = None
        if cpl is not None:
            self._check_coupling_shape(cpl, P)
            if n * r * m > FULL_PATTERN_SIZE:
                rng = np.random.default_rng(self.seed)
                rest = rng.choice(
                    np.arange(1, n - 1), size=min(n - 2, SAMPLED_ROWS - 2), replace=False
                )
                rows = np.unique(np.concatenate([[0, n - 1], rest])).astype(int)
        sampler = None if cpl is None else cpl.sampler
        shape = self.state_shape

        def bundle(key: Array, P: Any) -> dict[str, Array]:
            k_inv, k_states = jax.random.split(key)
            xs, us = jax.vmap(sub.sample)(jax.random.split(k_inv, PROBE_STATES))
            Pw = _slice(P, jnp.asarray(who))
            per_point = jax.vmap(sub.inverse_residuals, in_axes=(0, 0, None))
            if Pw is None:
                out = {"inv": per_point(xs, us, None)[None]}
            else:
                out = {"inv": jax.vmap(per_point, in_axes=(None, None, 0))(xs, us, Pw)}
            if cpl is None:
                return out
            keys = jax.random.split(k_states, PROBE_STATES)
            if sampler is not None:
                probes = jax.vmap(lambda k: jnp.asarray(sampler(k, n), jnp.float64))(keys)
            else:
                probes = jax.random.normal(k_states, (PROBE_STATES, *shape), dtype=jnp.float64)
            out["probes"] = probes
            out["delta"] = jax.vmap(lambda X: cpl.eval(X, P))(probes)
            if cpl.row is not None:
                out["rows"] = jax.vmap(
                    lambda X: jax.vmap(lambda i: cpl.eval_row(X, i, P))(jnp.arange(n))
                )(probes)
            out["pattern"] = cpl.pattern_fn(rows)(probes, P)
            return out

        res = {
            k: np.asarray(v) for k, v in jax.jit(bundle)(jax.random.PRNGKey(self.seed), P).items()
        }
        sub.raise_for_inverse_residuals(res["inv"])
        if cpl is None:
            self._probe_jet(cpl, P)
            return None
        for b in range(PROBE_STATES):
            cpl.check_delta_values(res["delta"][b], res["rows"][b] if "rows" in res else None)
        values = np.abs(res["delta"]).max(axis=(0, 1, 3))
        pts = res["pattern"]
        dep = np.asarray(pts.any(axis=1))
        cpl.check_pattern(dep, r, rows)  # against what was declared, before anything is inferred
        resolved = cpl.infer(dep, values, r) if not cpl.declared else cpl
        inferred = tuple(name for name in ("acts_on", "reads") if getattr(cpl, name) is None)
        object.__setattr__(self, "inferred", inferred)
        resolved.check_pattern(dep, r, rows)
        if rows is None:  # a state-dependent graph is checked at the states themselves
            for b in range(PROBE_STATES):
                cpl.check_graph(res["probes"][b], pts[b, 0], P)
        self._probe_jet(resolved, P)
        return resolved

    def _check_coupling_shape(self, cpl: Coupling, P: Any) -> None:
        X = jax.ShapeDtypeStruct(self.state_shape, jnp.float64)
        if cpl.is_pairwise:
            x = jax.ShapeDtypeStruct((self.r, self.m), jnp.float64)
            p0 = _slice(P, 0)
            try:
                out = jax.eval_shape(lambda a, b: cpl._pair(a, b, p0, p0), x, x)
            except (TypeError, ValueError, IndexError, KeyError) as exc:
                msg = " ".join(str(exc).split())[:200]
                raise ShapeError(
                    f"{cpl.name}: pair(x_j, x_i) fails on x of shape (r, m) = {(self.r, self.m)}"
                    f": {type(exc).__name__}: {msg}"
                ) from None
            if getattr(out, "shape", None) != (self.r, self.m):
                raise ShapeError(
                    f"{cpl.name}: pair(x_j, x_i) must return shape (r, m) = {(self.r, self.m)}, "
                    f"got {getattr(out, 'shape', type(out).__name__)}"
                )
        try:
            out = jax.eval_shape(lambda X: cpl.eval(X, P), X)
        except (TypeError, ValueError, IndexError, KeyError) as exc:
            msg = " ".join(str(exc).split())[:200]
            raise ShapeError(
                f"{cpl.name}: delta(X) fails on X of shape (N, r, m) = {self.state_shape}: "
                f"{type(exc).__name__}: {msg}"
            ) from None
        if getattr(out, "shape", None) != self.state_shape:
            raise ShapeError(
                f"{cpl.name}: delta(X) must return shape (N, r, m) = {self.state_shape}, "
                f"got {getattr(out, 'shape', type(out).__name__)}"
            )

    def _probe_states(self, key: Array, cpl: Coupling) -> Array:
        keys = jax.random.split(key, PROBE_STATES)
        if cpl.sampler is not None:
            sampler, n = cpl.sampler, int(self.n)
            return jax.jit(jax.vmap(lambda k: jnp.asarray(sampler(k, n))))(keys)
        return jax.random.normal(key, (PROBE_STATES, *self.state_shape), dtype=jnp.float64)

    def _probe_jet(self, cpl: Coupling | None, P: Any) -> None:
        """Trace the maps abstractly; on failure, find and name the function jet cannot handle."""
        sub = self.subsystem
        X = jax.ShapeDtypeStruct(self.state_shape, jnp.float64)
        V = jax.ShapeDtypeStruct((self.n, self.m), jnp.float64)
        try:
            jax.eval_shape(lambda X: build_state_to_flat(sub, cpl)(X, None, P, None), X)
            jax.eval_shape(lambda X, U: build_state_to_flat(sub, cpl)(X, U, P, None), X, V)
            jax.eval_shape(lambda Z, V: build_flat_to_state(sub, cpl)(Z, V, P, None), X, V)
        except FlatswarmError:
            raise
        except Exception as exc:
            self._name_jet_culprit(cpl, P)
            raise StructureError(
                "the flat map cannot be traced with Taylor-mode AD (jax.experimental.jet), and no "
                f"single map was found to blame: {type(exc).__name__}: "
                f"{' '.join(str(exc).split())[:200]}"
            ) from None

    def _name_jet_culprit(self, cpl: Coupling | None, P: Any) -> None:
        """Probe each map alone, vmapped over two subsystems as the flat map runs it."""
        sub, r = self.subsystem, self.r
        p2 = _slice(P, jnp.asarray([0, 0]))
        x, u = sub.sample(jax.random.PRNGKey(self.seed))
        blocks = [jnp.stack([x[k], x[k]]) for k in range(r)] + [jnp.stack([u, u])]
        axes = None if p2 is None else 0

        def batched(fn: Callable[..., Array]) -> Callable[..., Array]:
            return lambda *b: jax.vmap(
                lambda p, *bb: fn(*bb, params=p), in_axes=(axes, *[0] * len(b))
            )(p2, *b)

        for k in range(1, r + 1):
            f_k = batched(lambda *b, params, k=k: sub.f(k, *b, params=params))
            label = f"of subsystem '{sub.name}' (order k={k})"
            _jetcompat.probe(f_k, tuple(blocks[: k + 1]), label=f"f̄_{k} {label}")
            w = f_k(*blocks[: k + 1])
            h_k = batched(lambda *b, params, k=k: sub.h(k, *b, params=params))
            _jetcompat.probe(h_k, (*blocks[:k], w), label=f"h_{k} {label}")
        if cpl is not None:
            X0 = self._probe_states(jax.random.PRNGKey(self.seed), cpl)[0]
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

    # -- shapes ---------------------------------------------------------------------------
    @property
    def r(self) -> int:
        """Relative degree."""
        return self.subsystem.relative_degree

    @property
    def m(self) -> int:
        """Block size."""
        return self.subsystem.block_dim

    @property
    def state_shape(self) -> tuple[int, int, int]:
        """(N, r, m)."""
        return (self.n, self.r, self.m)

    @property
    def stages(self) -> tuple[str, ...]:
        """How orders k = 2..r+1 of Theorem 2 are evaluated: uncoupled, parallel or top-down."""
        return stage_kinds(self.subsystem, self.coupling)

    def with_params(self, params: Any) -> Network:
        """The same network with other per-subsystem parameters (validated again)."""
        return Network(
            self.subsystem, self.n, self.coupling, params=params, validate=self.validate,
            guard=self.guard, seed=self.seed,
        )  # fmt: skip

    # -- pure maps (jitted, no checks): for use inside user jit/scan ----------------------
    @property
    def pure_flat_to_state(
        self,
    ) -> Callable[[FlatState, VirtualInput], tuple[JointState, JointInput]]:
        """Jitted (Z, V) -> (X, U) without input checks; safe to call inside jit."""
        return self._maps["flat_to_state"]

    @property
    def pure_state_to_flat(
        self,
    ) -> Callable[[JointState, JointInput | None], tuple[FlatState, VirtualInput | None]]:
        """Jitted (X, U | None) -> (Z, V | None) without input checks."""
        return self._maps["state_to_flat"]

    @property
    def pure_vector_field(self) -> Callable[[JointState, JointInput], JointState]:
        """Jitted joint dynamics f(X, U) = f̄(X, U) + Δ(X)."""
        return self._maps["vector_field"]

    def maps(self) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
        """The unjitted pure builders ``(flat_to_state, state_to_flat, vector_field)``.

        Each takes ``(…, P, mask=None, nb=None)`` (see ``_flatmap``): a mask selects a
        sub-network, ``nb`` gives neighbour lists built elsewhere (else they are built from the
        flat outputs). Controllers compose them into their own compiled loops.
        """
        sub, cpl = self.subsystem, self.coupling
        return (
            build_flat_to_state(sub, cpl),
            build_state_to_flat(sub, cpl),
            build_vector_field(sub, cpl),
        )

    # -- checked maps ---------------------------------------------------------------------
    def vector_field(self, X: JointState, U: JointInput) -> JointState:
        """Joint dynamics f(X, U), shape (N, r, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_domain(X, order=False)  # the dynamics need no order, only the flat map
        out = self.pure_vector_field(X, U)
        self._check_finite("vector field", out)
        return out

    def state_to_flat(self, X: JointState) -> FlatState:
        """Λ: state X (N, r, m) -> flat state Z (N, r, m); Z[i, q] is the q-th derivative of y^i."""
        X = _as_float("X", X, self.state_shape)
        self._check_domain(X)
        zero = jnp.zeros((self.n, self.m))
        # Λ with U = 0: y^(≤ r-1) never reads u, and the guard's maps are then the two compiled
        # for flat_to_state, not two more.
        Z, _ = self.pure_state_to_flat(X, zero)
        self._check_finite("flat state Z", Z)
        if self.guard:
            X2, _ = self.pure_flat_to_state(Z, zero)
            self._guard_states(np.asarray(X2), np.asarray(X), "Φ(Λ(X))", "X")
        return Z

    def state_input_to_flat(self, X: JointState, U: JointInput) -> tuple[FlatState, VirtualInput]:
        """(X, U) -> (Z, V) with V = y^(r), shape (N, m)."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_domain(X)
        Z, V = self.pure_state_to_flat(X, U)
        assert V is not None
        self._check_finite("flat state Z", Z)
        self._check_finite("virtual input V", V[:, None], order_offset=self.r)
        if self.guard:
            X2, U2 = self.pure_flat_to_state(Z, V)
            back = np.concatenate([np.asarray(X2), np.asarray(U2)[:, None]], axis=1)
            want = np.concatenate([np.asarray(X), np.asarray(U)[:, None]], axis=1)
            self._guard_states(back, want, "(Φ, Ψ)(Λ(X, U))", "(X, U)")
        return Z, V

    def flat_to_state(self, Z: FlatState, V: VirtualInput) -> tuple[JointState, JointInput]:
        """(Φ, Ψ): flat state Z (N, r, m) and V = y^(r) (N, m) -> state X (N, r, m), input U (N, m).

        Raises:
            SingularityError: the recovered point violates Assumption 1 (named by i and order k),
                or lies outside the coupling's domain.
            NonFiniteError: the map produced NaN/inf (named by i and order k).
            StructureError: the residual guard failed (named by i and order k).
        """
        Z = _as_float("Z", Z, self.state_shape)
        V = _as_float("V", V, (self.n, self.m))
        X, U = self.pure_flat_to_state(Z, V)
        # A singular point is the usual cause of non-finite higher orders: name it first.
        self._check_regular(X, U)
        self._check_finite("state X", X)
        self._check_finite("input U", U[:, None], order_offset=self.r)
        self._check_domain(X)
        if self.guard:
            Z2, V2 = self.pure_state_to_flat(X, U)
            back = np.concatenate([np.asarray(Z2), np.asarray(V2)[:, None]], axis=1)
            want = np.concatenate([np.asarray(Z), np.asarray(V)[:, None]], axis=1)
            self._guard_flat(back, want)
        return X, U

    def _guard_states(self, back: np.ndarray, want: np.ndarray, what: str, of: str) -> None:
        """x_{k+1} coming back wrong blames h_k (order k), or Δ_k's structure."""
        err = np.abs(back - want) / np.maximum(1.0, np.abs(want).max(axis=(1, 2), keepdims=True))
        bad = ~(err <= GUARD_RTOL)
        if bad.any():
            i, s = (int(v) for v in np.argwhere(bad.any(axis=2))[0])
            k = max(s, 1)
            self._raise_guard(
                i, k, f"{what} differs from {of} in x_{s + 1} by {err[i, s].max():.3g}"
            )

    def _guard_flat(self, back: np.ndarray, want: np.ndarray) -> None:
        """y^(q) coming back wrong blames h_q (order k = q), or Δ_q's structure."""
        err = np.abs(back - want) / np.maximum(1.0, np.abs(want).max(axis=(1, 2), keepdims=True))
        bad = ~(err <= GUARD_RTOL)
        if bad.any():
            i, q = (int(v) for v in np.argwhere(bad.any(axis=2))[0])
            name = "V = y^(r)" if q == self.r else f"y^({q})"
            self._raise_guard(
                i, max(q, 1), f"Λ(Φ(Z, V)) differs from (Z, V) in {name} by {err[i, q].max():.3g}"
            )

    def _raise_guard(self, i: int, k: int, detail: str) -> None:
        cpl = self.coupling
        structure = (
            f"; or, if h_{k} is right here, {cpl.name} depends on more than its structure says ("
            f"structure="
            f"'{cpl.structure}', acts_on={cpl.acts_on}, reads={dict(cpl.reads or {})}"
            f"{', inferred from probes' if self.inferred else ''})"
            if cpl is not None
            else ""
        )
        hint = (
            "give the subsystem a sampler= for that region"
            if self.subsystem.sampler is None
            else ""
        )
        raise StructureError(
            f"residual check failed at subsystem i={i}, order k={k}: {detail}; h_{k} of "
            f"'{self.subsystem.name}' is not the inverse of f̄_{k} at this point (it may be one "
            f"only on part of the state space{': ' + hint if hint else ''}){structure}. "
            "Network(guard=False) skips this check"
        )

    def check_regularity(
        self, X: JointState, U: JointInput, *, rcond: float = SINGULAR_RCOND
    ) -> None:
        """Raise :class:`SingularityError` naming the subsystem i and order k that fail."""
        X = _as_float("X", X, self.state_shape)
        U = _as_float("U", U, (self.n, self.m))
        self._check_regular(X, U, rcond=rcond)

    def _check_regular(self, X: Array, U: Array, *, rcond: float = SINGULAR_RCOND) -> None:
        rc = np.asarray(self._maps["regularity"](X, U))
        bad = np.isfinite(rc) & (rc < rcond)  # non-finite entries: reported by _check_finite
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0])
            raise SingularityError(
                f"singular point: subsystem i={i}, order k={k + 1}: the Jacobian of f̄_{k + 1} "
                f"with respect to {'u' if k + 1 == self.r else f'x_{k + 2}'} is singular "
                f"(reciprocal condition {rc[i, k]:.3g}); Assumption 1 fails there"
            )

    def _check_domain(self, X: Array, *, order: bool = True) -> None:
        cpl = self.coupling
        if cpl is None:
            return
        if cpl.has_domain:
            ok = np.asarray(self._maps["domain"](X), dtype=bool)
            bad = np.flatnonzero(~ok)
            if bad.size:
                raise SingularityError(
                    f"subsystem i={int(bad[0])} is outside the domain of {cpl.name}: "
                    f"{cpl.domain_help or 'domain(X) is False there'}"
                )
        if order and cpl.structure == "lower" and cpl.is_pairwise:
            ok = np.asarray(self._maps["order"](X), dtype=bool)
            if not ok.all():
                brk = cpl.first_order_break(X, self.params)
                j, i = brk if brk is not None else (-1, int(np.flatnonzero(~ok)[0]))
                which = "its order (the coupling's order key)" if cpl.order else "the index order"
                raise SingularityError(
                    f"{cpl.name}: subsystem j={j} acts on subsystem i={i} but comes after it in "
                    f"{which}; the lower-triangular flat map needs every interacting pair in "
                    "order (renumber the subsystems, e.g. by altitude, or give the coupling an "
                    "order key)"
                )

    def _check_finite(self, what: str, A: Array, *, order_offset: int = 0) -> None:
        a = np.asarray(A)
        bad = ~np.isfinite(a)
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0][:2])
            raise NonFiniteError(
                f"{what} is non-finite at subsystem i={i}, order k={k + 1 + order_offset}"
            )

    # -- graph and locality ---------------------------------------------------------------
    def graph(self, X: JointState) -> np.ndarray:
        """Coupling graph G(X): boolean (N, N), ``A[j, i]`` True iff edge (j, i)."""
        X = _as_float("X", X, self.state_shape)
        if self.coupling is None:
            return np.zeros((self.n, self.n), dtype=bool)
        return self.coupling.adjacency(X, self.params)

    def ancestors(self, X: JointState) -> list[list[int]]:
        """Anc(i) for every i (itself included), as sorted index lists (Corollary 1's bound)."""
        M = _graph.ancestors(self.graph(X))
        return [np.flatnonzero(row).tolist() for row in M]

    def k_hop(self, X: JointState, k: int) -> list[list[int]]:
        """N^{≤k}(i) for every i (itself included), as sorted index lists (Corollary 2's bound)."""
        M = _graph.k_hop(self.graph(X), k)
        return [np.flatnonzero(row).tolist() for row in M]

    def information_sets(self, X: JointState) -> np.ndarray:
        """All S^i_k as a boolean array (r+1, N, N); ``S[k-1, i, j]``: Φ^i_k needs subsystem j."""
        A = self.graph(X)
        if self.coupling is None:
            return _graph.information_sets(A, self.r, {}, "strong")
        cpl = self.coupling
        perm = None
        if cpl.order is not None:
            perm = np.asarray(cpl.permutation(jnp.asarray(X, jnp.float64)[:, 0]))
        return _graph.information_sets(A, self.r, cpl.read_map(self.r), cpl.structure, perm)

    def information_set(self, i: int, k: int, X: JointState) -> list[int]:
        """Sorted 0-based indices of the subsystems whose flat data Φ^i_k needs at X.

        Args:
            i: subsystem, 0-based.
            k: order, 1..r+1 (k = r+1 is Ψ^i).
            X: joint state (N, r, m), which fixes the state-dependent graph.
        """
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self.n:
            raise ShapeError(f"i must be a subsystem index in 0..{self.n - 1}, got {i!r}")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= self.r + 1:
            raise ShapeError(f"k must be an order in 1..{self.r + 1} (r+1 is Ψ), got {k!r}")
        S = self.information_sets(X)
        return np.flatnonzero(S[k - 1, i]).tolist()
