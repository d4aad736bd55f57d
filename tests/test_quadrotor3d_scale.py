"""3D downwash at swarm scale: a tapered reach, neighbour lists over positions (not yaw), the
altitude order, and the 3D crossing above the all-pairs size."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm import CellList, FlatswarmError
from flatswarm.experiments import Scenario, simulate
from flatswarm.neighbours._cells import all_others
from flatswarm.systems import (
    downwash3d_coupling,
    downwash3d_tail_bound,
    load_quadrotor3d_params,
    quadrotor3d,
    vehicle3d_params,
)

P3 = load_quadrotor3d_params()
REACH = (2.0, 3.0)


def _swarm(n: int, seed: int = 0) -> jax.Array:
    """n vehicles scattered over 6 × 6 × 0.04·n m, yaw anywhere in ±20 rad, tilted and off
    hover: what a list must not be fooled by."""
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    X = downwash3d_coupling(P3).sampler(k1, n, {})  # type: ignore[misc]
    xy = 6.0 * jax.random.uniform(k2, (n, 2))
    return (
        X.at[:, 0, :2]
        .set(xy)
        .at[:, 0, 2]
        .set(0.04 * jnp.arange(n)[::-1] + 0.5)
        .at[:, 0, 3]
        .set(jnp.linspace(-20.0, 20.0, n))
    )


def test_cell_list_boxes_only_its_axes() -> None:
    """A box over (x, y, z) finds the same pairs whatever the fourth coordinate holds, and a
    bad axes tuple is named."""
    Y = np.asarray(_swarm(120)[:, 0])
    box = dict(lower=(-1.0, -1.0, 0.0), upper=(1.0, 1.0, 2.0), capacity=64, cell_capacity=64)
    boxed = jax.jit(CellList(**box, axes=(0, 1, 2)))
    on3 = boxed(Y)
    plain = jax.jit(CellList(**box))(Y[:, :3])
    assert np.array_equal(np.asarray(on3.counts), np.asarray(plain.counts))
    assert np.array_equal(np.asarray(on3.idx), np.asarray(plain.idx))
    assert int(np.asarray(on3.counts).sum()) > 20  # the box holds pairs: the test can fail
    Y2 = Y.copy()
    Y2[:, 3] += 1e3  # a yaw wound far round changes nothing
    assert np.array_equal(np.asarray(boxed(Y2).idx), np.asarray(on3.idx))
    with pytest.raises(FlatswarmError, match="axes must be 3 distinct"):
        CellList(**box, axes=(0, 1, 1))
    with pytest.raises(FlatswarmError, match="boxes coordinates"):
        CellList(**box, axes=(0, 1, 5))(Y)


@pytest.mark.parametrize(
    "mode", ["exact", pytest.param("approximate", marks=pytest.mark.slow)]
)  # the second only for make test-all: the same list, another box
def test_neighbour_sums_equal_the_all_pairs_sum(mode: str) -> None:
    """Δ summed over the 3D cell list equals the same coupling summed over all pairs."""
    n = 160
    X = _swarm(n, seed=1)
    P = vehicle3d_params(P3, n)
    kw = {"reach": REACH} if mode == "exact" else {"cutoff": (1.0, 2.5)}
    full = downwash3d_coupling(P3, mode=mode, **kw)
    lst = downwash3d_coupling(P3, mode=mode, capacity=64, cell_capacity=64, **kw)
    nb = jax.jit(lst.neighbours)(X[:, 0])  # type: ignore[arg-type]
    assert int(jnp.max(nb.counts)) <= 64 and int(nb.occupancy) <= 64
    a = np.asarray(jax.jit(full.eval)(X, P, all_others(n)))
    b = np.asarray(jax.jit(lst.eval)(X, P, nb))
    assert np.abs(a).max() > 1e-2  # vehicles do push each other here
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-14)
    # the singular set is found on the lists too: 1 just below 0, 3 just above 2, in the footprint
    Xs = X.at[1, 0, :3].set(X[0, 0, :3] + jnp.array([0.1, 0.0, -5e-4]))
    Xs = Xs.at[3, 0, :3].set(X[2, 0, :3] + jnp.array([0.0, -0.2, 5e-4]))
    ok_all = np.asarray(jax.jit(full.in_domain)(Xs, P, all_others(n)))
    nbs = jax.jit(lst.neighbours)(Xs[:, 0])  # type: ignore[arg-type]
    ok_lst = np.asarray(jax.jit(lst.in_domain)(Xs, P, nbs))
    assert not ok_all[:4].all() and np.array_equal(ok_lst, ok_all)


def test_truncated_force_is_the_full_one_inside_and_bounded_outside() -> None:
    """Pair by pair: within (R_h − taper, R_z − taper) the tapered plant's force is the full
    downwash, beyond the reach it is zero, and what it drops is at most downwash3d_tail_bound."""
    n = 160
    X = _swarm(n, seed=2)
    P = vehicle3d_params(P3, n)
    full, cut = downwash3d_coupling(P3), downwash3d_coupling(P3, reach=REACH)
    j, i = (a.reshape(-1) for a in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))

    Pj = jax.tree.map(jnp.asarray, P)

    def forces(cpl: fs.Coupling) -> np.ndarray:
        def one(a: jax.Array, b: jax.Array) -> jax.Array:
            pa, pb = (jax.tree.map(lambda v, k=k: v[k], Pj) for k in (a, b))
            return cpl.pair(X[a], X[b], pa, pb)[1, 2] * pb["mass"]  # type: ignore[misc]

        return np.asarray(jax.jit(jax.vmap(one))(j, i))

    f_full, f_cut = forces(full), forces(cut)
    d = np.asarray(X[j, 0, :3] - X[i, 0, :3])
    rho, dz = np.hypot(d[:, 0], d[:, 1]), d[:, 2]
    inside = (dz > 0) & (rho < REACH[0] - 0.5) & (dz < REACH[1] - 0.5)
    beyond = (dz > 0) & ((rho >= REACH[0]) | (dz >= REACH[1]))
    taper = (dz > 0) & ~inside & ~beyond
    assert inside.sum() > 50 and beyond.sum() > 50 and taper.sum() > 50
    np.testing.assert_array_equal(f_cut[inside], f_full[inside])
    assert np.all(f_cut[beyond] == 0.0) and np.all(f_cut[dz <= 0] == 0.0)
    bound = downwash3d_tail_bound(P3, REACH, thrust=float(np.asarray(X[:, 2, 0]).max()), taper=0.5)
    dropped = np.abs(f_full - f_cut)
    assert dropped.max() <= bound and dropped[taper].max() > 1e-3 * bound  # the bound is tested


def test_flat_maps_on_lists_equal_all_pairs() -> None:
    """Φ/Ψ and Λ of the exact truncated network over its neighbour lists equal the same
    network over all pairs (a stack of 12 under each other's wake)."""
    n = 12
    X = _swarm(n, seed=3)
    X = X.at[:, 0, :2].set(0.3 * X[:, 0, :2])  # close: everyone in someone's wake
    P = vehicle3d_params(P3, n)
    nets = [
        fs.Network(quadrotor3d(P3), n=n, params=P, validate=False,
                   coupling=downwash3d_coupling(P3, reach=REACH, nodes=16, **kw))
        for kw in ({}, {"capacity": 16, "cell_capacity": 16})
    ]  # fmt: skip
    V = jax.random.normal(jax.random.PRNGKey(0), (n, 4))
    Z0, V0 = nets[0].pure_state_to_flat(X, V)
    Z1, V1 = nets[1].pure_state_to_flat(X, V)
    np.testing.assert_allclose(np.asarray(Z1), np.asarray(Z0), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(V1), np.asarray(V0), rtol=1e-13, atol=1e-13)
    X0, U0 = nets[0].pure_flat_to_state(Z0, V0)
    X1, U1 = nets[1].pure_flat_to_state(Z0, V0)
    np.testing.assert_allclose(np.asarray(X1), np.asarray(X0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(U1), np.asarray(U0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(X0), np.asarray(X), rtol=1e-9, atol=1e-9)


def test_altitude_order_is_the_permuted_index_order() -> None:
    """With ``ordering="altitude"`` the renumbered network's flat map is the index-ordered
    network's, renumbered (Theorem 2 in the state's order)."""
    n = 4
    X = (
        _swarm(n, seed=4)
        .at[:, 0, :2]
        .set(jnp.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.1, 0.1]]))
    )
    P = vehicle3d_params(P3, n)
    idx = fs.Network(quadrotor3d(P3), n=n, params=P, validate=False,
                     coupling=downwash3d_coupling(P3, nodes=16))  # fmt: skip
    perm = np.array([2, 0, 3, 1])
    Pp = {k: np.asarray(v)[perm] for k, v in P.items()}
    alt = fs.Network(quadrotor3d(P3), n=n, params=Pp, validate=False,
                     coupling=downwash3d_coupling(P3, nodes=16, ordering="altitude"))  # fmt: skip
    assert alt.coupling is not None and "altitude order" in alt.coupling.name
    Z, V = idx.pure_state_to_flat(X, jnp.zeros((n, 4)))
    np.testing.assert_array_equal(np.asarray(alt.coupling.permutation(Z[perm, 0])), [1, 3, 0, 2])
    X1, U1 = idx.pure_flat_to_state(Z, V)
    X2, U2 = alt.pure_flat_to_state(Z[perm], V[perm])
    np.testing.assert_allclose(np.asarray(X2), np.asarray(X1)[perm], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(U2), np.asarray(U1)[perm], rtol=1e-12, atol=1e-12)


