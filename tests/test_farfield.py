"""The downwash plant's far field (systems/_farfield.py): near lists plus a particle mesh equal
the all-pairs sum; the closed loop under it equals the all-pairs plant's; its options and the
``plant_reach`` words are checked; "truncated" is the earlier plant bit for bit with RK4 at every
stage."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.cli._common import _reach
from flatswarm.experiments import Scenario, simulate
from flatswarm.experiments import _simulation as sim
from flatswarm.experiments._reach import DEFAULT_REACH, far_field_on, resolve_reach, run_extent
from flatswarm.neighbours._allocate import sample_outputs
from flatswarm.simulation import _plant as plant_module
from flatswarm.simulation._plant import held_remainder, held_shape, plant_step
from flatswarm.simulation._remainder import RemainderPlant
from flatswarm.systems import downwash_coupling, load_quadrotor_params
from flatswarm.systems._farfield import (
    FAR_TAPER,
    FarFieldOptions,
    _stencil,
    direct_force,
    far_field,
    far_kernel,
    fit_cell,
    grid_shape,
)

PARAMS = load_quadrotor_params()


def scale_state(n: int, t: float) -> tuple[np.ndarray, dict[str, jnp.ndarray]]:
    """The scale runs' formation (C = ceil(√N) columns, 2 m apart both ways) at time t of the
    crossing, near hover, with thrusts varied by ±10 % so that the sum weights them."""
    sc = Scenario(vehicles=n, columns=int(np.ceil(np.sqrt(n))), spacing=2.0,
                  column_spacing=2.0)  # fmt: skip
    Z, _ = sim.reference(sc)(jnp.asarray(t))
    X = np.zeros((n, 4, 2))
    X[:, 0] = np.asarray(Z[:, 0])
    X[:, 2, 0] = PARAMS.mass * PARAMS.gravity * (1.0 + 0.1 * np.sin(np.arange(n)))
    return X, fs.systems.vehicle_params(PARAMS, n)


def force_error(n: int, t: float) -> float:
    """max_i |near + far − direct| / max_i |direct| at the formation of ``scale_state``."""
    X, P = scale_state(n, t)
    pos = X[:, 0]
    extent = tuple(float(v) for v in pos.max(axis=0) - pos.min(axis=0))
    near = downwash_coupling(PARAMS, reach=DEFAULT_REACH, taper=FAR_TAPER, capacity=64)
    near_f = np.asarray(near.eval(jnp.asarray(X), P))[:, 1, 1] * PARAMS.mass
    ff = far_field(PARAMS, DEFAULT_REACH, extent)  # type: ignore[arg-type]
    far_f = np.asarray(ff.force(jnp.asarray(pos), jnp.asarray(X[:, 2, 0])))
    full = np.asarray(direct_force(pos, X[:, 2, 0], PARAMS))
    assert np.max(np.abs(far_f)) > 0.1 * np.max(np.abs(full))  # the far field is not small
    return float(np.max(np.abs(near_f + far_f - full)) / np.max(np.abs(full)))


def test_near_plus_far_is_the_all_pairs_force_quick() -> None:
    assert force_error(400, 1.7) <= 1e-3


@pytest.mark.slow  # 4096 vehicles: 16.7 M direct pairs, about a minute on a loaded machine
@pytest.mark.parametrize("t", [0.0, 1.7])
def test_near_plus_far_is_the_all_pairs_force_at_4096(t: float) -> None:
    assert force_error(4096, t) <= 1e-3


def test_far_kernel_completes_the_near_taper() -> None:
    """far kernel + the near part's pair = the whole F_D, zero below and at δy ≤ 0."""
    d = jnp.asarray([[0.1, 0.5], [2.0, 3.0], [2.6, 4.6], [5.0, 9.0], [1.0, -1.0], [0.0, 0.0]])
    T = 9.81
    near = downwash_coupling(PARAMS, reach=DEFAULT_REACH, taper=FAR_TAPER)
    x = np.zeros((4, 2))
    got = []
    for di in np.asarray(d):
        xj = x.copy()
        xj[0], xj[2, 0] = di, T
        pj = {"mass": 1.0, "inertia": 0.1, "L": PARAMS.L}
        got.append(float(near.pair(jnp.asarray(xj), jnp.asarray(x), pj, pj)[1, 1]))
    far = np.asarray(far_kernel(d, PARAMS, DEFAULT_REACH, FAR_TAPER)) * T
    whole = np.asarray(fs.systems.downwash_force(jnp.where(d[:, 1:] > 0, d, 1.0), T, PARAMS))
    whole = np.where(np.asarray(d[:, 1]) > 0, whole, 0.0)
    np.testing.assert_allclose(np.asarray(got) + far, whole, rtol=1e-12, atol=1e-15)
    assert far[0] == 0.0 and far[4] == 0.0 and far[5] == 0.0  # inside the near part, below
    assert got[3] == 0.0 and far[3] < 0.0  # beyond the reach: all far


