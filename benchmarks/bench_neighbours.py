"""Neighbour search: flatswarm's sort-based :class:`CellList` against jax-md's ``neighbor_list``.

Point set: the project's column formation, N vehicles in C = min(100, ceil(√N)) columns 2 m apart
and L = ceil(N / C) layers 2 m apart, x jittered by 0.3 m (numpy ``default_rng(0)``), a 0.01 m
altitude stagger between columns.

flatswarm: the downwash box ``lower = (−2.75, −0.002)``, ``upper = (2.75, 4.75)``, skin 0.2, with
K and M sized from one generous probe (need + 2). Timed: ``jax.jit(cells)(Y)``, a full search.

jax-md (when importable): ``partition.neighbor_list(space.free() displacement, box, r_cutoff =
√(2.75² + 4.75²), dr_threshold = 0.2, format=Dense)`` on the points translated into [0, box). Its
cutoff is radial, so it must circumscribe our box and keeps every direction (above and below):
a larger K. Timed: ``allocate`` once (host, not jittable), and a jitted ``update`` at positions
moved by 0.15 > dr_threshold/2, so that it rebuilds (``update`` at unmoved positions only checks
the displacement: reported as "skip"). The pairs inside the box are checked to agree.

Run: ``python benchmarks/bench_neighbours.py [--quick]`` (quick: N = 1000 only). Medians of 7
calls after one warm-up; on a shared 2-core machine the numbers are noisy.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import flatswarm  # noqa: F401  (enables float64 before any array is made)
from flatswarm import CellList

try:
    from jax_md import partition, space

    JAX_MD_ERROR: str | None = None
except Exception as exc:  # not installed, or broken against this jax
    partition = space = None
    JAX_MD_ERROR = f"{type(exc).__name__}: {exc}"

LOWER = (-2.75, -0.002)
UPPER = (2.75, 4.75)
SKIN = 0.2
R_CUTOFF = math.hypot(2.75, 4.75)  # the radius that circumscribes the box
MOVE = 0.15  # > dr_threshold / 2: forces jax-md's update to rebuild
REPEAT = 7
FULL = [1000, 10_000, 100_000]
QUICK = [1000]


def formation(n: int) -> jax.Array:
    """(N, 2) float64 positions of the column formation."""
    c = min(100, math.ceil(math.sqrt(n)))
    layers = math.ceil(n / c)
    i = np.arange(n)
    noise = np.random.default_rng(0).standard_normal(n)
    x = 2.0 * (i % c - (c - 1) / 2) + 0.3 * noise
    y = 2.0 * (layers - i // c) - 0.01 * (i % c)
    return jnp.asarray(np.stack([x, y], axis=1), dtype=jnp.float64)


def median_ms(fn: Callable[[], Any], repeat: int = REPEAT) -> float:
    """Median wall time [ms] of ``repeat`` calls of ``fn`` after one warm-up."""
    jax.block_until_ready(fn())
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(runs)


def in_box_pairs(Y: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Pair keys i·N + j of the pairs whose separation y_j − y_i lies inside the (unskinned) box."""
    d = Y[j] - Y[i]
    inside = np.all((d > np.asarray(LOWER)) & (d < np.asarray(UPPER)), axis=1)
    return np.unique(i[inside].astype(np.int64) * len(Y) + j[inside])


def bench_flatswarm(Y: jax.Array) -> dict[str, Any]:
    """Time flatswarm's CellList at capacities sized from a generous probe."""
    probe = CellList(lower=LOWER, upper=UPPER, capacity=64, cell_capacity=64, skin=SKIN)
    nb = probe(Y)
    need, occupancy, _ = probe.needed(nb)  # the largest count and occupancy (host ints)
    cells = CellList(
        lower=LOWER, upper=UPPER, capacity=need + 2, cell_capacity=occupancy + 2, skin=SKIN
    )
    search = jax.jit(cells)
    nb = search(Y)
    ms = median_ms(lambda: search(Y))
    idx, mask = np.asarray(nb.idx), np.asarray(nb.mask)
    rows = np.broadcast_to(np.arange(len(Y))[:, None], idx.shape)
    pairs = in_box_pairs(np.asarray(Y), rows[mask], idx[mask])
    return {
        "ms": ms,
        "K": cells.capacity,
        "M": cells.cell_capacity,
        "overflow": bool(cells.overflow(nb)),
        "pairs": pairs,
    }