def test_bad_scale_options_are_named() -> None:
    with pytest.raises(FlatswarmError, match="no finite range: give reach"):
        downwash3d_coupling(P3, capacity=8)
    with pytest.raises(FlatswarmError, match="reach must exceed"):
        downwash3d_coupling(P3, reach=(0.6, 3.0))
    with pytest.raises(FlatswarmError, match="nodes must be an integer in"):
        downwash3d_coupling(P3, nodes=2)
    with pytest.raises(FlatswarmError, match="ordering must be"):
        downwash3d_coupling(P3, ordering="z")  # type: ignore[arg-type]
    for field, value, words in (
        ("plant_reach", (0.5, 3.0), "must exceed"),
        ("plant_reach", "near", "plant_reach"),
        ("nodes", 1, "'nodes' must be an integer"),
        ("ordering", "up", "'ordering' must be one of"),
        ("vehicles", 10**5 + 1, "'vehicles' must be an integer"),
    ):
        with pytest.raises(FlatswarmError, match=words):
            Scenario(system="quadrotor3d", **{field: value})
    with pytest.raises(FlatswarmError, match="over all N² pairs, at most 512 vehicles"):
        Scenario(system="quadrotor3d", vehicles=600, columns=20, plant_reach="all")
    with pytest.raises(FlatswarmError, match="reach must be two numbers"):
        downwash3d_coupling(P3, reach=(2.0,))  # type: ignore[arg-type]
    with pytest.raises(FlatswarmError, match="axes must be 3 distinct"):
        CellList((0.0,) * 3, (1.0,) * 3, axes=(0, True, 2))


