"""Swarm scale: neighbour lists, O(N·K) sums against the dense oracle, in-loop set sizes,
overflow never silent, the column formation, physical domain checks, truncation, sharding."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.experiments import Scenario, simulate
from flatswarm.experiments import _simulation as sim
from flatswarm.experiments._setups import crossing_setup
from flatswarm.model import _graph, _sums
from flatswarm.neighbours._cells import CellList, all_others
from flatswarm.simulation import _plant as plant_module
from flatswarm.systems import (
    downwash_coupling,
    downwash_tail_bound,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)

PARAMS = load_quadrotor_params()


def grid_state(n: int, columns: int, spacing: float, seed: int, jitter: float = 0.3) -> jax.Array:
    """A column formation with random positions, velocities, thrusts and angles."""
    rng = np.random.default_rng(seed)
    i = np.arange(n)
    layers = -(-n // columns)
    X = np.zeros((n, 4, 2))
    X[:, 0, 0] = spacing * (i % columns - (columns - 1) / 2) + jitter * rng.standard_normal(n)
    X[:, 0, 1] = spacing * (layers - i // columns) - 0.01 * (i % columns)
    X[:, 1] = 0.3 * rng.standard_normal((n, 2))
    X[:, 2, 0] = 9.81 * (1 + 0.1 * rng.standard_normal(n))
    X[:, 2, 1] = 0.1 * rng.standard_normal(n)
    X[:, 3] = 0.2 * rng.standard_normal((n, 2))
    return jnp.asarray(X)


@pytest.mark.parametrize("m", [2, 3])
def test_cell_list_equals_brute_force(m: int) -> None:
    rng = np.random.default_rng(m)
    n = 300
    Y = rng.uniform(-6, 6, (n, m))
    lower = tuple(-rng.uniform(0.2, 1.5, m))
    upper = tuple(rng.uniform(0.2, 2.0, m))
    cells = CellList(lower, upper, capacity=64, cell_capacity=64, skin=0.1)
    nb = jax.jit(cells)(jnp.asarray(Y))
    d = Y[None, :, :] - Y[:, None, :]  # [i, j] = y_j − y_i
    want = np.all((d > np.array(lower) - 0.1) & (d < np.array(upper) + 0.1), axis=-1)
    np.fill_diagonal(want, False)
    got = np.zeros((n, n), bool)
    idx, mask = np.asarray(nb.idx), np.asarray(nb.mask)
    for i in range(n):
        got[i, idx[i][mask[i]]] = True
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.asarray(nb.counts), want.sum(axis=1))
    assert not bool(cells.overflow(nb))
    # a capacity too small is reported, never silent
    small = cells.with_capacity(max(1, int(want.sum(axis=1).max()) - 1))
    assert bool(small.overflow(jax.jit(small)(jnp.asarray(Y))))


def test_cell_list_rejects_bad_boxes() -> None:
    with pytest.raises(fs.FlatswarmError, match="need finite lower < upper"):
        CellList((1.0, 0.0), (0.5, 1.0))
    with pytest.raises(fs.FlatswarmError, match="capacity must be an integer >= 1"):
        CellList((-1.0,), (1.0,), capacity=0)


@pytest.mark.parametrize(
    ("mode", "torque"),
    [("exact", False), ("exact", True), pytest.param("approximate", False, marks=pytest.mark.slow)],
)
def test_neighbour_sums_equal_the_dense_oracle(mode: str, torque: bool) -> None:
    n = 60
    kw = {"reach": (2.5, 3.5)} if mode == "exact" else {}
    dense = downwash_coupling(PARAMS, mode=mode, torque=torque, **kw)  # type: ignore[arg-type]
    listed = downwash_coupling(
        PARAMS, mode=mode, torque=torque, capacity=32, cell_capacity=64, edge_capacity=40 * n,
        **kw,  # type: ignore[arg-type]
    )  # fmt: skip
    P = fs.Network(planar_quadrotor(PARAMS), n=n, coupling=dense,
                   params=vehicle_params(PARAMS, n), validate=False).params  # fmt: skip
    for seed in range(2):
        X = grid_state(n, 6, 1.0, seed)
        want = np.asarray(dense.eval(X, P))
        nb = listed.neighbours(X[:, 0])  # type: ignore[misc]
        assert not bool(listed.neighbours.overflow(nb))  # type: ignore[union-attr]
        padded = nb._replace(src=None, dst=None, live=None)
        for got in (listed.eval(X, P, nb), listed.eval(X, P, padded),
                    _sums.blocked_delta(listed, X, padded, P, block=16)):  # fmt: skip
            np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-12)
        rows = jax.vmap(lambda i, X=X, nb=padded: listed.eval_row(X, i, P, nb))(jnp.arange(n))
        np.testing.assert_allclose(np.asarray(rows), want, rtol=0, atol=1e-12)
        assert np.abs(want).max() > 0.1  # the formation does interact


@pytest.mark.parametrize("mode", ["exact", "approximate"])
def test_flat_maps_on_neighbour_lists_equal_all_pairs(mode: str) -> None:
    n = 40
    kw = {"reach": (2.5, 3.5)} if mode == "exact" else {}
    P = vehicle_params(PARAMS, n)
    nets = [
        fs.Network(planar_quadrotor(PARAMS), n=n, params=P, validate=False,
                   coupling=downwash_coupling(PARAMS, mode=mode, torque=True, **c, **kw))  # type: ignore[arg-type]
        for c in ({}, {"capacity": 32, "cell_capacity": 64})
    ]  # fmt: skip
    X = grid_state(n, 5, 1.0, 3)
    V = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (n, 2))
    Z = [np.asarray(net.pure_state_to_flat(X, None)[0]) for net in nets]
    np.testing.assert_allclose(Z[1], Z[0], rtol=1e-10, atol=1e-10)
    XU = [net.pure_flat_to_state(jnp.asarray(Z[0]), V) for net in nets]
    np.testing.assert_allclose(np.asarray(XU[1][1]), np.asarray(XU[0][1]), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(XU[1][0]), np.asarray(X), atol=1e-9)
    assert nets[1].stages == nets[0].stages


@pytest.mark.parametrize(("structure", "seed"), [("lower", 0), ("strong", 1), ("lower", 2)])
def test_set_sizes_in_jit_equal_information_sets(structure: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, r = 12, 4
    A = rng.random((n, n)) < 0.2
    if structure == "lower":
        A = np.triu(A, 1)  # edges j -> i with j < i only
    np.fill_diagonal(A, False)
    reads = {2: (1, 3), 4: (1, 2)} if structure == "lower" else {2: (1,), 3: (1, 2)}
    S = _graph.information_sets(A, r, reads, structure)[-1]
    nb = all_others(n)
    edges = jnp.asarray(A.T)[jnp.arange(n)[:, None], nb.idx] & nb.mask
    sizes, over = jax.jit(
        lambda i, e: _graph.information_set_sizes(i, e, r, reads, structure)
    )(nb.idx, edges)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(sizes), S.sum(axis=1))
    assert not bool(over)


def test_overflow_is_an_error_naming_the_capacity() -> None:
    sc = Scenario(vehicles=300, columns=10, spacing=2.0, column_spacing=2.0, duration=0.2,
                  controller="approximate", capacity=2)  # fmt: skip
    with pytest.raises(fs.FlatswarmError, match=r"neighbour list overflow.*needed capacity \d+"):
        simulate(sc)


def test_overflow_reruns_with_the_capacity_needed(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = Scenario(vehicles=300, columns=10, spacing=2.0, column_spacing=2.0, duration=0.2,
                  controller="approximate")  # fmt: skip
    good = simulate(sc)
    tiny = sim.Capacities(plant=(2, 4, None), model=(1, 2, None))
    monkeypatch.setattr(sim, "size_capacities", lambda sc: tiny)
    redone = simulate(sc)
    assert redone.result.meta["reruns"] >= 1
    assert redone.result.neighbours["plant"]["capacity"] > 2
    np.testing.assert_allclose(redone.e_pos_per_vehicle, good.e_pos_per_vehicle, rtol=1e-12)


def test_column_formation_reference() -> None:
    one = Scenario(vehicles=6)
    assert one.altitude_list() == Scenario(vehicles=6, columns=1).altitude_list()
    assert one.altitude_list() == [6.0, 5.0, 4.0, 3.0, 2.0, 1.0]
    sc = Scenario(vehicles=7, columns=3, spacing=2.0, column_spacing=1.5)
    # L = 3 layers; vehicle i: layer i // 3, column i % 3
    want = [2.0 * (3 - i // 3) - 0.01 * (i % 3) for i in range(7)]
    np.testing.assert_allclose(sc.altitude_list(), want)
    Zr, _ = sim.reference(sc)(jnp.asarray(1.0))
    x = np.asarray(Zr[:, 0, 0])
    sign = (-1.0) ** (np.arange(7) // 3 + 1)
    np.testing.assert_allclose(x, sign * (2.5 - 1.0) + 1.5 * (np.arange(7) % 3 - 1.0))
    with pytest.raises(fs.FlatswarmError, match="'column_spacing'"):
        Scenario(vehicles=4, columns=2, column_spacing=0.1)
    with pytest.raises(fs.FlatswarmError, match="'stagger'"):
        Scenario(vehicles=4, columns=2, stagger=1.2)
    with pytest.raises(fs.FlatswarmError, match="'plant_reach'"):
        Scenario(plant_reach="farther")


def test_domain_is_physical_not_index_based() -> None:
    # Two vehicles of one layer swap altitude order, 2 m apart: no interaction, no error
    # for the plant and the approximate model; the exact model needs no order there either.
    X = np.array(grid_state(4, 2, 2.0, 0, jitter=0.0))
    X[1, 0, 1] = X[0, 0, 1] + 0.2  # vehicle 1 now above vehicle 0, 2 m to its side
    for mode in ("exact", "approximate"):
        net = fs.Network(
            planar_quadrotor(PARAMS),
            n=4,
            params=vehicle_params(PARAMS, 4),
            coupling=downwash_coupling(PARAMS, mode=mode),
        )  # type: ignore[arg-type]
        net.state_to_flat(jnp.asarray(X))  # no error
    # Directly above and later in the index order: the exact model must refuse, by name.
    X[1, 0, 0] = X[0, 0, 0] + 0.1
    exact = fs.Network(planar_quadrotor(PARAMS), n=4, params=vehicle_params(PARAMS, 4),
                       coupling=downwash_coupling(PARAMS))  # fmt: skip
    with pytest.raises(fs.SingularityError, match=r"subsystem j=1 acts on subsystem i=0"):
        exact.state_to_flat(jnp.asarray(X))
    # Meeting at one altitude inside the footprint is singular for every mode.
    X[1, 0] = X[0, 0] + np.array([0.05, 0.0005])
    with pytest.raises(fs.SingularityError, match=r"footprint"):
        exact.vector_field(jnp.asarray(X), jnp.zeros((4, 2)))


def test_tail_bound_holds() -> None:
    reach = (2.5, 4.5)
    bound = downwash_tail_bound(PARAMS, reach)
    rng = np.random.default_rng(0)
    dx = rng.uniform(-30, 30, 20000)
    dy = rng.uniform(1e-3, 40, 20000)
    outside = (np.abs(dx) >= reach[0]) | (dy >= reach[1])
    F = np.abs(np.asarray(fs.systems.downwash_force(
        jnp.stack([dx, dy], -1), PARAMS.mass * PARAMS.gravity, PARAMS)))  # fmt: skip
    assert F[outside].max() <= bound
    assert F[outside].max() > 0.3 * bound  # and it is not loose by orders of magnitude


@pytest.mark.slow
def test_truncated_plant_at_256_against_all_pairs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The default reach keeps the near field only: at N = 256 (16 x 16, 2 m) it changes e_pos
    by the amount docs/swarm_scale.md states; a reach that covers the formation changes nothing
    (with RK4 at every stage, as all pairs integrate: the lists' default step evaluates the
    coupling at two stages of four, which moves e_pos per vehicle by 2e-6 of itself)."""
    base = {"vehicles": 256, "columns": 16, "spacing": 2.0, "column_spacing": 2.0,
            "controller": "approximate"}  # fmt: skip
    full = simulate(Scenario(**base, plant_reach="all"))
    near = simulate(Scenario(**base, plant_reach=(2.75, 4.75)))
    assert 0.3 * full.e_pos <= near.e_pos <= full.e_pos  # docs/swarm_scale.md: 0.080 against 0.144
    wide_split = simulate(Scenario(**base, plant_reach=(80.0, 80.0)))
    np.testing.assert_allclose(wide_split.e_pos_per_vehicle, full.e_pos_per_vehicle, rtol=1e-5)
    monkeypatch.setattr(plant_module, "splits", lambda plant: False)
    wide = simulate(Scenario(**base, plant_reach=(80.0, 80.0)))
    np.testing.assert_allclose(wide.e_pos_per_vehicle, full.e_pos_per_vehicle, rtol=1e-9)


