"""Corollaries 1–2: the flat map's sparsity follows the coupling graph."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from conftest import stacked_state
from flatswarm.systems import downwash_coupling, planar_quadrotor, random_network


def support(net: fs.Network, Z: jnp.ndarray, V: jnp.ndarray) -> np.ndarray:
    """sup[k-1, i, j]: Φ^i_k has a nonzero derivative with respect to subsystem j's flat data."""

    def full(Z: jnp.ndarray, V: jnp.ndarray) -> jnp.ndarray:
        X, U = net.pure_flat_to_state(Z, V)
        return jnp.concatenate([X, U[:, None]], axis=1)  # (N, r+1, m)

    JZ, JV = jax.jacfwd(full, argnums=(0, 1))(Z, V)
    s = (np.abs(np.asarray(JZ)).sum(axis=(2, 4, 5)) + np.abs(np.asarray(JV)).sum(axis=(2, 4))) != 0
    return s.transpose(1, 0, 2)


@pytest.mark.parametrize("structure", ["lower", "strong"])
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_support_equals_information_sets(structure: str, seed: int) -> None:
    N, r, m = 6, 3, 2
    net = random_network(seed, n=N, relative_degree=r, block_dim=m, structure=structure,
                         density=0.3)  # fmt: skip
    X = jax.random.normal(jax.random.PRNGKey(seed), net.state_shape)
    Z = net.state_to_flat(X)
    V = 0.1 * jnp.ones((N, m))
    S = net.information_sets(X)
    sup = support(net, Z, V)
    np.testing.assert_array_equal(sup, S)  # generic coupling: the sets are tight
    A = net.graph(X)
    anc = fs.ancestors(A)
    for k in range(1, r + 2):
        bound = anc if structure == "lower" else fs.k_hop(A, k - 1)
        assert not (sup[k - 1] & ~bound).any(), f"order {k} leaves its corollary's bound"
        for i in range(N):
            assert net.information_set(i, k, X) == np.flatnonzero(S[k - 1, i]).tolist()


def test_strong_sets_are_k_hop_for_full_coupling() -> None:
    N, r = 5, 3
    net = random_network(3, n=N, relative_degree=r, block_dim=1, structure="strong", density=0.4)
    X = jax.random.normal(jax.random.PRNGKey(0), net.state_shape)
    A = net.graph(X)
    for k in range(1, r + 2):
        expect = [row for row in (np.flatnonzero(r_).tolist() for r_ in fs.k_hop(A, k - 1))]
        assert [net.information_set(i, k, X) for i in range(N)] == expect
        assert net.k_hop(X, k - 1) == expect


def test_derived_graph_equals_declared() -> None:
    net = random_network(2, n=5, relative_degree=3, block_dim=2, structure="lower", density=0.4)
    X = jax.random.normal(jax.random.PRNGKey(1), net.state_shape)
    assert net.coupling is not None
    derived = fs.Coupling(net.coupling.delta, structure="lower").adjacency(X)
    np.testing.assert_array_equal(derived, net.graph(X))


def test_quadrotor_sets() -> None:
    N = 4
    quad = planar_quadrotor()
    X = stacked_state(N, seed=2)
    exact = fs.Network(quad, n=N, coupling=downwash_coupling())
    # Exact downwash: everyone above is an ancestor; positions and velocities stay local.
    assert [exact.information_set(i, 5, X) for i in range(N)] == [
        list(range(i + 1)) for i in range(N)
    ]
    assert [exact.information_set(i, 2, X) for i in range(N)] == [[i] for i in range(N)]
    assert exact.ancestors(X) == [list(range(i + 1)) for i in range(N)]
    # Approximate: one hop inside the cut-off box only.
    X = X.at[:, 0, 0].set(jnp.array([0.0, 2.0, 0.1, 2.1]))
    approx = fs.Network(quad, n=N, coupling=downwash_coupling(mode="approximate"))
    A = approx.graph(X)
    assert A.astype(int).tolist() == [[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]]
    assert [approx.information_set(i, 5, X) for i in range(N)] == [[0], [1], [0, 2], [1, 3]]
    sup = support(approx, approx.state_to_flat(X), jnp.ones((N, 2)))
    np.testing.assert_array_equal(sup, approx.information_sets(X))