def test_crossing_above_the_all_pairs_size_runs_on_lists() -> None:
    """N = 300 (> 256): the plant truncated at the default reach and both sums on neighbour
    lists sized along the reference; no rerun, no overflow, and Exact still tracks."""
    sc = Scenario(
        system="quadrotor3d", vehicles=300, columns=20, duration=0.1, nodes=16, controller="exact"
    )
    assert sc.reach() == (2.75, 4.75)
    r = simulate(sc)
    s = r.summary()
    nb = s["neighbours"]
    assert "reach=2.75x4.75" in nb["plant"]["coupling"]
    assert nb["plant"]["most_neighbours"] <= nb["plant"]["capacity"]
    assert 1 <= nb["model"]["most_neighbours"] <= nb["model"]["capacity"]
    assert s["reruns"] == 0 and r.e_pos < 1e-5 and r.yaw_error_max is not None


@pytest.mark.slow  # three compiles; the lists in simulate are tested above in make test
def test_cli_plant_reach_and_ordering(capsys: pytest.CaptureFixture[str]) -> None:
    """``--plant-reach`` puts a small 3D run on lists, ``--ordering altitude`` reaches the
    couplings."""
    from flatswarm.cli import main

    args = ["--vehicles", "4", "--plant-reach", "2", "3", "--duration", "0.1"]
    assert (
        main(["simulate", "--system", "quadrotor3d", *args, "--ordering", "altitude", "--json"])
        == 0
    )
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["scenario"]["plant_reach"] == [2.0, 3.0] and got["e_pos"] < 1e-5
    assert "reach=2x3" in got["neighbours"]["plant"]["coupling"]
    assert "altitude order" in got["neighbours"]["plant"]["coupling"]


def test_cli_bad_plant_reach(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.cli import main

    assert main(["simulate", "--system", "quadrotor3d", "--plant-reach", "0.1", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "plant_reach" in err


def test_tracked_error_in_the_loop_equals_the_series() -> None:
    """``tracked`` slices the error inside the compiled loop exactly as from the series: a
    chain whose second coordinate starts 1 off reports only the first's error; bad indices are
    named."""
    from flatswarm.systems import integrator_chain

    net = fs.Network(integrator_chain(2, 2), n=3)
    ctl = fs.FlatnessController(net)

    def ref(t: jax.Array) -> tuple[jax.Array, jax.Array]:
        y = jnp.stack([jnp.sin(t) * jnp.ones(3), jnp.zeros(3)], axis=-1)
        dy = jnp.stack([jnp.cos(t) * jnp.ones(3), jnp.zeros(3)], axis=-1)
        return jnp.stack([y, dy], axis=1), jnp.stack([-jnp.sin(t) * jnp.ones(3), jnp.zeros(3)], -1)

    x0 = jnp.zeros((3, 2, 2)).at[:, 0, 1].set(1.0).at[:, 1, 0].set(0.5)
    kw = dict(t1=1.0, dt=0.01, tracked=(0,))
    full = fs.simulate(net, ctl, x0, ref, t1=1.0, dt=0.01, record=True)
    kept = fs.simulate(net, ctl, x0, ref, record=True, **kw)  # type: ignore[arg-type]
    lean = fs.simulate(net, ctl, x0, ref, record=fs.Record(series=False), **kw)  # type: ignore[arg-type]
    assert not lean.has_series and kept.tracked == (0,)
    by_hand = np.abs(kept.outputs[..., 0] - kept.references[..., 0])  # type: ignore[index]
    np.testing.assert_allclose(kept.errors, by_hand, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lean.e_pos_per_vehicle, kept.e_pos_per_vehicle, rtol=1e-12)
    assert abs(lean.e_max - kept.e_max) <= 1e-15
    assert full.e_pos > 10 * kept.e_pos  # the untracked coordinate's 1 m offset is left out
    for bad in ((0, 2), (1, 1), 3, (True,)):
        with pytest.raises(FlatswarmError, match="tracked must be distinct coordinate indices"):
            fs.simulate(net, ctl, x0, ref, t1=1.0, dt=0.01, tracked=bad)  # type: ignore[arg-type]
