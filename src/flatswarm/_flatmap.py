"""The joint flatness map of Theorem 2, built with Taylor-mode AD (``jax.experimental.jet``).

Series convention: an array ``S`` of shape (n+1, ...) holds a signal and its first n time
derivatives (jet's terms are derivatives, not Taylor coefficients).

The pipeline is composed once, from the coupling's declared structure: order k (1-based) of the
recursion is one of
* ``uncoupled``: Δ_{k-1} ≡ 0, so Φ^i_k = h_{k-1}(Φ^i_{<k}, dΦ^i_{k-1}/dt), vmapped over i;
* ``parallel``: Δ_{k-1} reads orders < k only (strong coupling, or k = r+1), one jet for all i;
* ``top-down``: Δ_{k-1} may read Φ^j_k for j < i (Def. 1), a ``lax.scan`` over i whose body calls
  jet on the row Δ^i (jet cannot differentiate through scan, so the scan is outside).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp
from jax.experimental.jet import jet

from ._coupling import Coupling
from ._subsystem import PureFeedbackSystem
from ._types import Array, FlatState, JointInput, JointState, VirtualInput

StageKind = Literal["uncoupled", "parallel", "top-down"]


def _terms(S: Array) -> list[Array]:
    """Derivative terms of a series array, as the list jet expects."""
    return [S[j] for j in range(1, S.shape[0])]


def _jet_series(fn: Callable[..., Array], inputs: tuple[Array, ...]) -> Array:
    """Push series arrays (n+1, ...) through fn; returns the output series (n+1, ...)."""
    primals = tuple(s[0] for s in inputs)
    if inputs[0].shape[0] == 1:
        return fn(*primals)[None]
    out, terms = jet(fn, primals, tuple(_terms(s) for s in inputs))
    return jnp.stack([out, *terms])


def _pad_orders(Xp: Array, r: int) -> Array:
    """Fill orders beyond those known with zeros; a valid coupling never reads them."""
    N, k, m = Xp.shape
    if k == r:
        return Xp
    return jnp.concatenate([Xp, jnp.zeros((N, r - k, m), Xp.dtype)], axis=1)


def stage_kinds(sub: PureFeedbackSystem, coupling: Coupling | None) -> tuple[StageKind, ...]:
    """How each order k = 2..r+1 of the recursion is evaluated (see module docstring)."""
    r = sub.relative_degree
    kinds: list[StageKind] = []
    for k in range(2, r + 2):
        if coupling is None or (k - 1) not in coupling.orders(r):
            kinds.append("uncoupled")
        elif coupling.structure == "strong" or k == r + 1:
            kinds.append("parallel")
        else:
            kinds.append("top-down")
    return tuple(kinds)


def build_flat_to_state(
    sub: PureFeedbackSystem, coupling: Coupling | None
) -> Callable[[FlatState, VirtualInput], tuple[JointState, JointInput]]:
    """Compose (Φ, Ψ): (Z (N, r, m), V (N, m)) -> (X (N, r, m), U (N, m)), eq. (pert-flat-map)."""
    r = sub.relative_degree
    kinds = stage_kinds(sub, coupling)
    h_all = sub.inverses

    def make_stage(k: int, kind: StageKind) -> Callable[[Array, Array], Array]:
        h = h_all[k - 2]  # h_{k-1}

        def own(Xp_i: Array, w: Array) -> Array:
            return jnp.asarray(h(*[Xp_i[s] for s in range(k - 1)], w))

        if kind == "uncoupled":

            def g(Xp: Array, dp: Array) -> Array:
                return jax.vmap(own)(Xp, dp)

            return lambda Xs, dS: _jet_series(g, (Xs, dS))

        assert coupling is not None
        if kind == "parallel":

            def g(Xp: Array, dp: Array) -> Array:
                D = coupling.delta(_pad_orders(Xp, r))[:, k - 2]
                return jax.vmap(own)(Xp, dp - D)

            return lambda Xs, dS: _jet_series(g, (Xs, dS))

        row = coupling.row

        def pad_with(Xp: Array, Xk: Array) -> Array:
            return _pad_orders(jnp.concatenate([Xp, Xk[:, None]], axis=1), r)

        def step_row(Xs: Array, dS: Array, carry: Array, onehot: Array, i: Array) -> Array:
            # Only Δ^i is evaluated: the cost of one row per step.
            assert row is not None

            def g(Xp: Array, dp_i: Array, Xk: Array) -> Array:
                D_i = row(pad_with(Xp, Xk), i)[k - 2]
                return own(jnp.tensordot(onehot, Xp, axes=1), dp_i - D_i)

            dS_i = jnp.tensordot(dS, onehot, ((1,), (0,)))
            return _jet_series(g, (Xs, dS_i, carry))[:, None]

        def step_all(Xs: Array, dS: Array, carry: Array, onehot: Array, i: Array) -> Array:
            # Every row is evaluated and row i kept: indexing the full Δ inside jet was ten times
            # slower than this (measured, JAX 0.10 CPU).
            def g(Xp: Array, dp: Array, Xk: Array) -> Array:
                return jax.vmap(own)(Xp, dp - coupling.delta(pad_with(Xp, Xk))[:, k - 2])

            return _jet_series(g, (Xs, dS, carry))

        step = step_row if row is not None else step_all

        def top_down(Xs: Array, dS: Array) -> Array:
            N = Xs.shape[1]

            def body(carry: Array, i: Array) -> tuple[Array, None]:
                onehot = (jnp.arange(N) == i).astype(Xs.dtype)
                new = step(Xs, dS, carry, onehot, i)
                return carry + onehot[None, :, None] * (new - carry), None

            # Start from the uncoupled values, not zeros: rows j ≥ i are never read by row i, but a
            # coupling evaluated on them (1/T, say) must stay finite.
            init = _jet_series(lambda Xp, dp: jax.vmap(own)(Xp, dp), (Xs, dS))
            out, _ = jax.lax.scan(body, init, jnp.arange(N))
            return out

        return top_down

    stages = [make_stage(k, kind) for k, kind in zip(range(2, r + 2), kinds, strict=True)]

    def flat_to_state(Z: FlatState, V: VirtualInput) -> tuple[JointState, JointInput]:
        # Φ_1 = y with derivatives 0..r: shape (r+1, N, m).
        phis = [jnp.concatenate([jnp.swapaxes(Z, 0, 1), V[None]], axis=0)]
        for k, stage in zip(range(2, r + 2), stages, strict=True):
            n = r + 1 - k  # derivative terms needed of Φ_k
            Xs = jnp.stack([p[: n + 1] for p in phis], axis=2)  # (n+1, N, k-1, m)
            dS = phis[-1][1 : n + 2]  # d/dt Φ_{k-1}
            phis.append(stage(Xs, dS))
        X = jnp.stack([p[0] for p in phis[:r]], axis=1)
        return X, phis[r][0]

    return flat_to_state


def build_vector_field(
    sub: PureFeedbackSystem, coupling: Coupling | None
) -> Callable[[JointState, JointInput], JointState]:
    """Joint dynamics f(X, U) = f̄(X, U) + Δ(X), shape (N, r, m)."""
    fbar = jax.vmap(sub.vector_field)
    if coupling is None:
        return fbar
    delta = coupling.delta

    def f(X: JointState, U: JointInput) -> JointState:
        return fbar(X, U) + delta(X)

    return f


def build_state_to_flat(
    sub: PureFeedbackSystem, coupling: Coupling | None
) -> Callable[[JointState, JointInput | None], tuple[FlatState, VirtualInput | None]]:
    """Λ: X -> Z = (y, …, y^(r-1)), and V = y^(r) too when U is given.

    The time derivatives of y = x_1 along the coupled flow come from the Taylor recursion
    X^(n+1) = dⁿ/dtⁿ f(X(t), U) with jet. Without U, the derivative of x_r is unknown; it is set to
    zero, which only corrupts terms that y^(≤ r-1) never reads (relative degree r).
    """
    r = sub.relative_degree
    field = build_vector_field(sub, coupling)

    def state_to_flat(X: JointState, U: JointInput | None) -> tuple[FlatState, VirtualInput | None]:
        with_u = U is not None
        Uc = U if U is not None else jnp.zeros((X.shape[0], X.shape[2]), X.dtype)

        def G(Xc: Array) -> Array:
            d = field(Xc, Uc)
            if with_u:
                return d
            return jnp.concatenate([d[:, : r - 1], jnp.zeros_like(d[:, r - 1 :])], axis=1)

        n_terms = r if with_u else r - 1
        terms: list[Array] = []
        for n in range(1, n_terms + 1):
            if n == 1:
                terms.append(G(X))
            else:
                _, out = jet(G, (X,), (terms,))
                terms.append(out[-1])
        ys = [X[:, 0]] + [t[:, 0] for t in terms]
        Z = jnp.stack(ys[:r], axis=1)
        return Z, (ys[r] if with_u else None)

    return state_to_flat
