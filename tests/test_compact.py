"""The neighbour search's cheap parts: the first K marked slots of each row (bit words, no
scatter), the index packed into the sort key, and the count-only path that sizing uses."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flatswarm import CellList
from flatswarm.neighbours import _cells
from flatswarm.neighbours._compact import first_true


def first_true_oracle(keep: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    N = keep.shape[0]
    slot, valid = np.zeros((N, K), np.int32), np.zeros((N, K), bool)
    for i in range(N):
        hits = np.flatnonzero(keep[i])[:K]
        slot[i, : hits.size], valid[i, : hits.size] = hits, True
    return slot, valid


@pytest.mark.parametrize(
    ("S", "K", "p"),
    [(1, 1, 0.5), (5, 3, 0.5), (39, 11, 0.3), (64, 70, 0.9), (65, 8, 0.5), (130, 40, 0.2),
     (200, 7, 0.02), (129, 200, 0.7)],
)  # fmt: skip
def test_first_true_equals_the_oracle(S: int, K: int, p: float) -> None:
    rng = np.random.default_rng(S * 1000 + K)
    keep = rng.random((257, S)) < p
    keep[0], keep[1] = False, True  # an empty row and a full one
    slot, valid = jax.jit(first_true, static_argnums=1)(jnp.asarray(keep), K)
    want_slot, want_valid = first_true_oracle(keep, K)
    np.testing.assert_array_equal(np.asarray(valid), want_valid)
    np.testing.assert_array_equal(np.asarray(slot), want_slot)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_packed_sort_equals_argsort(m: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The index packed into the key, and an argsort: the same lists, edges included."""
    rng = np.random.default_rng(10 + m)
    Y = jnp.asarray(rng.uniform(-5, 5, (400, m)))
    cells = CellList((-1.0,) * m, (1.5,) * m, capacity=5, cell_capacity=64, skin=0.1)
    cells = cells.with_capacity(5, 64, 2000)
    packed, traced = jax.jit(lambda y: cells(y))(Y), str(jax.make_jaxpr(lambda y: cells(y))(Y))
    monkeypatch.setattr(_cells, "PACK_MIN_BITS", 64)  # no key leaves 64 bits: always argsort
    plain = jax.jit(lambda y: cells(y))(Y)
    assert str(jax.make_jaxpr(lambda y: cells(y))(Y)) != traced  # the other path was taken
    for a, b, name in zip(packed, plain, packed._fields, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert int(np.max(np.asarray(packed.counts))) > 5  # some rows were cut at K


def test_count_equals_what_the_list_needs() -> None:
    rng = np.random.default_rng(3)
    Y = jnp.asarray(rng.uniform(-8, 8, (600, 2)))
    cells = CellList((-1.2, 0.0), (1.2, 2.0), capacity=3, cell_capacity=40, skin=0.2)
    got = tuple(int(v) for v in np.asarray(jax.jit(cells.count)(Y)))
    assert got == cells.needed(jax.jit(cells)(Y))
    assert got[0] > 3  # the capacity does not bound what is counted
