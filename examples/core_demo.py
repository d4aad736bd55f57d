"""Core demo: a user-defined coupled network, its flat map, and its information sets.

Run: ``.venv/bin/python examples/core_demo.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import flatswarm as fs
from flatswarm.systems import unicycle


def main() -> dict[str, float]:
    n = 4

    # Each unicycle is pushed by the one ahead of it (index i-1): Δ^i_2 reads x^{i-1}_1 only,
    # a strongly lower-triangular coupling on a chain graph.
    def delta(X: jax.Array, P: dict) -> jax.Array:  # P: parameters, last; {} here
        ahead = jnp.concatenate([X[:1, 0], X[:-1, 0]], axis=0)
        push = 0.2 * jnp.tanh(ahead - X[:, 0]) * (jnp.arange(n) > 0)[:, None]
        return jnp.stack([jnp.zeros_like(push), push], axis=1)

    chain = fs.Coupling(delta, structure="strong", acts_on=(2,), name="chain push")
    net = fs.Network(unicycle(), n=n, coupling=chain)

    X = jnp.array([[[float(i), 0.0], [1.0, 0.1 * i]] for i in range(n)])  # p, (v, θ)
    Z = net.state_to_flat(X)
    V = jnp.zeros((n, 2))
    X_back, U = net.flat_to_state(Z, V)
    err = float(jnp.max(jnp.abs(X_back - X)))
    print(f"round-trip error |Φ(Λ(X)) − X| = {err:.2e}")
    print("stages of Theorem 2's recursion:", net.stages)
    for i in range(n):
        print(f"  S^{i}_3 (needed for Ψ^{i}) = {net.information_set(i, 3, X)}")
    print("inputs U =", np.round(np.asarray(U), 4).tolist())
    return {"roundtrip_error": err}


if __name__ == "__main__":
    main()
