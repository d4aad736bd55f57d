"""Structure inferred from the Jacobian pattern, checked at any size, and guarded at run time."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.systems import integrator_chain, unicycle


def _spring_chain(n: int) -> fs.Coupling:
    """Flexible-joint-like chain: link i is pulled by link i−1's position, on its acceleration."""

    def delta(X: jax.Array, P: object) -> jax.Array:
        prev = jnp.concatenate([X[:1, 0], X[:-1, 0]], axis=0)
        pull = 0.5 * jnp.sin(prev - X[:, 0]) * (jnp.arange(n) > 0)[:, None]
        zero = jnp.zeros_like(pull)
        return jnp.stack([zero, pull, zero, zero], axis=1)

    return fs.Coupling(delta, structure="lower", name="spring chain")


def _support(net: fs.Network, X: jax.Array) -> np.ndarray:
    Z = net.pure_state_to_flat(X, None)[0]
    V = 0.1 * jnp.ones((net.n, net.m))

    def full(Z: jax.Array, V: jax.Array) -> jax.Array:
        X, U = net.pure_flat_to_state(Z, V)
        return jnp.concatenate([X, U[:, None]], axis=1)

    JZ, JV = jax.jacfwd(full, argnums=(0, 1))(Z, V)
    s = (np.abs(np.asarray(JZ)).sum(axis=(2, 4, 5)) + np.abs(np.asarray(JV)).sum(axis=(2, 4))) != 0
    return s.transpose(1, 0, 2)


def test_structure_inferred_and_used() -> None:
    n = 5
    net = fs.Network(integrator_chain(4, 1), n=n, coupling=_spring_chain(n))
    assert net.inferred == ("acts_on", "reads")
    assert net.coupling is not None
    assert net.coupling.acts_on == (2,) and dict(net.coupling.reads or {}) == {2: (1,)}
    assert net.stages == ("uncoupled", "parallel", "uncoupled", "uncoupled")
    X = jax.random.normal(jax.random.PRNGKey(0), net.state_shape)
    np.testing.assert_array_equal(net.information_sets(X), _support(net, X))  # tight
    # Undeclared and unprobed, everything Def. 1 allows is assumed: correct, but looser sets and
    # a top-down pass for every order.
    loose = fs.Network(integrator_chain(4, 1), n=n, coupling=_spring_chain(n), validate=False)
    assert loose.stages == ("top-down", "top-down", "top-down", "parallel")
    S_loose = loose.information_sets(X)
    assert S_loose.sum() > net.information_sets(X).sum()
    assert not (net.information_sets(X) & ~S_loose).any()
    Z = net.state_to_flat(X)
    V = jnp.ones((n, 1))
    np.testing.assert_allclose(
        np.asarray(net.flat_to_state(Z, V)[1]), np.asarray(loose.flat_to_state(Z, V)[1]),
        atol=1e-12,
    )  # fmt: skip


def test_declared_structure_checked_against_pattern() -> None:
    with pytest.raises(fs.StructureError, match=r"reads\[2\] = \(3,\) excludes"):
        fs.Network(
            integrator_chain(4, 1), n=3,
            coupling=fs.Coupling(_spring_chain(3).delta, acts_on=(2,), reads={2: (3,)}),
        )  # fmt: skip


def _strong_reading_next(n: int, where: float | None = None) -> fs.Coupling:
    """Declared strong, but Δ^i_1 reads x^{i-1}_2 (order k+1), optionally only where |x_2| > c."""

    def delta(X: jax.Array, P: object) -> jax.Array:
        prev = jnp.concatenate([X[:1, 1], X[:-1, 1]], axis=0)
        term = 0.3 * jnp.tanh(prev) * (jnp.arange(n) > 0)[:, None]
        if where is not None:
            term = jnp.where(jnp.abs(prev) > where, term, 0.0)
        return jnp.stack([term, jnp.zeros_like(term)], axis=1)

    return fs.Coupling(delta, structure="strong", name="sneaky")


def test_large_networks_are_probed_by_sampled_rows() -> None:
    """N·r·m = 1200 > 1024: a sample of rows is differentiated, never skipped."""
    n = 600
    with pytest.raises(fs.StructureError, match=r"sneaky: declared 'strong', but Δ\^\d+_1"):
        fs.Network(integrator_chain(2, 1), n=n, coupling=_strong_reading_next(n))


