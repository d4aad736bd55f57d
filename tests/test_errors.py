"""Every bad input of the core's contract gets one clear error."""

from __future__ import annotations

import re
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from conftest import stacked_state
from flatswarm.systems import (
    downwash_coupling,
    integrator_chain,
    load_quadrotor_params,
    planar_quadrotor,
    random_coupling,
    unicycle,
)


@pytest.fixture(scope="module")
def qnet() -> fs.Network:
    return fs.Network(planar_quadrotor(), n=3, coupling=downwash_coupling())


def test_wrong_shapes(qnet: fs.Network) -> None:
    with pytest.raises(fs.ShapeError, match=r"X must have shape \(3, 4, 2\), got \(3, 4\)"):
        qnet.state_to_flat(jnp.zeros((3, 4)))
    Z = qnet.state_to_flat(stacked_state(3))
    with pytest.raises(fs.ShapeError, match=r"V must have shape \(3, 2\)"):
        qnet.flat_to_state(Z, jnp.zeros((2, 2)))
    with pytest.raises(fs.ShapeError, match=r"k must be an order in 1..5"):
        qnet.information_set(0, 6, stacked_state(3))
    with pytest.raises(fs.ShapeError, match=r"i must be a subsystem index in 0..2"):
        qnet.information_set(3, 1, stacked_state(3))


def test_non_finite_input(qnet: fs.Network) -> None:
    Z = np.asarray(qnet.state_to_flat(stacked_state(3))).copy()
    Z[1, 2, 0] = np.nan
    with pytest.raises(fs.NonFiniteError, match=r"Z has a non-finite value at index \(1, 2, 0\)"):
        qnet.flat_to_state(Z, jnp.zeros((3, 2)))


def test_singular_flat_point_named(qnet: fs.Network) -> None:
    """Free fall of vehicle 0 (a = −g e2): T = 0, so D_x3 f̄_2 is singular at i=0, k=2."""
    Z = np.asarray(qnet.state_to_flat(stacked_state(3))).copy()
    Z[0, 2] = [0.0, -9.81]
    Z[0, 3] = 0.0
    with pytest.raises(fs.SingularityError, match=r"subsystem i=0, order k=2"):
        qnet.flat_to_state(Z, jnp.zeros((3, 2)))


def test_subsystem_regularity_check() -> None:
    uni = unicycle()
    uni.check_regularity(jnp.array([[0.0, 0.0], [1.0, 0.3]]), jnp.zeros(2))
    with pytest.raises(fs.SingularityError, match=r"order k=1: D_x2 f̄_1 is singular"):
        uni.check_regularity(jnp.array([[0.0, 0.0], [0.0, 0.3]]), jnp.zeros(2))
    quad = planar_quadrotor()
    x = jnp.array([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])  # T = 0
    with pytest.raises(fs.SingularityError, match=r"order k=2"):
        quad.check_regularity(x, jnp.zeros(2))
    net = fs.Network(uni, n=2)
    X = jnp.array([[[0.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 0.0]]])
    with pytest.raises(fs.SingularityError, match=r"subsystem i=1, order k=1"):
        net.check_regularity(X, jnp.zeros((2, 2)))


def test_inverse_check() -> None:
    quad = planar_quadrotor()
    x = jnp.array([[0.0, 1.0], [0.1, 0.0], [9.0, 0.2], [0.1, 0.3]])
    quad.check_inverses(x, jnp.array([0.5, 0.1]))
    bad = fs.PureFeedbackSystem(
        relative_degree=1, block_dim=1, dynamics=(lambda x, u, p: 2.0 * u,),
        inverses=(lambda x, w, p: w,),  # wrong: should be w / 2
    )  # fmt: skip
    with pytest.raises(fs.StructureError, match=r"h_1 does not invert f̄_1 at order k=1"):
        bad.check_inverses(jnp.zeros((1, 1)), jnp.ones(1))
    with pytest.raises(fs.StructureError, match=r"Assumption 2 fails: h_1"):
        fs.Network(bad, n=2)  # checked at construction, at sampled points
    wrong_shape = fs.PureFeedbackSystem(
        relative_degree=2, block_dim=2, dynamics=(lambda x1, x2, p: x2[:1], lambda x1, x2, u, p: u),
        inverses=(lambda x1, w, p: w, lambda x1, x2, w, p: w),
    )  # fmt: skip
    with pytest.raises(fs.ShapeError, match=r"dynamics\[0\] \(f̄_1\) must return shape \(m,\)"):
        fs.Network(wrong_shape, n=2)