def test_split_step_is_second_order_in_the_coupling() -> None:
    """A list-summed plant's step evaluates the coupling at two RK4 stages of four
    (``rk4_split``): against 64 RK4 substeps its one-step error falls 8x when dt halves (local
    O(dt³): second order), where RK4 at every stage falls 32x; at dt = 0.01 s it is 1.4e-8."""
    st = crossing_setup(vehicles=64, columns=8, spacing=2.0, column_spacing=2.0,
                        plant_reach="truncated", controller="approximate")  # fmt: skip
    plant = st.plant
    assert plant_module.splits(plant) and not plant_module.splits(
        crossing_setup(vehicles=4).plant  # all pairs: RK4 at every stage
    )
    rng = np.random.default_rng(0)
    X = jnp.asarray(st.x0).at[:, 1].add(0.5 * rng.normal(size=(64, 2)))  # moving vehicles
    U = jnp.zeros((64, 2))
    nb = plant.coupling.neighbours(X[:, 0])

    def run(h: float, split: bool, sub: int = 1) -> jax.Array:
        step = jax.jit(lambda Y: plant_module.plant_step(plant, h / sub, split=split)(Y, U, nb))
        Y = X
        for _ in range(sub):
            Y = step(Y)
        return Y

    err = {}
    for h in (0.02, 0.01):
        ref = run(h, False, 64)
        err[h] = [float(jnp.abs(run(h, s) - ref).max()) for s in (True, False)]
    assert 7.0 < err[0.02][0] / err[0.01][0] < 9.0  # measured 8.0
    assert 25.0 < err[0.02][1] / err[0.01][1]  # measured 31
    assert 5e-9 < err[0.01][0] < 5e-8