def test_vehicle_outside_the_mesh_is_nan_not_wrong() -> None:
    ff = far_field(PARAMS, DEFAULT_REACH, (10.0, 10.0), FarFieldOptions(margin=0.0))
    pos = jnp.asarray([[0.0, 0.0], [0.0, 5.0], [1.0, 9.0]])
    F = np.asarray(ff.force(pos, jnp.full(3, 9.81)))
    assert np.all(np.isfinite(F))
    far = np.asarray(ff.force(pos.at[2, 1].set(40.0), jnp.full(3, 9.81)))
    assert np.all(np.isnan(far[2:])) and np.all(np.isfinite(far[:2]))


def _point_updates(ff: object, pos: jnp.ndarray, T: jnp.ndarray) -> np.ndarray:
    """The far force as order² point updates each way: an oracle for the windowed force."""
    (hx, hy), (Mx, My), order = ff.options.cell, ff.shape, ff.options.order  # type: ignore[attr-defined]
    h, lo = jnp.asarray([hx, hy]), order // 2 - 1
    ok = jnp.all(jnp.isfinite(pos), axis=1)
    origin = jnp.min(jnp.where(ok[:, None], pos, jnp.inf), axis=0) - (lo + 0.5) * h
    u = (pos - origin[None]) / h[None]
    c = jnp.floor(jnp.where(jnp.isfinite(u), u, 0.0)).astype(int)
    inside = jnp.all((c >= lo) & (c + order - lo - 1 < jnp.asarray([[Mx, My]])), axis=1)
    inside = inside & ok & jnp.isfinite(T)
    c = jnp.where(inside[:, None], c, lo)
    f = u - jnp.floor(u)
    sx, sy = _stencil(f[:, 0], order), _stencil(f[:, 1], order)
    rho = jnp.zeros((Mx, My))
    for a, wa in sx:
        for b, wb in sy:
            rho = rho.at[c[:, 0] + a, c[:, 1] + b].add(jnp.where(inside, wa * wb * T, 0.0))
    grid = ff._convolve(rho)  # type: ignore[attr-defined]
    out = sum(wa * wb * grid[c[:, 0] + a, c[:, 1] + b] for a, wa in sx for b, wb in sy)
    return np.asarray(jnp.where(inside, out, jnp.nan))