def test_broken_structure_named() -> None:
    """A lower-triangular coupling declared strong is rejected, naming i, k, j and the order."""
    lower = random_coupling(0, 4, 3, 1, "lower", density=1.0)
    fake = fs.Coupling(lower.delta, structure="strong", name="fake")
    with pytest.raises(
        fs.StructureError,
        match=r"declared 'strong', but Δ\^\d_\d \(subsystem i=\d, order k=\d\) depends on "
        r"subsystem j=\d, substate order \d",
    ):
        fs.Network(integrator_chain(3, 1), n=4, coupling=fake)


def test_acyclicity_violation_named() -> None:
    """Same-order dependence on a later subsystem (j > i) breaks Def. 1."""

    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        # Δ^0_1 reads x^1_2: order k+1 of a subsystem with a larger index.
        return jnp.zeros_like(X).at[0, 0].set(jnp.sin(X[1, 1]))

    with pytest.raises(
        fs.StructureError, match=r"Δ\^0_1 \(subsystem i=0, order k=1\) depends on subsystem j=1, "
        r"substate order 2"
    ):  # fmt: skip
        fs.Network(integrator_chain(2, 1), n=2, coupling=fs.Coupling(delta, structure="lower"))


def test_acts_on_and_graph_checked() -> None:
    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        return jnp.zeros_like(X).at[1, 1].set(jnp.tanh(X[0, 0]))  # acts on order 2

    with pytest.raises(fs.StructureError, match=r"acts_on=\(1,\) excludes order 2"):
        fs.Network(integrator_chain(2, 1), n=2, coupling=fs.Coupling(delta, acts_on=(1,)))
    no_edges = fs.Coupling(delta, graph=lambda X, P: jnp.zeros((2, 2), bool))
    with pytest.raises(fs.StructureError, match=r"graph\(X, P\) lacks edge \(j=0, i=1\)"):
        fs.Network(integrator_chain(2, 1), n=2, coupling=no_edges)
    wrong_row = fs.Coupling(delta, row=lambda X, i, P: jnp.zeros((2, 1)))
    with pytest.raises(fs.StructureError, match=r"row\(X, i, P\) differs from delta\(X, P\)\[i\]"):
        fs.Network(integrator_chain(2, 1), n=2, coupling=wrong_row)


def test_bad_construction() -> None:
    with pytest.raises(fs.ShapeError, match=r"n \(number of subsystems\) must be an integer >= 1"):
        fs.Network(integrator_chain(2), n=0)
    chain = integrator_chain(2)
    with pytest.raises(fs.ShapeError, match=r"inverses must hold r = 2 callables"):
        fs.PureFeedbackSystem(
            relative_degree=2, block_dim=1, dynamics=chain.dynamics, inverses=chain.inverses[:1]
        )
    with pytest.raises(fs.StructureError, match=r"structure must be one of"):
        fs.Coupling(lambda X, P: X, structure="upper")  # type: ignore[arg-type]
    with pytest.raises(fs.ShapeError, match=r"delta\(X, P\) must return shape"):
        fs.Network(integrator_chain(2), n=2, coupling=fs.Coupling(lambda X, P: X[:, :1]))
    with pytest.raises(fs.FlatswarmError, match=r"parameter mass must be positive"):
        load_quadrotor_params(mass=-1.0)
    with pytest.raises(fs.FlatswarmError, match=r"unknown quadrotor parameter\(s\): wings"):
        load_quadrotor_params(wings=2.0)


