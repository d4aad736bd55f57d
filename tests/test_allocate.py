"""The allocate step (capacities from sample states, reruns that grow them) and the controller's
neighbour-list interface (``neighbour_lists``, ``list_stats``, ``info["lists_overflow"]``)."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm.control import AbstractController, Observation
from flatswarm.neighbours import _allocate
from flatswarm.neighbours._cells import NeighbourCache, cache_init, cache_update
from flatswarm.systems import (
    downwash_coupling,
    integrator_chain,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)


# -- the allocate step against brute force -------------------------------------------------------
def brute_need(cells: fs.CellList, samples: np.ndarray) -> tuple[int, int, int]:
    """(most candidates of one subsystem, fullest run of cells, candidates in all) by looking at
    every pair, with the cell list's own cells (a run: the cells of one row along the first
    coordinate from the box's low corner to its high one)."""
    lo = np.asarray(cells.lower) - cells.skin
    hi = np.asarray(cells.upper) + cells.skin
    cell = np.asarray(cells.cell)
    m = len(lo)
    most, fullest, total = 1, 1, 1
    for Y in samples:
        n = Y.shape[0]
        d = Y[None, :, :] - Y[:, None, :]  # [i, j] = y_j − y_i
        inbox = np.all((d > lo) & (d < hi), axis=-1) & ~np.eye(n, dtype=bool)
        counts = inbox.sum(axis=1)
        most, total = max(most, int(counts.max())), max(total, int(counts.sum()))
        c = np.floor(Y / cell)  # (N, m) cells
        first, last = np.floor((Y + lo) / cell), np.floor((Y + hi) / cell)
        for i in range(n):
            for row in itertools.product((0, 1, 2), repeat=m - 1):
                sel = (c[:, 0] >= first[i, 0]) & (c[:, 0] <= last[i, 0])
                for k, off in enumerate(row, start=1):
                    sel &= c[:, k] == first[i, k] + off
                fullest = max(fullest, int(sel.sum()))
    return most, fullest, total


@pytest.mark.parametrize("m", [2, 3])
def test_allocate_equals_brute_force(m: int) -> None:
    rng = np.random.default_rng(10 + m)
    # dense enough that a run of cells holds more than the first search's cell capacity (16)
    half = 2.0 if m == 2 else 1.2
    samples = rng.uniform(-half, half, (3, 250, m))
    lower = tuple(-rng.uniform(0.3, 1.0, m))
    upper = tuple(rng.uniform(0.3, 1.2, m))
    cells = fs.CellList(lower, upper, capacity=2, cell_capacity=2, skin=0.1)
    want = brute_need(cells, samples)
    assert want[1] > _allocate.FIRST_CELL_CAPACITY  # the cell capacity had to grow
    assert _allocate.measure(cells, jnp.asarray(samples)) == want
    assert fs.allocate(cells, samples) == tuple(
        math.ceil(_allocate.CAPACITY_MARGIN * v) + 1 for v in want
    )
    # one instant alone
    assert _allocate.measure(cells, samples[1]) == brute_need(cells, samples[1:2])
    # the list sized by it drops nothing on the samples
    sized = cells.with_capacity(*fs.allocate(cells, samples))
    for Y in samples:
        assert not bool(sized.overflow(sized(jnp.asarray(Y))))


def test_allocate_refuses_beyond_the_limit() -> None:
    cells = fs.CellList((-1.0, -1.0), (1.0, 1.0), skin=0.1)
    Y = np.zeros((1, 40, 2))  # every subsystem in every other's box
    with pytest.raises(fs.FlatswarmError, match=r"flock: a subsystem would have 40 candidates"):
        fs.allocate(cells, Y, limit=30, name="flock")
    assert _allocate.measure(cells, Y, limit=40) == (39, 40, 40 * 39)
    with pytest.raises(fs.ShapeError, match=r"\(S, N, m\)"):
        fs.allocate(cells, np.zeros(3))


def test_sample_outputs_of_a_reference() -> None:
    def ref(t: Any) -> tuple[Any, Any]:
        y = jnp.stack([jnp.full(3, t), jnp.arange(3.0)], axis=-1)
        return jnp.stack([y, jnp.zeros((3, 2))], axis=1), jnp.zeros((3, 2))

    Ys = fs.sample_outputs(ref, 2.0)
    assert Ys.shape == (_allocate.SIZING_SAMPLES, 3, 2)
    np.testing.assert_allclose(np.asarray(Ys[:, 0, 0]), np.linspace(0.0, 2.0, 5))


