"""The structural zeros of a pair (``model/_zeros.py``) and the sums that skip them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flatswarm.model import _sums
from flatswarm.model._zeros import maybe_nonzero
from flatswarm.neighbours._cells import all_others
from flatswarm.systems import downwash_coupling
from flatswarm.systems._quadrotor import load_quadrotor_params

X1 = jax.ShapeDtypeStruct((4, 2), jnp.float64)
S = jax.ShapeDtypeStruct((), jnp.float64)
P1 = {"mass": S, "L": S, "inertia": S}


@pytest.mark.parametrize(
    ("kw", "entries"),
    [({}, [(1, 1)]), ({"torque": True}, [(1, 1), (3, 1)]), ({"mode": "approximate"}, [(1, 1)]),
     ({"reach": (2.75, 4.75)}, [(1, 1)])],
)  # fmt: skip
def test_downwash_pair_acts_on_the_vertical_force_alone(kw, entries):
    got = maybe_nonzero(downwash_coupling(**kw).pair, X1, X1, P1, P1)
    want = np.zeros((4, 2), bool)
    for k, c in entries:
        want[k, c] = True
    np.testing.assert_array_equal(got, want)


def test_unknown_primitives_and_nan_may_be_nonzero():
    x = jnp.zeros(3)
    # sin(0) = 0, but sin is not read: may be nonzero
    assert maybe_nonzero(lambda a: jnp.sin(0.0 * a), x).all()
    # a product with a zero is NaN when the other factor is inf: not claimed zero
    assert maybe_nonzero(lambda a: a * 0.0, x).all()
    # a scatter is not read: every entry may be nonzero
    assert maybe_nonzero(lambda a: jnp.zeros(3).at[1].set(a[0]), x).all()


def test_stacks_selects_slices_and_broadcasts_keep_their_zeros():
    def f(a):
        zero = jnp.zeros(2)
        picked = jnp.where(a[0] > 0, a[1:3], 0.0)
        return jnp.stack([zero, picked, jnp.broadcast_to(a[0], (2,)), -zero + zero])

    got = maybe_nonzero(f, jnp.zeros(3))
    np.testing.assert_array_equal(got, [[0, 0], [1, 1], [1, 1], [0, 0]])


def test_support_sum_equals_the_full_sum():
    """The plant's sums over the pair's support equal the sums of every entry, to rounding."""
    p = load_quadrotor_params()
    n = 12
    cpl = downwash_coupling(p, torque=True, reach=(2.75, 4.75))
    key = jax.random.PRNGKey(3)
    X = cpl.sampler(key, n, None)
    P = {"mass": jnp.full(n, p.mass), "L": jnp.full(n, p.L), "inertia": jnp.full(n, p.inertia)}
    nb = all_others(n)
    assert _sums.pair_support(cpl, X, P) == (3, 7)
    got = _sums.neighbour_sum(cpl, X, nb, P)
    full = _sums.over(cpl, lambda *a: _sums.pair_value(cpl, *a), X, nb, P)
    want = jnp.sum(jnp.where(nb.mask[..., None, None], full, 0.0), axis=1)
    assert float(jnp.max(jnp.abs(want))) > 1e-3
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-15)