def test_non_finite_coupling_named() -> None:
    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        return jnp.zeros_like(X).at[1, 0].set(jnp.log(-jnp.abs(X[0, 0]) - 1.0))

    with pytest.raises(fs.NonFiniteError, match=r"non-finite at subsystem i=1, order k=1"):
        fs.Network(integrator_chain(2, 1), n=2, coupling=fs.Coupling(delta))


def test_nan_output_is_raised_not_returned() -> None:
    """A map that yields NaN at the evaluation point raises, naming subsystem and order."""
    sub = fs.PureFeedbackSystem(
        relative_degree=1, block_dim=1, dynamics=(lambda x, u, p: u,),
        inverses=(lambda x, w, p: jnp.sqrt(w - 1.0),),
    )  # fmt: skip
    net = fs.Network(sub, n=2, validate=False)  # h_1 is no inverse; construction would say so
    with pytest.raises(fs.FlatswarmError, match=r"subsystem i=1"):
        net.flat_to_state(jnp.zeros((2, 1, 1)), jnp.array([[2.0], [0.0]]))
    assert jax.numpy.zeros(1).dtype == jnp.float64


def test_non_finite_state_and_virtual_input(qnet: fs.Network) -> None:
    X = np.asarray(stacked_state(3)).copy()
    X[2, 1, 1] = np.inf
    with pytest.raises(fs.NonFiniteError, match=r"X has a non-finite value at index \(2, 1, 1\)"):
        qnet.state_to_flat(X)
    Z = qnet.state_to_flat(stacked_state(3))
    with pytest.raises(fs.NonFiniteError, match=r"V has a non-finite value at index \(0, 1\)"):
        qnet.flat_to_state(Z, jnp.array([[0.0, np.nan], [0.0, 0.0], [0.0, 0.0]]))


def test_altitude_order_outside_domain(qnet: fs.Network) -> None:
    """Vehicle 1 above vehicle 0 breaks the exact model's order: raise, never a wrong answer."""
    X = np.asarray(stacked_state(3)).copy()
    X[1, 0, 1] = X[0, 0, 1] + 0.3
    with pytest.raises(fs.SingularityError, match=r"subsystem j=1 acts on subsystem i=0 but comes"):
        qnet.state_to_flat(X)
    Z = np.asarray(qnet.state_to_flat(stacked_state(3))).copy()
    Z[2, 0, 1] = Z[1, 0, 1]  # equal altitudes inside the footprint: F_D singular
    Z[2, 0, 0] = Z[1, 0, 0] + 0.05
    with pytest.raises(fs.SingularityError, match=r"subsystem i=[12] is outside the domain"):
        qnet.flat_to_state(Z, jnp.zeros((3, 2)))


def test_jet_incompatible_operation_named() -> None:
    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        return jnp.zeros_like(X).at[1, 1].set(jnp.tanh(X[0, 0, 0]))

    with pytest.raises(
        fs.StructureError,
        match=r"Δ_2 of coupling .*\(order k=2\) cannot be propagated .*primitive 'scatter'.*"
        r"\.at\[i\]\.add",
    ):
        fs.Network(integrator_chain(2, 1), n=2, coupling=fs.Coupling(delta, structure="strong"))


def test_placeholders_keep_valid_couplings_finite() -> None:
    """Δ^i_1 = Σ_{j<i} 0.1 / x^j_2 is finite wherever x_2 ≠ 0; the top-down pass must be too."""
    L = jnp.asarray(np.triu(np.ones((3, 3)), k=1))

    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        d1 = L.T @ (0.1 / X[:, 1])
        return jnp.stack([d1, jnp.zeros_like(d1)], axis=1)

    X = jnp.array([[[0.1], [1.0]], [[0.2], [2.0]], [[-0.3], [1.5]]])
    net = fs.Network(integrator_chain(2, 1), n=3, coupling=fs.Coupling(delta), validate=False)
    X2, _ = net.flat_to_state(net.state_to_flat(X), jnp.ones((3, 1)))
    np.testing.assert_allclose(np.asarray(X2), np.asarray(X), atol=1e-12)