def bench_jax_md(Y: jax.Array) -> dict[str, Any]:
    """Time jax-md's dense neighbour list (allocate on the host, jitted update)."""
    margin = R_CUTOFF + SKIN + 1.0
    P = Y - jnp.min(Y, axis=0) + margin  # inside [0, box) with room for the move
    box = np.asarray(jnp.max(P, axis=0)) + margin + MOVE
    displacement, _ = space.free()
    neighbor_fn = partition.neighbor_list(
        displacement,
        box=jnp.asarray(box),
        r_cutoff=R_CUTOFF,
        dr_threshold=SKIN,
        fractional_coordinates=False,
        format=partition.Dense,
    )
    t0 = time.perf_counter()
    nbrs = neighbor_fn.allocate(P)
    jax.block_until_ready(nbrs.idx)
    allocate_ms = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    jax.block_until_ready(neighbor_fn.allocate(P).idx)
    reallocate_ms = 1e3 * (time.perf_counter() - t0)
    update = jax.jit(neighbor_fn.update)
    moved = P + MOVE
    rebuilt = update(moved, nbrs)
    update_ms = median_ms(lambda: update(moved, nbrs).idx)
    skip_ms = median_ms(lambda: update(P, nbrs).idx)
    n = len(Y)
    idx = np.asarray(nbrs.idx)
    rows = np.broadcast_to(np.arange(n)[:, None], idx.shape)
    real = idx < n
    need = int(real.sum(axis=1).max())
    pairs = in_box_pairs(np.asarray(P), rows[real], idx[real])
    return {
        "allocate_ms": allocate_ms,
        "reallocate_ms": reallocate_ms,
        "update_ms": update_ms,
        "skip_ms": skip_ms,
        "K": idx.shape[1],
        "need": need,
        "cell_capacity": nbrs.cell_list_capacity,
        "overflow": bool(nbrs.did_buffer_overflow) or bool(rebuilt.did_buffer_overflow),
        "rebuilt": bool(jnp.all(rebuilt.reference_position == moved)),
        "pairs": pairs,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1000 only")
    args = ap.parse_args()
    sizes = QUICK if args.quick else FULL

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, x64 = {jax.config.x64_enabled}")
    if JAX_MD_ERROR is not None:
        print(f"jax-md not importable ({JAX_MD_ERROR}): its columns read n/a")
    print(
        f"box lower={LOWER} upper={UPPER} skin={SKIN}; jax-md r_cutoff={R_CUTOFF:.3f} "
        f"dr_threshold={SKIN}; ms are medians of {REPEAT} after a warm-up (noisy machine)"
    )
    print("== neighbour search: flatswarm CellList vs jax-md neighbor_list (Dense) ==")
    head = (
        f"{'N':>7} {'flatswarm ms':>12} {'jax-md upd ms':>13} {'skip ms':>8} {'alloc ms':>9} "
        f"{'realloc':>8} {'K fs':>5} {'M fs':>5} {'K jmd':>6} {'need jmd':>8} {'ratio':>6}  check"
    )
    print(head)
    print("-" * len(head))
    for n in sizes:
        Y = formation(n)
        fs = bench_flatswarm(Y)
        if JAX_MD_ERROR is None:
            md = bench_jax_md(Y)
            same = np.array_equal(fs["pairs"], md["pairs"])
            flags = [
                f"{len(fs['pairs'])} pairs in box " + ("agree" if same else "DIFFER"),
                "jmd overflow" if md["overflow"] else "jmd no overflow",
            ]
            if fs["overflow"]:
                flags.append("fs OVERFLOW")
            if not md["rebuilt"]:
                flags.append("jmd did not rebuild")
            cols = (
                f"{md['update_ms']:13.2f} {md['skip_ms']:8.2f} {md['allocate_ms']:9.1f} "
                f"{md['reallocate_ms']:8.1f} "
                f"{fs['K']:5d} {fs['M']:5d} {md['K']:6d} {md['need']:8d} "
                f"{md['update_ms'] / fs['ms']:6.2f}  {', '.join(flags)}"
            )
        else:
            na = "n/a"
            cols = (
                f"{na:>13} {na:>8} {na:>9} {na:>8} {fs['K']:5d} {fs['M']:5d} "
                f"{na:>6} {na:>8} {na:>6}  " + ("fs OVERFLOW" if fs["overflow"] else "")
            )
        print(f"{n:7d} {fs['ms']:12.2f} {cols}".rstrip(), flush=True)
    print(
        "ratio = jax-md update (rebuild) / flatswarm; skip = jax-md update at unmoved positions "
        "(displacement check only);\nalloc = jax-md's first allocate (with its compiles), "
        "realloc = a second one; K jmd includes its 1.25 capacity multiplier, "
        "need jmd is its true maximum"
    )


if __name__ == "__main__":
    main()
