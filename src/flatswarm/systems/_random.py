"""Random smooth pure-feedback subsystems and couplings, for tests and benchmarks.

Subsystem: f̄_k = Q_k diag(d_k(x_{≤k})) x_{k+1} + b_k(x_{≤k}), with Q_k a fixed orthogonal matrix
and d_k > 0, so h_k = diag(1/d_k) Q_kᵀ (w − b_k) in closed form and Assumption 1 holds everywhere.

Coupling: Δ^i_k = c·tanh(W x^i_{≤k}) + Σ_{j: edge (j,i)} c·tanh(A x^j_{≤k} + B x^i_{≤k})
[+ Σ_{j<i: edge} c·tanh(C x^j_{k+1} + E x^i_{≤k}) if lower, k < r]. Every allowed argument enters
generically, so the flat map's support equals the information sets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from .._types import Array
from ..model._coupling import Coupling
from ..model._network import Network
from ..model._subsystem import PureFeedbackSystem

Parts = Callable[[tuple[Array, ...]], tuple[Array, Array]]


def _orthogonal(rng: np.random.Generator, m: int) -> np.ndarray:
    q, rr = np.linalg.qr(rng.normal(size=(m, m)))
    return q * np.sign(np.diag(rr))


def random_subsystem(seed: int, relative_degree: int, block_dim: int) -> PureFeedbackSystem:
    """A random regular pure-feedback subsystem with closed-form inverses."""
    r, m = relative_degree, block_dim
    rng = np.random.default_rng(seed)
    dyn, inv = [], []
    for k in range(1, r + 1):
        Q = jnp.asarray(_orthogonal(rng, m))
        Wd = jnp.asarray(rng.normal(size=(m, k * m)) * 0.4)
        Wb = jnp.asarray(rng.normal(size=(m, k * m)) * 0.5)

        def parts(xs: tuple[Array, ...], Wd: Array = Wd, Wb: Array = Wb) -> tuple[Array, Array]:
            z = jnp.concatenate(xs)
            d = jnp.exp(0.5 * jnp.tanh(Wd @ z))
            b = 0.5 * jnp.tanh(Wb @ z) + 0.1 * jnp.sin(Wb @ z)
            return d, b

        # args = (x_1, …, x_k, x_{k+1} or w, p): the parameters come last and are unused.
        def f(*args: Array, parts: Parts = parts, Q: Array = Q) -> Array:
            d, b = parts(args[:-2])
            return Q @ (d * args[-2]) + b

        def h(*args: Array, parts: Parts = parts, Q: Array = Q) -> Array:
            d, b = parts(args[:-2])
            return (Q.T @ (args[-2] - b)) / d

        dyn.append(f)
        inv.append(h)
    return PureFeedbackSystem(
        relative_degree=r,
        block_dim=m,
        dynamics=tuple(dyn),
        inverses=tuple(inv),
        name=f"random_subsystem(seed={seed}, r={r}, m={m})",
    )


def random_coupling(
    seed: int,
    n: int,
    relative_degree: int,
    block_dim: int,
    structure: Literal["lower", "strong"] = "lower",
    density: float = 0.5,
    scale: float = 0.3,
) -> Coupling:
    """A random smooth coupling of the given structure on a random fixed graph.

    Edges (j, i), j ≠ i, are drawn with probability ``density``; for a lower-triangular coupling
    an edge with j < i also carries the same-order dependence on x^j_{k+1}.
    """
    r, m, N = relative_degree, block_dim, n
    rng = np.random.default_rng(seed)
    adj = rng.random((N, N)) < density
    np.fill_diagonal(adj, False)
    A = jnp.asarray(adj, dtype=jnp.float64)  # A[j, i]
    lower_mask = jnp.asarray(np.triu(adj, k=1), dtype=jnp.float64)  # j < i
    W = [jnp.asarray(rng.normal(size=((k + 1) * m, m))) for k in range(r)]
    Wa = [jnp.asarray(rng.normal(size=((k + 1) * m, m))) for k in range(r)]
    Wb = [jnp.asarray(rng.normal(size=((k + 1) * m, m))) for k in range(r)]
    Wc = [jnp.asarray(rng.normal(size=(m, m))) for k in range(r)]
    We = [jnp.asarray(rng.normal(size=((k + 1) * m, m))) for k in range(r)]
    same_order = structure == "lower"

    def delta(X: Array, P: Any) -> Array:
        out = []
        for k in range(r):  # orders are few: this loop is over orders, not agents
            low = X[:, : k + 1].reshape(X.shape[0], -1)  # (N, (k+1)m)
            own = scale * jnp.tanh(low @ W[k])
            pair = jnp.tanh((low @ Wa[k])[:, None, :] + (low @ Wb[k])[None, :, :])  # [j, i]
            term = own + scale * jnp.einsum("ji,jim->im", A, pair)
            if same_order and k + 1 < r:
                nxt = X[:, k + 1] @ Wc[k]
                pair2 = jnp.tanh(nxt[:, None, :] + (low @ We[k])[None, :, :])
                term = term + scale * jnp.einsum("ji,jim->im", lower_mask, pair2)
            out.append(term)
        return jnp.stack(out, axis=1)

    def row(X: Array, i: Array, P: Any) -> Array:
        out = []
        onehot = (jnp.arange(X.shape[0]) == i).astype(X.dtype)
        for k in range(r):
            low = X[:, : k + 1].reshape(X.shape[0], -1)
            low_i = onehot @ low
            term = scale * jnp.tanh(low_i @ W[k])
            term = term + scale * (A @ onehot) @ jnp.tanh(low @ Wa[k] + (low_i @ Wb[k])[None, :])
            if same_order and k + 1 < r:
                pair2 = jnp.tanh(X[:, k + 1] @ Wc[k] + (low_i @ We[k])[None, :])
                term = term + scale * (lower_mask @ onehot) @ pair2
            out.append(term)
        return jnp.stack(out)

    def graph(X: Array, P: Any) -> Array:
        return jnp.asarray(adj)

    def sampler(key: Array, n_sub: int, P: Any) -> Array:
        return jax.random.normal(key, (n_sub, r, m), dtype=jnp.float64)

    return Coupling(
        delta,
        structure=structure,
        graph=graph,
        row=row,
        sampler=sampler,
        name=f"random_{structure}(seed={seed})",
    )


def random_network(
    seed: int,
    n: int,
    relative_degree: int,
    block_dim: int,
    structure: Literal["lower", "strong"] = "lower",
    density: float = 0.5,
) -> Network:
    """A random subsystem and coupling joined in a :class:`Network`."""
    sub = random_subsystem(seed, relative_degree, block_dim)
    cpl = random_coupling(seed + 1, n, relative_degree, block_dim, structure, density)
    return Network(sub, n=n, coupling=cpl)