_F = (lambda x1, x2, p: x2, lambda x1, x2, u, p: u)
_H = (lambda x1, w, p: w, lambda x1, x2, w, p: w)


@pytest.mark.parametrize(
    ("make", "named"),
    [
        (
            lambda: fs.PureFeedbackSystem(2, 1, (_F[0], lambda x1, x2, u: u), _H, name="cart"),
            "cart: dynamics[1] (f_2) must take 4 positional arguments, f_2(x_1, x_2, u, p) "
            "(the parameters come last, always; {} when there are none), but its signature is "
            "(x1, x2, u)",
        ),
        (
            lambda: fs.PureFeedbackSystem(2, 1, _F, (lambda x1, w: w, _H[1]), name="cart"),
            "cart: inverses[0] (h_1) must take 3 positional arguments, h_1(x_1, w, p)",
        ),
        (
            lambda: fs.PureFeedbackSystem(2, 1, _F, _H, name="cart", region=lambda x, u: True),
            "cart: region must take 3 positional arguments, region(x, u, p)",
        ),
        (
            lambda: fs.PureFeedbackSystem(2, 1, _F, _H, name="cart", sampler=lambda key: None),
            "cart: sampler must take 2 positional arguments, sampler(key, p)",
        ),
        (
            lambda: fs.Coupling(pair=lambda xj, xi: xj, name="spring"),
            "spring: pair must take 4 positional arguments, pair(x_j, x_i, p_j, p_i) (the "
            "parameters come last, always; {} when there are none), but its signature is (xj, xi)",
        ),
        (
            lambda: fs.Coupling(delta=lambda X: X, name="dense"),
            "dense: delta must take 2 positional arguments, delta(X, P)",
        ),
        (
            lambda: fs.Coupling(delta=lambda X, P: X, row=lambda X, i: X[i], name="dense"),
            "dense: row must take 3 positional arguments, row(X, i, P)",
        ),
        (
            lambda: fs.Coupling(pair=lambda xj, xi, pj, pi: xj, order=lambda y: -y[1], name="dw"),
            "dw: order must take 2 positional arguments, order(y_i, p_i) (the parameters come "
            "last, always; {} when there are none), but its signature is (y)",
        ),
    ],
    ids=["f_k", "h_k", "region", "sampler", "pair", "delta", "row", "order"],
)
def test_map_without_params_named_at_construction(make: Any, named: str) -> None:
    """A map written without the trailing parameters is one ShapeError naming it, at once."""
    with pytest.raises(fs.ShapeError, match=re.escape(named)):
        make()


def test_a_map_taking_params_by_default_or_by_star_is_accepted() -> None:
    """Only the positional count is checked: ``*args`` and a defaulted ``p`` both bind."""

    def shift(*args: jnp.ndarray) -> jnp.ndarray:
        return args[-2]  # the last block: the parameters come after it

    sub = fs.PureFeedbackSystem(2, 1, (shift, shift), (shift, shift), name="star",
                                region=lambda x, u, p=None: True)  # fmt: skip
    net = fs.Network(sub, n=2)
    Z = jnp.arange(4.0).reshape(2, 2, 1)
    X, U = net.flat_to_state(Z, jnp.ones((2, 1)))
    np.testing.assert_allclose(np.asarray(X), np.asarray(Z))
    np.testing.assert_allclose(np.asarray(U), 1.0)


def test_uses_params_is_gone() -> None:
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'uses_params'"):
        fs.Coupling(delta=lambda X, P: X, uses_params=True)  # type: ignore[call-arg]