def test_truncated_plant_quick(monkeypatch: pytest.MonkeyPatch) -> None:
    """Neighbour lists change nothing when the reach covers the formation (with RK4 at every
    stage, as all pairs integrate; the lists' default step, the coupling at two stages of four,
    moves e_pos per vehicle by 1.5e-5 of itself); a short reach drops only the far field, which
    is smaller than the near field it keeps."""
    base = {"vehicles": 64, "columns": 8, "spacing": 2.0, "column_spacing": 2.0,
            "controller": "approximate", "duration": 1.0}  # fmt: skip
    full = simulate(Scenario(**base, plant_reach="all"))
    wide_split = simulate(Scenario(**base, plant_reach=(40.0, 40.0)))
    np.testing.assert_allclose(wide_split.e_pos_per_vehicle, full.e_pos_per_vehicle, rtol=5e-5)
    with monkeypatch.context() as m:
        m.setattr(plant_module, "splits", lambda plant: False)
        wide = simulate(Scenario(**base, plant_reach=(40.0, 40.0)))
    assert wide.result.neighbours["plant"]["builds"] >= 1
    np.testing.assert_allclose(wide.e_pos_per_vehicle, full.e_pos_per_vehicle, rtol=1e-9)
    sc = Scenario(**base, plant_reach=(2.75, 4.75))
    caps = sim.size_capacities(sc)
    near, allp = sim.plant_network(sc, caps), sim.plant_network(Scenario(**base, plant_reach="all"))
    X0 = sim.initial_state(sc, allp)
    assert near.coupling is not None and allp.coupling is not None
    dn = np.asarray(near.coupling.eval(X0, near.params))[:, 1, 1]
    da = np.asarray(allp.coupling.eval(X0, allp.params))[:, 1, 1]
    assert np.all(np.abs(dn) <= np.abs(da) + 1e-15)  # truncation only removes downwash
    assert np.max(np.abs(da - dn)) < 0.6 * np.max(np.abs(da))


