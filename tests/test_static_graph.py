"""A pairwise coupling on a declared static graph (``Coupling(pair=..., edges=...)``): a chain
where only j = i − 1 acts, written directly, against the same chain written densely."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs

N = 6
C = 0.7
R = 3  # strong chain: integrators of relative degree 3


def strong_pair(xj, xi, pj, pi):  # Δ^i_k = c tanh(x^j_k − x^i_k): reads order k only
    return C * jnp.tanh(xj - xi)


def strong_dense(X, P):
    D = C * jnp.tanh(X[:-1] - X[1:])
    return jnp.concatenate([jnp.zeros_like(X[:1]), D], axis=0)


def lower_pair(xj, xi, pj, pi):  # Δ^i_1 = c sin(x^j_2): order k+1 of j < i (Def. 1)
    return jnp.stack([C * jnp.sin(xj[1]), jnp.zeros_like(xi[1])])


def lower_dense(X, P):
    D = jnp.stack([C * jnp.sin(X[:-1, 1]), jnp.zeros_like(X[1:, 1])], axis=1)
    return jnp.concatenate([jnp.zeros_like(X[:1]), D], axis=0)


def _nets(kind: str) -> tuple[fs.Network, fs.Network]:
    if kind == "strong":
        sub = fs.systems.integrator_chain(R, 1)
        chain = fs.Coupling(pair=strong_pair, structure="strong", edges=fs.chain_edges,
                            name="chain")  # fmt: skip
        dense = fs.Coupling(strong_dense, structure="strong", name="dense chain")
    else:
        sub = fs.systems.integrator_chain(2, 1)
        chain = fs.Coupling(pair=lower_pair, edges=fs.chain_edges(N), name="chain")
        dense = fs.Coupling(lower_dense, name="dense chain")
    return fs.Network(sub, N, chain), fs.Network(sub, N, dense)


@pytest.fixture(scope="module", params=["strong", "lower"])
def nets(request: pytest.FixtureRequest) -> tuple[str, fs.Network, fs.Network]:
    return (request.param, *_nets(request.param))


def test_chain_edges() -> None:
    np.testing.assert_array_equal(fs.chain_edges(4), [[0, 1], [1, 2], [2, 3]])
    assert fs.chain_edges(1).shape == (0, 2)


def test_delta_equals_the_dense_chain(nets) -> None:
    _, net, dense = nets
    assert net.coupling.reads == dense.coupling.reads
    assert net.coupling.acts_on == dense.coupling.acts_on
    assert net.stages == dense.stages
    X = jax.random.normal(jax.random.PRNGKey(1), net.state_shape)
    np.testing.assert_allclose(net.coupling.eval(X), dense.coupling.eval(X), rtol=0, atol=1e-14)
    for i in range(N):
        np.testing.assert_allclose(
            net.coupling.eval_row(X, jnp.asarray(i)), dense.coupling.eval(X)[i], atol=1e-14
        )
    np.testing.assert_allclose(net.state_to_flat(X), dense.state_to_flat(X), atol=1e-12)
    # a masked sub-network (an alive mask) sums only over the declared edges among the alive
    alive = jnp.asarray([True, True, False, True, True, True])
    got = fs.model._sums.masked_delta(net.coupling, X, alive)
    want = jnp.where(alive[:-1, None, None], dense.coupling.eval(X)[1:], 0.0)
    np.testing.assert_allclose(got[1:], want, atol=1e-14)


def test_information_sets_are_tight(nets) -> None:
    kind, net, _ = nets
    X = jax.random.normal(jax.random.PRNGKey(2), net.state_shape)
    A = net.graph(X)
    np.testing.assert_array_equal(np.argwhere(A), fs.chain_edges(N))
    r = net.r
    if kind == "strong":  # S^i_k = {i − (k − 1), …, i}
        for k in range(1, r + 2):
            for i in range(N):
                assert net.information_set(i, k, X) == list(range(max(0, i - k + 1), i + 1))
        want = [1, 2, 3, 4, 4, 4]
    else:  # lower: Ψ^i needs every ancestor, {0, …, i}
        assert [net.information_set(i, r + 1, X) for i in range(N)] == [
            list(range(i + 1)) for i in range(N)
        ]
        want = [1, 2, 3, 4, 5, 6]
    assert fs.one_hop(net.coupling, r) is False
    lists = net.coupling.static_lists(N)
    assert lists.idx.shape == (N, 1)
    np.testing.assert_array_equal(lists.mask[:, 0], np.arange(N) > 0)
    cpl = net.coupling
    sizes, over = fs.information_set_sizes(lists.idx, lists.mask, r, cpl.read_map(r), cpl.structure)
    assert np.asarray(sizes).tolist() == want and not bool(over)


def test_one_hop_when_only_positions_are_read() -> None:
    def pull(xj, xi, pj, pi):  # acts on the top order, reads positions: one hop
        return jnp.stack([jnp.zeros(1), C * jnp.tanh(xj[0] - xi[0])])

    cpl = fs.Coupling(pair=pull, structure="strong", edges=fs.chain_edges, name="pull")
    net = fs.Network(fs.systems.integrator_chain(2, 1), N, cpl)
    assert fs.one_hop(net.coupling, 2) is True
    X = jax.random.normal(jax.random.PRNGKey(3), net.state_shape)
    assert [len(net.information_set(i, 3, X)) for i in range(N)] == [1, 2, 2, 2, 2, 2]


def _reference(net: fs.Network):
    def reference(t):
        phase = jnp.arange(N, dtype=jnp.float64)
        w = 2.0
        ks = jnp.arange(net.r + 1)
        # y = sin(w t + phase) and its derivatives, d^k/dt^k sin = w^k sin(· + k π/2)
        ys = (w**ks)[:, None] * jnp.sin(w * t + phase[None] + ks[:, None] * jnp.pi / 2)
        return ys[: net.r].T[..., None], ys[net.r][:, None]

    return reference


def test_closed_loop_matches_the_dense_chain(nets) -> None:
    kind, net, dense = nets
    reference = _reference(net)
    Z0, V0 = reference(0.0)
    x0 = net.flat_to_state(Z0 + 0.05, V0)[0]
    run = lambda model, **kw: fs.simulate(  # noqa: E731
        net, fs.FlatnessController(model, **kw), x0, reference, t1=1.0, dt=0.01
    )
    edges, dense_run = run(net), run(dense)
    assert edges.e_pos > 1e-6  # the initial offset is really tracked away
    assert abs(edges.e_pos - dense_run.e_pos) <= 1e-12
    per_agent = run(net, per_agent=True)
    assert abs(per_agent.e_pos - edges.e_pos) <= 1e-12
    want = np.mean([0, 1, 2, 3, 3, 3]) if kind == "strong" else np.mean(np.arange(N))
    assert edges.mean_comm_set == pytest.approx(want, abs=1e-12)
    assert edges.max_comm_set == (3 if kind == "strong" else N - 1)
    assert dense_run.mean_comm_set is None  # a dense coupling's sets are not counted


def test_agent_input_from_its_information_set(nets) -> None:
    _, net, _ = nets
    ctrl = fs.FlatnessController(net)
    X = jax.random.normal(jax.random.PRNGKey(4), net.state_shape)
    Z = net.state_to_flat(X)
    V = jax.random.normal(jax.random.PRNGKey(5), (N, 1))
    U = ctrl.inputs(Z, V)
    for i in range(N):
        members = net.information_set(i, net.r + 1, X)
        view = ctrl.view(i, members[::-1], Z, V, capacity=N)  # any order, padded
        np.testing.assert_allclose(ctrl.agent_input(view), U[i], atol=1e-12)
        x_view = view._replace(z=X[np.asarray(view.ids)])
        np.testing.assert_allclose(ctrl.agent_flat_state(x_view), Z[i], atol=1e-12)


OUT_OF_RANGE = r"chain: edge \(j=5, i=6\) is out of range 0\.\.5 \(N = 6\)"


@pytest.mark.parametrize(
    ("edges", "structure", "error", "match"),
    [
        (np.array([[0, 1], [5, 6]]), "strong", fs.ShapeError, OUT_OF_RANGE),
        (lambda n: np.array([[n - 1, n]]), "strong", fs.ShapeError, OUT_OF_RANGE),
        (np.array([[-1, 1]]), "strong", fs.ShapeError, r"\(j=-1, i=1\) is out of range"),
        (np.array([[0, 1], [2, 2]]), "strong", fs.ShapeError, r"edge \(j=2, i=2\) is a self-loop"),
        (np.array([[0, 1], [0, 1]]), "strong", fs.ShapeError, r"edge \(j=0, i=1\) is given twice"),
        (np.array([[0, 1], [3, 2]]), "lower", fs.StructureError, r"edge \(j=3, i=2\) has j > i"),
        (lambda n: np.array([[1, 0]]), "lower", fs.StructureError, r"edge \(j=1, i=0\) has j > i"),
        (np.array([0, 1]), "strong", fs.ShapeError, r"edges must be an integer \(E, 2\) array"),
        (np.array([[0.0, 1.0]]), "strong", fs.ShapeError, r"edges must be an integer \(E, 2\)"),
    ],
)  # fmt: skip
def test_bad_edges_are_named(edges, structure, error, match) -> None:
    sub = fs.systems.integrator_chain(2, 1)
    with pytest.raises(error, match=match):
        cpl = fs.Coupling(pair=lower_pair, structure=structure, edges=edges, name="chain")
        fs.Network(sub, N, cpl, validate=False)


def test_j_after_i_is_fine_for_a_strong_chain() -> None:
    cpl = fs.Coupling(pair=strong_pair, structure="strong", edges=[[1, 0]], name="back")
    net = fs.Network(fs.systems.integrator_chain(R, 1), 2, cpl)
    X = jax.random.normal(jax.random.PRNGKey(6), net.state_shape)
    np.testing.assert_allclose(net.coupling.eval(X)[0], strong_pair(X[1], X[0], {}, {}))
    np.testing.assert_array_equal(net.coupling.eval(X)[1], 0.0)


def test_edges_exclude_other_forms() -> None:
    cells = fs.CellList(lower=(-1.0,), upper=(1.0,))
    with pytest.raises(fs.ShapeError, match=r"chain: give edges= or neighbours=, not both"):
        fs.Coupling(pair=lower_pair, edges=fs.chain_edges, neighbours=cells, name="chain")
    with pytest.raises(fs.ShapeError, match=r"chain: give edges= or graph=, not both"):
        fs.Coupling(pair=lower_pair, edges=fs.chain_edges, graph=lambda X, P: None, name="chain")
    with pytest.raises(fs.ShapeError, match=r"need the pairwise form pair="):
        fs.Coupling(lower_dense, edges=fs.chain_edges)
    with pytest.raises(fs.ShapeError, match=r"chain: edges must take 1 positional arguments"):
        fs.Coupling(pair=lower_pair, edges=lambda: None, name="chain")


def test_a_flights_members_on_a_declared_graph(nets) -> None:
    """The runtime's member sets of a declared chain are its ancestors (Corollary 1), read at
    the members' own slots, never everyone."""
    from flatswarm.runtime._membership import member_sets

    _, net, _ = nets
    ctl = fs.FlatnessController(net)
    X = jax.random.normal(jax.random.PRNGKey(2), net.state_shape)
    ids, counts = member_sets(ctl, fs.one_hop(net.coupling, net.r), N, X, jnp.ones(N, bool))
    assert np.asarray(counts).tolist() == [1, 2, 3, 4, 5, 6]
    for i in range(N):
        assert sorted(set(np.asarray(ids[i]).tolist())) == list(range(i + 1))
