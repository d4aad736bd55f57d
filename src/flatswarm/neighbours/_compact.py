"""The first K True slots of each row of a boolean (N, S) array, without a scatter.

A neighbour search marks which of its S candidate slots lie in the box, and the list keeps the
first K of them in slot order. A running count and one scatter do that, but XLA's CPU scatter
costs about 18 ns an element, and S is three or four times K. Here each row's marks are packed
into 64-bit words, and the k-th kept slot is the k-th set bit, found in its word by prefix bit
counts and a binary search. Elementwise work on (N, K), which XLA fuses; the caller then
gathers once. At 10^6 rows, 39 slots and K = 11: about 0.24 s against the scatter's 0.65 s
(measured).
"""

from __future__ import annotations

import jax.numpy as jnp

from .._types import Array

_BITS = 64


def _kth_bit(word: Array, k: Array) -> Array:
    """Index of the (k+1)-th set bit of ``word`` (uint64), elementwise; 63 if it has none."""
    pos = jnp.zeros(word.shape, jnp.uint64)
    one = jnp.uint64(1)
    for step in (32, 16, 8, 4, 2, 1):
        at = pos + jnp.uint64(step)
        below = jnp.where(at <= 63, (one << jnp.minimum(at, jnp.uint64(63))) - one, ~jnp.uint64(0))
        fits = (at <= 63) & (jnp.bitwise_count(word & below).astype(jnp.int32) <= k)
        pos = jnp.where(fits, at, pos)
    return pos.astype(jnp.int32)


def first_true(keep: Array, K: int) -> tuple[Array, Array]:
    """Slots of the first K True entries of each row of ``keep`` (N, S), in order, and their
    validity: ``(slot (N, K) int32, valid (N, K) bool)``; an invalid slot holds 0."""
    S = keep.shape[1]
    W = -(-S // _BITS)
    weights = jnp.uint64(1) << jnp.arange(_BITS, dtype=jnp.uint64)
    words = jnp.stack(
        [
            jnp.sum(
                jnp.where(part, weights[: part.shape[1]], jnp.uint64(0)), axis=1, dtype=jnp.uint64
            )
            for part in (keep[:, w * _BITS : (w + 1) * _BITS] for w in range(W))
        ],
        axis=1,
    )  # (N, W)
    ks = jnp.arange(K, dtype=jnp.int32)[None, :]  # (1, K)
    counts = jnp.bitwise_count(words).astype(jnp.int32)
    cum = jnp.cumsum(counts, axis=1)  # (N, W)
    w = jnp.minimum(jnp.sum(cum[:, None, :] <= ks[..., None], axis=-1, dtype=jnp.int32), W - 1)
    before = jnp.take_along_axis(cum - counts, w, axis=1)
    word, k_in = jnp.take_along_axis(words, w, axis=1), ks - before
    valid = jnp.bitwise_count(word).astype(jnp.int32) > k_in
    slot = w * _BITS + _kth_bit(word, k_in)
    return jnp.where(valid, jnp.minimum(slot, S - 1), 0).astype(jnp.int32), valid