@pytest.mark.slow  # 30 s: a subprocess with 4 host devices; in make test-all
def test_sharded_equals_unsharded() -> None:
    code = textwrap.dedent(
        """
        import json
        import jax
        import flatswarm as fs
        from flatswarm.experiments import Scenario, simulate
        sc = Scenario(vehicles=400, columns=20, spacing=2.0, column_spacing=2.0,
                      duration=0.3, controller="approximate")
        a = simulate(sc, shard=False)
        b = simulate(sc, shard=True)
        print(json.dumps({"devices": jax.device_count(), "a": a.e_pos, "b": b.e_pos,
                          "pa": list(a.e_pos_per_vehicle), "pb": list(b.e_pos_per_vehicle)}))
        """
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=600, check=True)  # fmt: skip
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 4
    np.testing.assert_allclose(res["pb"], res["pa"], rtol=1e-12, atol=1e-15)
    assert abs(res["a"] - res["b"]) <= 1e-12 * res["a"]


@pytest.mark.parametrize(
    ("controller", "n", "columns"),
    [pytest.param("approximate", 300, 10, marks=pytest.mark.slow), ("exact", 4, 1),
     ("nominal", 4, 1)],
)  # fmt: skip
def test_simulator_vmaps_the_per_agent_step(controller: str, n: int, columns: int) -> None:
    """The simulator running agent_input vmapped over padded views reproduces the whole-network
    controller: what N vehicle processes compute is what the paper's controller computes."""
    sc = Scenario(vehicles=n, columns=columns, spacing=2.0 if columns > 1 else 1.0,
                  column_spacing=2.0, duration=0.5, controller=controller)  # fmt: skip
    caps = sim.size_capacities(sc)
    plant = sim.plant_network(sc, caps)
    whole = sim.controller(sc, caps=caps)
    agents = fs.FlatnessController(whole.model, gain=whole.K, measurement=whole.measurement,
                                   per_agent=True)  # fmt: skip
    x0, ref = sim.initial_state(sc, plant), sim.reference(sc)
    runs = [fs.simulate(plant, c, x0, ref, t1=0.5, dt=0.01) for c in (whole, agents)]
    np.testing.assert_allclose(runs[1].e_pos_per_vehicle, runs[0].e_pos_per_vehicle, rtol=1e-10)
    if controller == "approximate":
        assert runs[0].max_comm_set >= 1  # agents did talk