# -- reruns ----------------------------------------------------------------------------------------
def test_regrow_and_run_growing() -> None:
    sizes = {"plant": (2, 4, None), "model": (1, 2, None)}
    grown, skin = _allocate.regrow(sizes, 0.2, {"model": (10, 5, 100, False)})
    assert grown == {"plant": (2, 4, None), "model": _allocate.grow((10, 5, 100))}
    assert skin == 0.2
    _, skin = _allocate.regrow(sizes, 0.2, {"plant": (3, 4, 5, True)})
    assert skin == 0.4

    calls: list[tuple[dict[str, Any], float]] = []

    def run(s: dict[str, Any], skin: float) -> str:
        calls.append((s, skin))
        if s["model"][0] < 10:
            raise fs.CapacityError("too small", {"model": (10, 2, 10, len(calls) == 1)})
        return "ok"

    assert fs.run_growing(run, sizes, 0.2) == ("ok", 1)
    assert calls[1] == ({"plant": (2, 4, None), "model": _allocate.grow((10, 2, 10))}, 0.4)
    calls.clear()
    with pytest.raises(fs.CapacityError):
        fs.run_growing(run, sizes, 0.2, fixed=True)
    assert len(calls) == 1

    def never(s: dict[str, Any], skin: float) -> str:
        calls.append((s, skin))
        raise fs.CapacityError("always", {"model": (1, 1, 1, False)})

    calls.clear()
    with pytest.raises(fs.CapacityError, match="always"):
        fs.run_growing(never, sizes, 0.2)
    assert len(calls) == 1 + _allocate.MAX_RERUNS

    def unnamed(s: dict[str, Any], skin: float) -> str:
        calls.append((s, skin))
        raise fs.CapacityError("nothing to grow", {})

    calls.clear()
    with pytest.raises(fs.CapacityError, match="nothing to grow"):
        fs.run_growing(unnamed, sizes, 0.2)
    assert len(calls) == 1


# -- a controller of its own with a neighbour list -------------------------------------------------
N = 30
BOX = ((-1.0, -1.0), (1.0, 1.0))
SKIN = 0.1


@dataclass(frozen=True, eq=False)
class Flock(AbstractController):
    """PD tracking of double integrators (y ∈ R²) that keeps a neighbour list of its own."""

    cells: fs.CellList
    stats: bool = True

    @property
    def truth_orders(self) -> int:
        return 0

    def neighbour_lists(self) -> dict[str, fs.CellList]:
        return {"flock": self.cells}

    def list_stats(self, state: NeighbourCache) -> dict[str, Any]:
        return {"flock": state.stats} if self.stats else {}

    def init(self, obs: Observation, dt: float) -> NeighbourCache:
        return cache_init(self.cells, obs.X[:, 0])

    def step(self, state: Any, t: Any, obs: Observation, reference: Any) -> Any:
        cache = cache_update(self.cells, state, obs.X[:, 0], self.cells.skin / 2)
        Zr, Vr = reference
        U = Vr - 4.0 * (obs.X[:, 0] - Zr[:, 0]) - 4.0 * (obs.X[:, 1] - Zr[:, 1])
        info = {"comm": jnp.zeros(N, jnp.int32), "lists_overflow": self.cells.overflow(cache.nb)}
        return U, cache, info


def _flock_run() -> tuple[fs.Network, np.ndarray, Any]:
    rng = np.random.default_rng(3)
    p = rng.uniform(-1.5, 1.5, (N, 2))

    def ref(t: Any) -> tuple[Any, Any]:
        Z = jnp.stack([jnp.asarray(p), jnp.zeros((N, 2))], axis=1)
        return Z, jnp.zeros((N, 2))

    plant = fs.Network(integrator_chain(2, 2), n=N, validate=False)
    return plant, p, ref


def test_a_controller_list_that_overflows_is_a_capacity_error_naming_it() -> None:
    plant, p, ref = _flock_run()
    x0 = ref(0.0)[0]
    want = brute_need(fs.CellList(*BOX, skin=SKIN), p[None])
    tiny = Flock(fs.CellList(*BOX, capacity=1, cell_capacity=64, skin=SKIN))
    with pytest.raises(fs.CapacityError, match=r"controller list 'flock' needed capacity") as exc:
        fs.simulate(plant, tiny, x0, ref, t1=0.05, dt=0.01)
    assert exc.value.needed["flock"] == (*want, False)
    # sized by the allocate step from the reference, it runs and reports its list
    sized = tiny.cells.with_capacity(*fs.allocate(tiny.cells, fs.sample_outputs(ref, 0.05)))
    res = fs.simulate(plant, Flock(sized), x0, ref, t1=0.05, dt=0.01)
    meta = res.neighbours["flock"]
    assert meta["coupling"] == "controller list 'flock'"
    assert meta["most_neighbours"] == want[0] and meta["most_edges"] == want[2]
    assert meta["capacity"] == sized.capacity and meta["builds"] == 1

    # and run_growing reruns the tiny one with what it needed
    def run(sizes: dict[str, Any], skin: float) -> fs.SimulationResult:
        cells = tiny.cells.with_capacity(*sizes["flock"])
        return fs.simulate(plant, Flock(cells), x0, ref, t1=0.05, dt=0.01)

    redone, reruns = fs.run_growing(run, {"flock": (1, 64, None)}, SKIN)
    assert reruns == 1 and redone.neighbours["flock"]["capacity"] > want[0]