@pytest.mark.parametrize("order", [2, 4])
def test_windowed_spreading_equals_point_updates(order: int) -> None:
    """The stencil spread and read back in one window per vehicle is the order² point updates'
    sum, at the mesh's last cells inside and first outside, and with non-finite positions and
    thrusts (NaN there); a finite vehicle 10¹² m away is outside (NaN), not wrapped into it."""
    ff = far_field(PARAMS, DEFAULT_REACH, (10.0, 10.0), FarFieldOptions(margin=0.0, order=order))
    (hx, hy), (Mx, My) = ff.options.cell, ff.shape
    lo = order // 2 - 1
    rng = np.random.default_rng(3)
    pos = np.concatenate([rng.uniform(0.0, 10.0, (40, 2)), [[0.0, 0.0]]])
    # the origin is the lower corner less (lo + 0.5) cells: the last cell inside starts at u =
    # M − order + lo, the first outside at one more
    edge = [(Mx - order + lo + f - lo - 0.5) * hx for f in (0.5, 0.999, 1.001, 1.5)]
    pos = np.concatenate([pos, [[x, 5.0] for x in edge], [[5.0, (My - order + 0.2) * hy]]])
    T = 9.81 * (1.0 + 0.1 * np.sin(np.arange(len(pos))))
    got = np.asarray(ff.force(jnp.asarray(pos), jnp.asarray(T)))
    want = _point_updates(ff, jnp.asarray(pos), jnp.asarray(T))
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    assert np.isnan(got).sum() >= 2 and np.isfinite(got[:41]).all()  # edge cells of both kinds
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-12, atol=1e-15)
    bad = pos.copy()
    bad[3], bad[7, 1], bad[9, 0] = [np.nan, 1.0], np.inf, 1e12
    Tb = T.copy()
    Tb[11] = np.nan
    got = np.asarray(ff.force(jnp.asarray(bad), jnp.asarray(Tb)))
    assert np.isnan(got[[3, 7, 9, 11]]).all()
    want = _point_updates(ff, jnp.asarray(bad), jnp.asarray(Tb))
    rest = np.setdiff1d(np.arange(41), [3, 7, 9, 11])
    np.testing.assert_allclose(got[rest], want[rest], rtol=1e-12, atol=1e-15)


def _run(n: int, reach: str, duration: float) -> float:
    sc = Scenario(vehicles=n, columns=int(np.sqrt(n)), spacing=2.0, column_spacing=2.0,
                  controller="approximate", duration=duration, plant_reach=reach)  # fmt: skip
    return simulate(sc).e_pos


def test_far_plant_closed_loop_equals_all_pairs_quick() -> None:
    full, far = _run(64, "all", 1.0), _run(64, "far", 1.0)
    assert abs(far - full) <= 0.03 * full, (far, full)


@pytest.mark.slow  # three 256-vehicle runs of 500 steps: a few minutes on a loaded machine
def test_far_plant_closed_loop_equals_all_pairs_at_256() -> None:
    full, far, cut = (_run(256, r, 5.0) for r in ("all", "far", "truncated"))
    assert abs(far - full) <= 0.03 * full, (far, full)
    assert abs(cut - full) > 0.3 * full  # the truncation is another plant (0.072 vs 0.144)


def test_far_plant_trims_for_the_far_field() -> None:
    sc = Scenario(vehicles=64, columns=8, spacing=2.0, column_spacing=2.0, plant_reach="far",
                  duration=1.0)  # fmt: skip
    plant = sim.plant_network(sc, sim.size_capacities(sc))
    assert isinstance(plant, RemainderPlant) and plant.remainder is not None
    X0 = sim.initial_state(sc, plant)
    acc = np.asarray(plant.pure_vector_field(X0, jnp.zeros((64, 2))))[:, 1]
    assert np.max(np.abs(acc)) <= 1e-11  # the reference does not accelerate at t = 0
    near = sim.plant_network(sc.with_(plant_reach="truncated"))
    assert not isinstance(near, RemainderPlant)


def test_truncated_is_todays_plant_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """``plant_reach="truncated"`` is the plant "auto" gave above 256 vehicles before the far
    field became its default: with RK4 at every stage these are that plant's numbers; the
    default step (its coupling at two stages of four) moves them by 1e-4 of e_pos."""
    sc = Scenario(vehicles=300, columns=10, spacing=2.0, column_spacing=2.0, duration=0.2,
                  controller="approximate", plant_reach="truncated")  # fmt: skip
    split = simulate(sc)
    monkeypatch.setattr(plant_module, "splits", lambda plant: False)
    res = simulate(sc)
    assert res.e_pos == 1.0850542658394097e-05
    assert res.e_max == 5.189333849386912e-05
    assert float(res.e_pos_per_vehicle.sum()) == 0.0032551627975182292
    assert split.e_pos != res.e_pos
    assert abs(split.e_pos / res.e_pos - 1.0) < 2e-4  # measured 1.05e-4
    d = np.abs(np.asarray(split.e_pos_per_vehicle) - np.asarray(res.e_pos_per_vehicle))
    assert d.max() < 1e-8  # m; measured 2.2e-9