# An independent reference of the column grid (10 layers of 20, all-pairs exact plant), rounded.
GRID_REFERENCE = {
    (1.0, "nominal"): (0.52, 1.7),
    (1.0, "approximate"): (0.40, 1.4),
    (2.0, "nominal"): (0.14, 0.43),
    (2.0, "approximate"): (0.12, 0.39),
}


def _grid_case(spacing: float, controller: str) -> None:
    sc = Scenario(vehicles=200, columns=20, spacing=spacing, column_spacing=spacing,
                  controller=controller)  # fmt: skip
    assert sc.reach() is None  # N ≤ 256: the all-pairs plant, as the reference
    res = simulate(sc)
    e_pos, e_max = GRID_REFERENCE[(spacing, controller)]
    assert abs(res.e_pos - e_pos) <= 0.05 * e_pos + 0.005, res.e_pos
    assert abs(res.e_max - e_max) <= 0.05 * e_max, res.e_max


def test_grid_matches_the_independent_reference_quick() -> None:
    _grid_case(2.0, "approximate")


@pytest.mark.slow
@pytest.mark.parametrize(("spacing", "controller"), sorted(GRID_REFERENCE))
def test_grid_matches_the_independent_reference(spacing: float, controller: str) -> None:
    _grid_case(spacing, controller)