def test_guard_catches_an_unprobed_violation() -> None:
    """validate=False: the structure is taken on trust, and the residual guard catches the lie."""
    n = 3
    net = fs.Network(integrator_chain(2, 1), n=n, coupling=_strong_reading_next(n), validate=False)
    X = jax.random.normal(jax.random.PRNGKey(1), net.state_shape)
    with pytest.raises(fs.StructureError, match=r"residual check failed at subsystem i=\d, order"):
        net.state_to_flat(X)
    quiet = fs.Network(
        integrator_chain(2, 1), n=n, coupling=_strong_reading_next(n), validate=False, guard=False
    )
    quiet.state_to_flat(X)  # the guard is what raised


def test_guard_catches_a_violation_outside_the_probes() -> None:
    """Δ reads x^{i-1}_2 only where |x_2| > 4: the probes pass, the run-time guard does not."""
    n = 3
    net = fs.Network(integrator_chain(2, 1), n=n, coupling=_strong_reading_next(n, where=4.0))
    calm = jax.random.normal(jax.random.PRNGKey(2), net.state_shape)
    net.state_to_flat(calm)
    wild = calm.at[0, 1, 0].set(6.0)
    with pytest.raises(fs.StructureError, match=r"residual check failed at subsystem i=1"):
        Z = net.state_to_flat(wild)
        net.flat_to_state(Z, jnp.zeros((n, 1)))


def test_inverse_right_only_where_sampled() -> None:
    # f̄_1 = x_2², h_1 = sqrt(w): an inverse only for x_2 > 0.
    def f1(x1: jax.Array, x2: jax.Array, p: object) -> jax.Array:
        return x2**2 + 0.1

    def h1(x1: jax.Array, w: jax.Array, p: object) -> jax.Array:
        return jnp.sqrt(w - 0.1)

    def f2(x1: jax.Array, x2: jax.Array, u: jax.Array, p: object) -> jax.Array:
        return u

    def h2(x1: jax.Array, x2: jax.Array, w: jax.Array, p: object) -> jax.Array:
        return w

    plain = fs.PureFeedbackSystem(2, 1, (f1, f2), (h1, h2), name="square")
    with pytest.raises(fs.StructureError, match=r"h_1 does not invert f̄_1 .*give PureFeedbackSys"
                       r"tem a sampler="):  # fmt: skip
        fs.Network(plain, n=2)

    def sampler(key: jax.Array, p: object) -> tuple[jax.Array, jax.Array]:
        x = jax.random.normal(key, (2, 1))
        return x.at[1].set(0.5 + jnp.abs(x[1])), jnp.zeros(1)

    sub = fs.PureFeedbackSystem(2, 1, (f1, f2), (h1, h2), name="square", sampler=sampler)
    net = fs.Network(sub, n=2)
    good = jnp.array([[[0.0], [1.0]], [[1.0], [2.0]]])
    net.state_to_flat(good)
    with pytest.raises(
        fs.StructureError, match=r"i=1, order k=1: Φ\(Λ\(X\)\) differs from X in x_2"
    ):
        net.state_to_flat(good.at[1, 1, 0].set(-2.0))


def test_heading_outside_atan2_range_is_caught() -> None:
    """The unicycle's h_1 returns θ in (−π, π]: a state at θ = 4 comes back off by 2π."""
    net = fs.Network(unicycle(), n=1)
    X = jnp.array([[[0.0, 0.0], [1.0, 4.0]]])
    with pytest.raises(fs.StructureError, match=r"subsystem i=0, order k=1"):
        net.state_to_flat(X)


@pytest.mark.parametrize(
    ("where", "make", "primitive"),
    [
        ("Δ_1 of coupling 'sorted'", "coupling", "sort"),
        ("f̄_1 of subsystem 'clipped' (order k=1)", "dynamics", "min"),
    ],
)
def test_jet_failures_name_the_culprit(where: str, make: str, primitive: str) -> None:
    if make == "coupling":

        def delta(X: jax.Array, P: object) -> jax.Array:
            s = jnp.sort(X[:, 0, 0])
            return jnp.zeros_like(X).at[:, 0, 0].add(0.1 * jnp.tanh(s))

        sub = integrator_chain(2, 1)
        cpl: fs.Coupling | None = fs.Coupling(delta, structure="strong", name="sorted")
    else:

        def f1(x1: jax.Array, x2: jax.Array, p: object) -> jax.Array:
            return x2 + jnp.clip(x1, -1.0, 1.0)

        def h1(x1: jax.Array, w: jax.Array, p: object) -> jax.Array:
            return w - jnp.clip(x1, -1.0, 1.0)

        sub = fs.PureFeedbackSystem(
            2, 1, (f1, lambda x1, x2, u, p: u), (h1, lambda x1, x2, w, p: w), name="clipped"
        )
        cpl = None
    with pytest.raises(fs.StructureError, match=rf"{re.escape(where)}.*primitive '{primitive}'"):
        fs.Network(sub, n=3, coupling=cpl)