def test_plant_reach_words() -> None:
    assert resolve_reach("far", 4, DEFAULT_REACH) == DEFAULT_REACH
    assert resolve_reach("truncated", 4, DEFAULT_REACH) == DEFAULT_REACH
    assert resolve_reach("auto", 256, DEFAULT_REACH) is None
    assert resolve_reach("auto", 257, DEFAULT_REACH) == DEFAULT_REACH
    planar = Scenario().vehicle
    # "auto" is all pairs to 256 vehicles and near lists + mesh above
    assert far_field_on("auto", 257, planar) and not far_field_on("auto", 256, planar)
    assert far_field_on("far", 4, planar) and not far_field_on("truncated", 300, planar)
    assert not far_field_on((3.0, 5.0), 300, planar)
    d3 = Scenario(system="quadrotor3d").vehicle
    assert not far_field_on("auto", 300, d3)  # the 3D plant stays truncated
    with pytest.raises(fs.FlatswarmError, match="'plant_reach' = \"far\": the far field is the "
                       "planar plant's; 3D quadrotors take"):  # fmt: skip
        far_field_on("far", 4, d3)
    with pytest.raises(fs.FlatswarmError, match='must be "auto", "all", "far", "truncated" or'):
        Scenario(plant_reach="near")
    assert Scenario(plant_reach="far").to_dict()["plant_reach"] == "far"
    assert _reach(["far"]) == "far" and _reach(["truncated"]) == "truncated"
    with pytest.raises(fs.FlatswarmError, match="expected 'all', 'auto', 'far', 'truncated' or"):
        _reach(["near"])


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"cell": (0.0, 0.25)}, r"'cell' must be two numbers in \[0.01, 10\] m"),
        ({"cell": "fine"}, r"'cell' must be two numbers \(h_x, h_y\)"),
        ({"cell": (0.25, float("nan"))}, r"'cell' must be two numbers in"),
        ({"order": 3}, "'order' must be 2 or 4, got 3"),
        ({"order": True}, "'order' must be 2 or 4"),
        ({"hold": 1}, "'hold' must be true or false"),
        ({"every": 0}, r"'every' must be an integer in \[1, 10\^6\], got 0"),
        ({"every": 2.5}, "'every' must be an integer in"),
        ({"every": 10, "hold": False}, "'every' = 10 holds the field over steps, but 'hold' ="),
        ({"margin": -1.0}, r"'margin' must be in \[0, 1e4\] m"),
        ({"max_cells": 4}, "'max_cells' must be an integer >= 16"),
        ({"coarsen": "yes"}, "'coarsen' must be true or false"),
    ],
)
def test_options_are_checked(kw: dict[str, object], match: str) -> None:
    with pytest.raises(fs.FlatswarmError, match=f"far field option {match}"):
        FarFieldOptions(**kw)  # type: ignore[arg-type]


def test_every_defaults_to_the_hold() -> None:
    assert FarFieldOptions().every == 10 and FarFieldOptions(hold=False).every == 1
    assert FarFieldOptions(every=3).every == 3