def test_cell_list_in_one_dimension() -> None:
    cells = CellList(lower=(-1.0,), upper=(1.0,), capacity=4, cell_capacity=8)
    nb = cells(jnp.asarray([[0.0], [0.5], [3.0], [3.4], [100.0], [-50.0]]))
    np.testing.assert_array_equal(np.asarray(nb.counts), [1, 1, 1, 1, 0, 0])
    # each reads its own cells, not one cell of everyone (float64 once lost the cell's offset)
    assert int(nb.occupancy) == 2


@pytest.mark.slow  # 30 s; the rerun and overflow paths are tested above in make test
def test_lists_of_a_fast_run_and_a_failing_run() -> None:
    # fast: the skin is sized from v·τ, so the lists stay valid
    fast = simulate(Scenario(vehicles=4, duration=0.1, speed=15.0, plant_reach=(3.0, 3.0)))
    assert fast.result.neighbours["plant"]["skin"] >= 8 * 15.0 * 0.01
    # a run that leaves its region is reported as such, not as the overflow its divergence causes
    with pytest.raises(fs.SingularityError):
        simulate(Scenario(vehicles=4, lqr_q=1e8, duration=1.0, plant_reach=(3.0, 3.0)))
    # a plant list without skin is refused up front
    plant = fs.Network(planar_quadrotor(PARAMS), n=4, params=vehicle_params(PARAMS, 4),
                       coupling=downwash_coupling(PARAMS, reach=(3.0, 3.0), capacity=8, skin=0.0),
                       validate=False)  # fmt: skip
    ctrl = fs.FlatnessController(plant)
    with pytest.raises(fs.FlatswarmError, match="needs skin > 0"):
        fs.simulate(plant, ctrl, jnp.zeros((4, 4, 2)), lambda t: (jnp.zeros((4, 4, 2)),
                    jnp.zeros((4, 2))), t1=0.02, dt=0.01)  # fmt: skip


def test_cli_scale_options_refuse_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.cli import main

    for argv, needle in (
        (["--vehicles", "300", "--duration", "50000", "--record"], "argument --record"),
        (["--plant-reach", "1", "2", "3"], "--plant-reach"),
        (["--columns", "2", "--column-spacing", "0.1"], "'column_spacing'"),
    ):
        assert main(["simulate", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("flatswarm: error:") and needle in err[0]


def test_cli_json_reports_scale_fields(capsys: pytest.CaptureFixture[str]) -> None:
    from flatswarm.cli import main

    argv = (
        "simulate --vehicles 300 --columns 10 --spacing 2 --column-spacing 2 "
        "--controller approximate --duration 0.2 --json"
    ).split()
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["us_per_vehicle_step"] > 0 and out["wall_s"]["run"] > 0
    assert out["wall_s"]["compile"] > 0 and out["steps"] == 20
    assert out["neighbours"]["plant"]["builds"] >= 1 and out["bytes_per_vehicle_step"] >= 0
    # above 256 planar vehicles "auto" adds the far field; the summary names its mesh
    assert out["far_field"] == {"cell_m": [0.25, 0.25], "mesh": [110, 270]}