def test_graph_helpers() -> None:
    A = np.zeros((4, 4), dtype=bool)
    A[0, 1] = A[1, 2] = A[2, 3] = True  # chain 0 -> 1 -> 2 -> 3
    assert np.flatnonzero(fs.k_hop(A, 1)[3]).tolist() == [2, 3]
    assert np.flatnonzero(fs.k_hop(A, 2)[3]).tolist() == [1, 2, 3]
    assert np.flatnonzero(fs.ancestors(A)[3]).tolist() == [0, 1, 2, 3]
    assert np.flatnonzero(fs.ancestors(A)[0]).tolist() == [0]
    with pytest.raises(ValueError, match="k must be >= 0"):
        fs.k_hop(A, -1)


def test_graph_as_edge_list() -> None:
    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:  # 0 -> 1 -> 2 chain on order 1
        push = jnp.concatenate([jnp.zeros((1, 1)), jnp.tanh(X[:-1, 0])], axis=0)
        return jnp.stack([push, jnp.zeros_like(push)], axis=1)

    from flatswarm.systems import integrator_chain

    edges = fs.Coupling(delta, structure="strong", graph=lambda X, P: jnp.array([[0, 1], [1, 2]]))
    net = fs.Network(integrator_chain(2, 1), n=3, coupling=edges)
    X = jnp.ones((3, 2, 1))
    assert net.graph(X).astype(int).tolist() == [[0, 1, 0], [0, 0, 1], [0, 0, 0]]
    # Inferred structure: Δ acts on order 1 only and reads positions, so Ψ^2 needs vehicle 1's
    # flat data alone; declaring every order acting (the conservative default) also pulls in 0.
    assert net.inferred == ("acts_on", "reads")
    assert net.information_set(2, 3, X) == [1, 2]
    wide = fs.Coupling(delta, structure="strong", acts_on=(1, 2), reads={1: (1,), 2: (1, 2)},
                       graph=lambda X, P: jnp.array([[0, 1], [1, 2]]))  # fmt: skip
    assert fs.Network(integrator_chain(2, 1), n=3, coupling=wide).information_set(2, 3, X) == [
        0, 1, 2,
    ]  # fmt: skip
    missing = fs.Coupling(delta, structure="strong", graph=lambda X, P: jnp.array([[0, 1]]))
    with pytest.raises(fs.StructureError, match=r"lacks edge \(j=1, i=2\)"):
        fs.Network(integrator_chain(2, 1), n=3, coupling=missing)
    wrong = fs.Coupling(delta, structure="strong", graph=lambda X, P: jnp.zeros((3, 3)))
    with pytest.raises(fs.ShapeError, match=r"boolean \(N, N\) adjacency or integer \(E, 2\)"):
        fs.Network(integrator_chain(2, 1), n=3, coupling=wrong)


def test_graph_sees_vanishing_first_derivative() -> None:
    """Δ^1_1 = (x^0_1)² has zero Jacobian at x^0_1 = 0, yet Ψ^1 depends on y^0 (second order)."""
    from flatswarm.systems import integrator_chain

    def delta(X: jnp.ndarray, P: object) -> jnp.ndarray:
        d = jnp.stack([jnp.zeros(()), X[0, 0, 0] ** 2])[:, None]
        return jnp.stack([d, jnp.zeros_like(d)], axis=1)

    net = fs.Network(integrator_chain(2, 1), n=2, coupling=fs.Coupling(delta, structure="strong"))
    X = jnp.zeros((2, 2, 1)).at[0, 1, 0].set(1.0)
    assert net.graph(X).astype(int).tolist() == [[0, 1], [0, 0]]
    assert net.information_set(1, 3, X) == [0, 1]
    sup = support(net, net.state_to_flat(X), jnp.zeros((2, 1)))
    assert sup[2, 1, 0]  # Ψ^1 does read vehicle 0 here


@pytest.mark.parametrize("mode", ["exact", pytest.param("approximate", marks=pytest.mark.slow)])
def test_quadrotor_sets_with_torque_are_tight(mode: str) -> None:
    """With the drag torque too, each set equals the Jacobian support (reads: p and T)."""
    N = 5
    X = stacked_state(N, seed=4).at[:, 0, 0].set(jnp.array([0.0, 0.1, 0.2, 0.1, 0.3]))
    cpl = downwash_coupling(mode=mode, torque=True)  # type: ignore[arg-type]
    net = fs.Network(planar_quadrotor(), n=N, coupling=cpl)
    sup = support(net, net.state_to_flat(X), 0.1 * jnp.ones((N, 2)))
    np.testing.assert_array_equal(sup, net.information_sets(X))
    if mode == "approximate":
        for i in range(N):  # Ψ^i needs the 1-hop in-neighbours only
            assert net.information_set(i, 5, X) == sorted({i, *np.flatnonzero(net.graph(X)[:, i])})