def test_held_remainder_extrapolates_between_evaluations() -> None:
    """every = 4: evaluated at steps 0, 4, 8 only, and extrapolated linearly in between from the
    last two evaluations (held flat until there are two)."""

    def rem(X: jnp.ndarray, P: object, alive: object = None) -> jnp.ndarray:
        return X * X

    base = sim.plant_network(Scenario(vehicles=2, columns=1), None)
    plant = RemainderPlant(base.subsystem, n=2, coupling=base.coupling, params=base.params,
                           validate=False, remainder=rem, every=4)  # fmt: skip
    hold = held_remainder(plant)
    assert hold is not None
    assert held_shape(plant, 2) == (2, 2, 8)  # no entries named: all r·m of them
    last = jnp.zeros(held_shape(plant, 2))
    got = []
    for k in range(10):
        X = jnp.full((2, 4, 2), float(k))  # the remainder of step k's state is k²
        held, last = hold(X, jnp.asarray(k), last)
        got.append(float(held[0, 0]))
    # steps 0–3 hold 0; 4–7 extrapolate 16 + j/4·(16 − 0); 8–9 64 + j/4·(64 − 16)
    np.testing.assert_allclose(got, [0, 0, 0, 0, 16, 20, 24, 28, 64, 76], rtol=0, atol=1e-12)
    # a reset (a vehicle removed in the world) at step 6 evaluates now and holds flat: 36, 36;
    # step 8 evaluates as due, and step 9 extrapolates from 36 and 64
    got, last = [], jnp.zeros(held_shape(plant, 2))
    for k in range(10):
        X = jnp.full((2, 4, 2), float(k))
        held, last = hold(X, jnp.asarray(k), last, None, jnp.asarray(k == 6))
        got.append(float(held[0, 0]))
    np.testing.assert_allclose(got[5:], [20, 36, 36, 64, 71], rtol=0, atol=1e-12)
    assert held_remainder(base) is None
    assert held_remainder(replace_every(plant, 1)) is None
    unheld = RemainderPlant(plant.subsystem, n=2, coupling=plant.coupling, params=plant.params,
                            validate=False, remainder=rem, hold=False, every=4)  # fmt: skip
    assert held_remainder(unheld) is None  # at every stage: nothing held over steps


def test_held_remainder_carries_only_its_entries() -> None:
    """A remainder that names the entries it writes is held as (N, E): the far field's one entry
    of eight. The plant's step is the same as with the whole (N, r, m) held, and an entry
    outside (r, m) is refused, by its index."""

    def rem(X: jnp.ndarray, P: object, alive: object = None) -> jnp.ndarray:
        return jnp.zeros_like(X).at[:, 1, 1].set(jnp.sin(X[:, 0, 0]) * X[:, 2, 0])

    base = sim.plant_network(Scenario(vehicles=3, columns=1), None)
    kw = dict(n=3, coupling=base.coupling, params=base.params, validate=False, remainder=rem)
    whole = RemainderPlant(base.subsystem, **kw, every=5)  # type: ignore[arg-type]
    some = RemainderPlant(base.subsystem, **kw, every=5, entries=((1, 1),))  # type: ignore[arg-type]
    assert held_shape(some, 3) == (2, 3, 1) and held_shape(whole, 3) == (2, 3, 8)
    X = jnp.asarray(np.random.default_rng(1).normal(size=(3, 4, 2))).at[:, 2, 0].add(20.0)
    U = jnp.ones((3, 2))
    outs = []
    for plant in (whole, some):
        hold = held_remainder(plant)
        assert hold is not None
        held, last = hold(X, jnp.asarray(0), jnp.zeros(held_shape(plant, 3)))
        assert last.shape == held_shape(plant, 3)
        outs.append(plant_step(plant, 0.01)(X, U, held=held))
    np.testing.assert_allclose(outs[1], outs[0], rtol=0, atol=1e-15)
    assert float(jnp.max(jnp.abs(outs[1] - plant_step(base, 0.01)(X, U)))) > 1e-6  # it acts
    with pytest.raises(fs.FlatswarmError, match=r"'entries'\[1\] = \(4, 0\).*\[0, 4\) x \[0, 2\)"):
        RemainderPlant(base.subsystem, **kw, entries=((1, 1), (4, 0)))  # type: ignore[arg-type]
    with pytest.raises(fs.FlatswarmError, match=r"'entries' must be a non-empty tuple"):
        RemainderPlant(base.subsystem, **kw, entries=())  # type: ignore[arg-type]


def replace_every(plant: RemainderPlant, every: int) -> RemainderPlant:
    return RemainderPlant(plant.subsystem, n=plant.n, coupling=plant.coupling, params=plant.params,
                          validate=False, remainder=plant.remainder, every=every)  # fmt: skip


