"""The allocate step: capacities of neighbour lists from sample states, and reruns that grow them.

A :class:`~flatswarm.CellList`'s capacities are fixed at trace time, so, as with jax-md's
``neighbor_list(...).allocate(position)``, they are chosen on the host before a run: from sample
flat outputs (e.g. the reference at a few instants, :func:`sample_outputs`), the most candidates
of one subsystem, the fullest run of cells and the candidates in all (:func:`measure`), plus a
margin (:func:`allocate`). The run may still meet more neighbours than the samples held; the
simulator then raises :class:`~flatswarm.CapacityError` with what each list needed, and
:func:`run_growing` redoes the run with those capacities (and a doubled skin if a list went
stale), at most ``MAX_RERUNS`` times. Nothing here runs inside jit.

Capacities travel as ``{list name: (K, M, E)}``: K the capacity, M the cell capacity and E the
edge capacity of :class:`~flatswarm.CellList` (a list that keeps no edge list ignores E). The
names are those of :class:`~flatswarm.CapacityError`'s ``needed``: "plant" for the plant's list,
and the names a controller gives its own (``AbstractController.neighbour_lists``, e.g. "model").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, ShapeError
from .._types import Array
from ._cells import CapacityError, CellList

#: Margin on the neighbour counts seen in the samples (and on those a rerun asks for).
CAPACITY_MARGIN = 1.15
#: Instants of a reference at which :func:`sample_outputs` samples the flat outputs.
SIZING_SAMPLES = 5
#: Most reruns of :func:`run_growing` after a neighbour-list overflow.
MAX_RERUNS = 2
#: Cell capacity of the first search of :func:`measure` (grown while a run of cells is full).
FIRST_CELL_CAPACITY = 16

#: Capacities (K, M, E) of one list; E None where the list keeps no edge list.
Sizes = tuple[int, int, int | None]
R = TypeVar("R")


def sample_outputs(
    reference: Callable[[Array], tuple[Array, Array]], t1: float, count: int = SIZING_SAMPLES
) -> Array:
    """The flat outputs y = z_1 of ``reference(t) -> (Z_ref (N, r, m), V_ref)`` at ``count``
    instants evenly spaced over [0, t1], (count, N, m): samples for :func:`allocate`."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise FlatswarmError(f"sample_outputs: count must be an integer >= 1, got {count!r}")
    ts = jnp.linspace(0.0, t1, count)
    return jax.jit(jax.vmap(lambda t: reference(t)[0][:, 0]))(ts)


def measure(
    cells: CellList, samples: Array, *, limit: int | None = None, name: str = "neighbour list"
) -> tuple[int, int, int]:
    """What held every candidate in the samples: (most candidates of one subsystem, fullest run
    of cells, candidates in all), each at least 1, with no margin.

    Args:
        cells: the list's search (its box, skin and axes; its capacities are not used).
        samples: flat outputs (S, N, m), or one instant (N, m).
        limit: refuse (FlatswarmError) a list whose K or M would exceed it, before searching
            with a cell capacity that large (None: no limit).
        name: the list's name in that error.
    """
    if not isinstance(cells, CellList):
        raise ShapeError(f"measure needs a CellList, got {type(cells).__name__}")
    Ys = jnp.asarray(samples)
    if Ys.ndim == 2:
        Ys = Ys[None]
    if Ys.ndim != 3 or Ys.shape[0] < 1 or Ys.shape[1] < 1:
        raise ShapeError(f"samples must have shape (S, N, m) or (N, m), got {tuple(Ys.shape)}")
    n = Ys.shape[1]
    # counts and occupancy are true sizes whatever K is; only a run of cells read to its end
    # needs a second look with a larger cell capacity.
    M = FIRST_CELL_CAPACITY
    while True:
        # Counts alone (CellList.count): sizing needs no list, so none is compacted.
        count = jax.jit(cells.with_capacity(4, M).count)
        got = np.max(np.stack([np.asarray(count(Ys[s])) for s in range(Ys.shape[0])]), axis=0)
        need = (max(int(got[0]), 1), max(int(got[1]), 1), max(int(got[2]), 1))
        if limit is not None and max(need[:2]) > limit:
            raise FlatswarmError(
                f"{name}: a subsystem would have {max(need[:2])} candidates inside its box "
                f"(most {limit}): the box is too large for this density of subsystems"
            )
        if need[1] <= M or M >= n:
            return need
        M = min(4 * need[1], n)


def grow(need: Sequence[int], margin: float = CAPACITY_MARGIN) -> tuple[int, int, int]:
    """(K, M, E) for a list that needed ``need`` = (K, M, E, ...): each ⌈margin·v⌉ + 1."""
    K, M, E = (math.ceil(margin * v) + 1 for v in need[:3])
    return (K, M, E)


def allocate(
    cells: CellList,
    samples: Array,
    *,
    margin: float = CAPACITY_MARGIN,
    limit: int | None = None,
    name: str = "neighbour list",
) -> tuple[int, int, int]:
    """The capacities (K, M, E) a list needs for the sample flat outputs (S, N, m), with the
    margin: :func:`grow` of :func:`measure` (``limit``, ``name``: as there).

    ``cells.with_capacity(*allocate(cells, samples))`` is the list sized for them.
    """
    return grow(measure(cells, samples, limit=limit, name=name), margin)


def regrow(
    sizes: Mapping[str, Sizes],
    skin: float,
    needed: Mapping[str, tuple[int, int, int, bool]],
    margin: float = CAPACITY_MARGIN,
) -> tuple[dict[str, Sizes], float]:
    """The capacities after an overflow: every list in ``needed`` (a CapacityError's) at
    :func:`grow` of what it needed, the others kept, and the skin doubled if a list went stale."""
    grown: dict[str, Sizes] = dict(sizes)
    grown.update({k: grow(v[:3], margin) for k, v in needed.items()})
    stale = any(v[3] for v in needed.values())
    return grown, 2.0 * skin if stale else skin


def run_growing(
    run: Callable[[dict[str, Sizes], float], R],
    sizes: Mapping[str, Sizes],
    skin: float,
    *,
    fixed: bool = False,
    max_reruns: int = MAX_RERUNS,
) -> tuple[R, int]:
    """``run(sizes, skin)``, redone with :func:`regrow`'s capacities after a CapacityError, at
    most ``max_reruns`` times; ``fixed``: raise at once. Returns the result and the reruns.

    ``run`` builds its lists from ``sizes[name]`` (K, M, E) and ``skin`` and runs (e.g.
    ``simulate``); an error that names no list it could grow is raised at once.
    """
    reruns = 0
    current, at = dict(sizes), float(skin)
    while True:
        try:
            return run(current, at), reruns
        except CapacityError as exc:
            if fixed or reruns >= max_reruns or not exc.needed:
                raise
            current, at = regrow(current, at, exc.needed)
            reruns += 1