def test_an_overflow_reported_without_statistics_is_still_an_error() -> None:
    plant, _, ref = _flock_run()
    blind = Flock(fs.CellList(*BOX, capacity=1, cell_capacity=64, skin=SKIN), stats=False)
    with pytest.raises(fs.CapacityError, match=r"Flock reported one at t=0.01 s") as exc:
        fs.simulate(plant, blind, ref(0.0)[0], ref, t1=0.05, dt=0.01)
    assert exc.value.needed == {}


@pytest.mark.parametrize("name", ["plant", "", "a:b"])
def test_controller_list_names_checked(name: str) -> None:
    plant, _, ref = _flock_run()

    class Bad(Flock):
        def neighbour_lists(self) -> dict[str, fs.CellList]:
            return {name: self.cells}

    bad = Bad(fs.CellList(*BOX, skin=SKIN))
    with pytest.raises(fs.FlatswarmError, match="list names"):
        fs.simulate(plant, bad, ref(0.0)[0], ref, t1=0.05, dt=0.01)


# -- FlatnessController through the interface ------------------------------------------------------
def _quadrotors(capacity: int) -> tuple[fs.Network, fs.FlatnessController, Any, Any]:
    """Four planar quadrotors hovering in a 2 × 2 block, the controller's cut-off model on a
    neighbour list of the given capacity."""
    params = load_quadrotor_params()
    n = 4
    p = np.array([[0.0, 2.0], [0.3, 2.0], [0.0, 1.0], [0.3, 1.0]])
    net = dict(n=n, params=vehicle_params(params, n), validate=False)
    plant = fs.Network(planar_quadrotor(params), coupling=downwash_coupling(params), **net)
    cpl = downwash_coupling(params, mode="approximate", cutoff=(0.5, 2.5), capacity=capacity,
                            cell_capacity=8, skin=0.2)  # fmt: skip
    ctl = fs.FlatnessController(fs.Network(planar_quadrotor(params), coupling=cpl, **net))

    def ref(t: Any) -> tuple[Any, Any]:
        Z = jnp.stack([jnp.asarray(p), *(jnp.zeros((n, 2)),) * 3], axis=1)
        return Z, jnp.zeros((n, 2))

    x0 = plant.pure_flat_to_state(*ref(jnp.asarray(0.0)))[0]
    return plant, ctl, x0, ref


def test_flatness_controller_declares_its_model_list() -> None:
    plant, ctl, x0, ref = _quadrotors(capacity=1)
    cpl = ctl.model.coupling
    assert cpl is not None and ctl.neighbour_lists() == {"model": cpl.neighbours}
    assert ctl.model_name == cpl.name and ctl.state_shape == (4, 4, 2)
    state = ctl.init(Observation(x0), 0.01)
    stats = np.asarray(ctl.list_stats(state)["model"])
    assert stats.shape == (5,) and stats[4] == 1  # one build
    _, _, info = ctl.step(state, jnp.asarray(0.0), Observation(x0), ref(0.0))
    assert bool(info["lists_overflow"])  # each vehicle has the three others in its box
    with pytest.raises(fs.CapacityError, match=re.escape(f"model {cpl.name} needed")) as exc:
        fs.simulate(plant, ctl, x0, ref, t1=0.02, dt=0.01)
    assert exc.value.needed["model"][0] == 3 and set(exc.value.needed) == {"model"}
    plant, ctl, x0, ref = _quadrotors(capacity=3)
    res = fs.simulate(plant, ctl, x0, ref, t1=0.02, dt=0.01)
    assert res.neighbours["model"]["most_neighbours"] == 3
    assert res.neighbours["model"]["coupling"] == f"controller model {cpl.name}"
    # an uncoupled model keeps no list, and the defaults cover a controller that keeps none
    nominal = fs.FlatnessController(fs.Network(planar_quadrotor(), n=4, validate=False))
    assert nominal.neighbour_lists() == {} and nominal.model_name is None
    assert nominal.list_stats(nominal.init(Observation(x0), 0.01)) == {}
    assert (
        Flock(fs.CellList(*BOX)).state_shape is None and Flock(fs.CellList(*BOX)).model_name is None
    )
