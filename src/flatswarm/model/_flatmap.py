"""The joint flatness map of Theorem 2, built with Taylor-mode AD (``jax.experimental.jet``).

Series convention: an array ``S`` of shape (n+1, ...) holds a signal and its first n time
derivatives (jet's terms are derivatives, not Taylor coefficients).

The pipeline is composed once, from the coupling's (declared or inferred) structure: order k
(1-based) of the recursion is one of
* ``uncoupled``: Δ_{k-1} ≡ 0, so Φ^i_k = h_{k-1}(Φ^i_{<k}, dΦ^i_{k-1}/dt), vmapped over i;
* ``parallel``: Δ_{k-1} reads orders < k only (strong coupling, a lower one whose Δ_{k-1} reads no
  x^j_k, or k = r+1), one jet for all i;
* ``top-down``: Δ_{k-1} reads Φ^j_k for j < i (Def. 1), a ``lax.scan`` over i whose body calls
  jet on the row Δ^i (jet cannot differentiate through scan, so the scan is outside).

Every built map takes the per-subsystem parameters ``P`` (a pytree with a leading N axis, or None)
and an optional boolean ``mask`` (N,): with a mask, the coupling is evaluated on the sub-network of
the subsystems it marks (pairwise couplings only). That is how one agent evaluates Ψ^i from the
members of its information set alone, in fixed-capacity padded arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import jax
import jax.numpy as jnp
from jax.experimental.jet import jet

from .._types import Array, FlatState, JointInput, JointState, VirtualInput
from ..neighbours._cells import Neighbours
from . import _sums
from ._coupling import Coupling
from ._signature import params_or_empty, slice_params
from ._subsystem import PureFeedbackSystem

StageKind = Literal["uncoupled", "parallel", "top-down"]
Mask = Array | None
Nb = Neighbours | None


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


def _vmap_sub(fn: Callable[..., Array], P: Any) -> Callable[..., Array]:
    """vmap ``fn(x_i, w_i, p_i)`` over subsystems; P None is broadcast."""
    return jax.vmap(fn, in_axes=(0, 0, None if P is None else 0))


def coupling_delta(cpl: Coupling, X: JointState, P: Any, mask: Mask, nb: Nb = None) -> Array:
    """Δ(X) of the whole network (over the neighbours ``nb``, if any), or of the masked one."""
    return cpl.eval(X, P, nb) if mask is None else _sums.masked_delta(cpl, X, mask, P, nb)


def neighbours_for(cpl: Coupling | None, Y: Array, mask: Mask, nb: Nb) -> Nb:
    """The neighbour lists a map runs on: those given, else built from the primal outputs Y.

    Built before any jet call, so the search is never differentiated. A masked sub-network
    (one agent's view) sums over its members instead, on the lists given with it (a declared
    graph's, in the members' slots). A declared graph's own lists are constants.
    """
    if nb is not None or cpl is None:
        return nb
    if cpl.edges is not None and mask is None:
        return cpl.static_lists(Y.shape[0])
    if mask is not None or cpl.neighbours is None:
        return nb
    return cpl.neighbours(Y)


def coupling_row(
    cpl: Coupling, X: JointState, i: Array, P: Any, mask: Mask, nb: Nb = None
) -> Array:
    """Δ^i(X) of the whole network, or of the masked sub-network."""
    if mask is None:
        return cpl.eval_row(X, i, P, nb)
    return _sums.masked_row(cpl, X, i, mask, P, nb)


def stage_kinds(sub: PureFeedbackSystem, coupling: Coupling | None) -> tuple[StageKind, ...]:
    """How each order k = 2..r+1 of the recursion is evaluated (see module docstring)."""
    r = sub.relative_degree
    kinds: list[StageKind] = []
    for k in range(2, r + 2):
        if coupling is None or (k - 1) not in coupling.orders(r):
            kinds.append("uncoupled")
        elif coupling.structure == "strong" or k == r + 1 or k not in coupling.reads_of(k - 1):
            kinds.append("parallel")
        else:
            kinds.append("top-down")
    return tuple(kinds)


FlatToState = Callable[..., tuple[JointState, JointInput]]


def build_flat_to_state(sub: PureFeedbackSystem, coupling: Coupling | None) -> FlatToState:
    """Compose (Φ, Ψ): (Z (N, r, m), V (N, m), P, mask) -> (X (N, r, m), U (N, m)).

    Eq. (pert-flat-map) of the paper. ``P`` holds the per-subsystem parameters (or None) and
    ``mask`` selects a sub-network (or None for the whole network).
    """
    r = sub.relative_degree
    kinds = stage_kinds(sub, coupling)

    def make_stage(k: int, kind: StageKind) -> Callable[[Array, Array, Any, Mask, Nb], Array]:
        def own(Xp_i: Array, w: Array, p_i: Any) -> Array:
            return sub.h(k - 1, *[Xp_i[s] for s in range(k - 1)], w, params=p_i)

        if kind == "uncoupled":

            def uncoupled(Xs: Array, dS: Array, P: Any, mask: Mask, nb: Nb) -> Array:
                g = lambda Xp, dp: _vmap_sub(own, P)(Xp, dp, P)  # noqa: E731
                return _jet_series(g, (Xs, dS))

            return uncoupled

        cpl = coupling
        assert cpl is not None
        if kind == "parallel":

            def parallel(Xs: Array, dS: Array, P: Any, mask: Mask, nb: Nb) -> Array:
                def g(Xp: Array, dp: Array) -> Array:
                    D = coupling_delta(cpl, _pad_orders(Xp, r), P, mask, nb)[:, k - 2]
                    return _vmap_sub(own, P)(Xp, dp - D, P)

                return _jet_series(g, (Xs, dS))

            return parallel

        def pad_with(Xp: Array, Xk: Array) -> Array:
            return _pad_orders(jnp.concatenate([Xp, Xk[:, None]], axis=1), r)

        def top_down_nb(Xs: Array, dS: Array, P: Any, nb: Neighbours, mask: Mask) -> Array:
            # Row i reads only its K candidates: the jet runs on gathered (K, ...) series and
            # the carry is updated in place, so one row costs O(K), not O(N).
            Pn = params_or_empty(P)

            def body(carry: Array, i: Array) -> tuple[Array, None]:
                idx, msk = nb.idx[i], nb.mask[i]
                if mask is not None:
                    msk = msk & mask[idx]
                p_i = slice_params(P, i)
                pi = slice_params(Pn, i)
                Pj = slice_params(Pn, idx)

                def g(Xp_j: Array, Xk_j: Array, Xp_i: Array, Xk_i: Array, dp_i: Array) -> Array:
                    xj = pad_with(Xp_j, Xk_j)  # (K, r, m)
                    xi = pad_with(Xp_i[None], Xk_i[None])[0]
                    terms = jax.vmap(lambda a, pj: _sums.pair_value(cpl, a, xi, pj, pi))(xj, Pj)
                    D_i = jnp.sum(jnp.where(msk[:, None, None], terms, 0.0), axis=0)[k - 2]
                    return own(Xp_i, dp_i - D_i, p_i)

                args = (Xs[:, idx], carry[:, idx], Xs[:, i], carry[:, i], dS[:, i])
                new = _jet_series(g, args)
                return carry.at[:, i].set(new), None

            init = _jet_series(lambda Xp, dp: _vmap_sub(own, P)(Xp, dp, P), (Xs, dS))
            # Two rows per loop trip: a row at 10^5 costs 5 µs, not 7 to 18 (measured; 4 or 8
            # rows compile longer and gain nothing more).
            out, _ = jax.lax.scan(body, init, cpl.permutation(Xs[0, :, 0], P), unroll=2)
            return out

        def top_down(Xs: Array, dS: Array, P: Any, mask: Mask, nb: Nb) -> Array:
            if nb is not None:
                return top_down_nb(Xs, dS, P, nb, mask)
            N = Xs.shape[1]
            use_row = cpl.has_row or mask is not None

            def step(carry: Array, onehot: Array, i: Array) -> Array:
                p_i = slice_params(P, i)
                if use_row:  # only Δ^i is evaluated: the cost of one row per step

                    def g(Xp: Array, dp_i: Array, Xk: Array) -> Array:
                        D_i = coupling_row(cpl, pad_with(Xp, Xk), i, P, mask)[k - 2]
                        return own(jnp.tensordot(onehot, Xp, axes=1), dp_i - D_i, p_i)

                    dS_i = jnp.tensordot(dS, onehot, ((1,), (0,)))
                    return _jet_series(g, (Xs, dS_i, carry))[:, None]

                # Every row is evaluated and row i kept: indexing the full Δ inside jet was ten
                # times slower than this (measured, JAX 0.10 CPU).
                def g_all(Xp: Array, dp: Array, Xk: Array) -> Array:
                    D = coupling_delta(cpl, pad_with(Xp, Xk), P, mask)[:, k - 2]
                    return _vmap_sub(own, P)(Xp, dp - D, P)

                return _jet_series(g_all, (Xs, dS, carry))

            def body(carry: Array, i: Array) -> tuple[Array, None]:
                onehot = (jnp.arange(N) == i).astype(Xs.dtype)
                new = step(carry, onehot, i)
                return carry + onehot[None, :, None] * (new - carry), None

            # Start from the uncoupled values, not zeros: rows j ≥ i are never read by row i, but a
            # coupling evaluated on them (1/T, say) must stay finite. The pass runs in the acyclic
            # order: the index order, or the state's (a coupling's ``order``, read on primal y).
            init = _jet_series(lambda Xp, dp: _vmap_sub(own, P)(Xp, dp, P), (Xs, dS))
            out, _ = jax.lax.scan(body, init, cpl.permutation(Xs[0, :, 0], P))
            return out

        return top_down

    stages = [make_stage(k, kind) for k, kind in zip(range(2, r + 2), kinds, strict=True)]

    def flat_to_state(
        Z: FlatState, V: VirtualInput, P: Any = None, mask: Mask = None, nb: Nb = None
    ) -> tuple[JointState, JointInput]:
        nb = neighbours_for(coupling, Z[:, 0], mask, nb)
        # Φ_1 = y with derivatives 0..r: shape (r+1, N, m).
        phis = [jnp.concatenate([jnp.swapaxes(Z, 0, 1), V[None]], axis=0)]
        for k, stage in zip(range(2, r + 2), stages, strict=True):
            n = r + 1 - k  # derivative terms needed of Φ_k
            Xs = jnp.stack([p[: n + 1] for p in phis], axis=2)  # (n+1, N, k-1, m)
            dS = phis[-1][1 : n + 2]  # d/dt Φ_{k-1}
            phis.append(stage(Xs, dS, P, mask, nb))
        X = jnp.stack([p[0] for p in phis[:r]], axis=1)
        return X, phis[r][0]

    return flat_to_state


def build_vector_field(
    sub: PureFeedbackSystem, coupling: Coupling | None
) -> Callable[..., JointState]:
    """Joint dynamics f(X, U, P, mask, nb) = f̄(X, U) + Δ(X), shape (N, r, m)."""

    def fbar(X: JointState, U: JointInput, P: Any) -> JointState:
        return jax.vmap(sub.vector_field, in_axes=(0, 0, None if P is None else 0))(X, U, P)

    if coupling is None:

        def uncoupled(
            X: JointState, U: JointInput, P: Any = None, mask: Mask = None, nb: Nb = None
        ) -> JointState:
            return fbar(X, U, P)

        return uncoupled
    cpl = coupling

    def f(
        X: JointState, U: JointInput, P: Any = None, mask: Mask = None, nb: Nb = None
    ) -> JointState:
        return fbar(X, U, P) + coupling_delta(cpl, X, P, mask, nb)

    return f


StateToFlat = Callable[..., tuple[FlatState, VirtualInput | None]]


def _taylor(G: Callable[[Array], Array], X: Array, n_terms: int) -> list[Array]:
    """The first n_terms time derivatives of X along Ẋ = G(X), by the Taylor recursion with jet."""
    terms: list[Array] = []
    for n in range(1, n_terms + 1):
        if n == 1:
            terms.append(G(X))
        else:
            _, out = jet(G, (X,), (terms,))
            terms.append(out[-1])
    return terms


def build_state_to_flat(sub: PureFeedbackSystem, coupling: Coupling | None) -> StateToFlat:
    """Λ: X -> Z = (y, …, y^(r-1)), and V = y^(r) too when U is given.

    The time derivatives of y = x_1 along the coupled flow come from the Taylor recursion
    X^(n+1) = dⁿ/dtⁿ f(X(t), U) with jet. Without U, the derivative of x_r is unknown; it is set to
    zero, which only corrupts terms that y^(≤ r-1) never reads (relative degree r).
    """
    r = sub.relative_degree
    field = build_vector_field(sub, coupling)

    def state_to_flat(
        X: JointState, U: JointInput | None, P: Any = None, mask: Mask = None, nb: Nb = None
    ) -> tuple[FlatState, VirtualInput | None]:
        nb = neighbours_for(coupling, X[:, 0], mask, nb)
        with_u = U is not None
        Uc = U if U is not None else jnp.zeros((X.shape[0], X.shape[2]), X.dtype)

        def G(Xc: Array) -> Array:
            d = field(Xc, Uc, P, mask, nb)
            if with_u:
                return d
            return jnp.concatenate([d[:, : r - 1], jnp.zeros_like(d[:, r - 1 :])], axis=1)

        # Not blocked like the plant's sum: jet's series arithmetic, not memory, bounds it
        # (blocking was 2x slower at 10^5, measured).
        terms = _taylor(G, X, r if with_u else r - 1)
        ys = [X[:, 0]] + [t[:, 0] for t in terms]
        Z = jnp.stack(ys[:r], axis=1)
        return Z, (ys[r] if with_u else None)

    return state_to_flat


def build_flat_outputs(
    sub: PureFeedbackSystem, coupling: Coupling | None, q: int
) -> Callable[..., Array]:
    """(X, P) -> (y, ẏ, …, y^(q-1)) of the true flow, (N, q) + (m,), q ≤ r: what sensors measure.

    Only the q − 1 derivatives asked for are computed, so an accelerometer (q = 3) costs two
    Taylor terms, not r − 1.
    """
    r = sub.relative_degree
    if not 1 <= q <= r:
        raise ValueError(f"q must lie in 1..r = {r}, got {q}")
    field = build_vector_field(sub, coupling)

    def outputs(X: JointState, P: Any = None, nb: Nb = None) -> Array:
        nb = neighbours_for(coupling, X[:, 0], None, nb)
        Uc = jnp.zeros((X.shape[0], X.shape[2]), X.dtype)

        def G(Xc: Array) -> Array:
            d = field(Xc, Uc, P, None, nb)
            return jnp.concatenate([d[:, : r - 1], jnp.zeros_like(d[:, r - 1 :])], axis=1)

        terms = _taylor(G, X, q - 1)
        return jnp.stack([X[:, 0]] + [t[:, 0] for t in terms], axis=1)

    return outputs