def test_far_field_every_ten_steps_tracks_every_step() -> None:
    """The far field evaluated every 10 steps (0.1 s) and extrapolated moves approximate e_pos
    at N = 64 by 0.2 % (measured)."""
    sc = Scenario(vehicles=64, columns=8, spacing=2.0, column_spacing=2.0,
                  controller="approximate", duration=1.0, plant_reach="far")  # fmt: skip
    one = simulate(sc, far=FarFieldOptions(every=1)).e_pos
    ten = simulate(sc, far=FarFieldOptions(every=10)).e_pos
    assert abs(ten - one) <= 5e-3 * one, (ten, one)
    assert ten != one  # the hold is in force


def test_mesh_too_large_is_refused() -> None:
    with pytest.raises(fs.FlatswarmError, match=r"far field mesh of \d+ x \d+ cells .* exceeds "
                       "max_cells = 1000: give a coarser 'cell'"):  # fmt: skip
        grid_shape((100.0, 100.0), FarFieldOptions(max_cells=1000, coarsen=False))
    assert grid_shape((10.0, 20.0), FarFieldOptions()) == (77, 117)
    p = load_quadrotor_params()
    with pytest.raises(fs.FlatswarmError, match="exceeds max_cells = 1000"):
        far_field(p, DEFAULT_REACH, (100.0, 100.0), FarFieldOptions(max_cells=1000, coarsen=False))


def test_a_wide_formation_widens_the_cell_to_fit() -> None:
    """Past ``max_cells`` the cell widens, both spacings by one factor, to the least that fits
    (to 1 %); a mesh that fits keeps its cell, and one that does not fit at 1 m is refused."""
    opt = FarFieldOptions(max_cells=20_000)
    assert fit_cell((10.0, 20.0), opt) is opt  # 77 x 117 fits
    got = fit_cell((100.0, 100.0), opt)
    (hx, hy), (mx, my) = got.cell, grid_shape((100.0, 100.0), got)
    assert hx == hy and 0.25 < hx <= 1.0 and mx * my <= 20_000
    assert got.max_cells == 20_000 and got.order == opt.order and got.every == opt.every
    finer = FarFieldOptions(cell=(hx / 1.02, hy / 1.02), max_cells=20_000)
    with pytest.raises(fs.FlatswarmError, match="exceeds max_cells"):
        grid_shape((100.0, 100.0), finer)  # 2 % finer no longer fits: the least factor
    # the 10^6 lattice (2000 m square) at the default max_cells: 0.70 m, 2870 x 2873
    big = fit_cell((1998.0, 2000.0), FarFieldOptions())
    assert big.cell == (0.700317, 0.700317)
    assert grid_shape((1998.0, 2000.0), big) == (2870, 2873)
    ff = far_field(load_quadrotor_params(), DEFAULT_REACH, (100.0, 100.0), opt)
    assert ff.options.cell == got.cell and ff.shape == (mx, my)
    # no cell up to COARSEST (1 m) fits: refused, naming the way out
    with pytest.raises(
        fs.FlatswarmError,
        match=r"exceeds max_cells = 10000 even widened to 1 m "
        r"\(coarsen\): give a larger 'max_cells', or plant_reach \"truncated\"",
    ):
        far_field(load_quadrotor_params(), DEFAULT_REACH, (100.0, 100.0),
                  FarFieldOptions(max_cells=10_000))  # fmt: skip


def test_run_extent_is_the_largest_sampled_width_and_height() -> None:
    """Reduced sample by sample, the extent equals that of all the samples held at once."""
    sc = Scenario(vehicles=300, columns=10, spacing=2.0, column_spacing=2.0)
    Ys = np.asarray(sample_outputs(sc.vehicle.reference(sc), sc.duration, 65))[..., :2]
    held = (Ys.max(axis=1) - Ys.min(axis=1)).max(axis=0)
    assert run_extent(sc) == (float(held[0]), float(held[1])) == (23.0, 58.09)


def test_cli_outcome_names_the_far_mesh() -> None:
    from flatswarm.cli._simulate import _far_text

    assert _far_text(None) == ""
    text = _far_text({"cell_m": [0.700317, 0.700317], "mesh": [2870, 2873]})
    assert text == "; plant far field on a 2870 x 2873 mesh of 0.7 x 0.7 m cells"
