"""Fixed-capacity neighbour lists, built inside jit by a sorted cell list: O(N·K), never all-pairs.

A pairwise coupling whose ``pair(x_j, x_i, p_j, p_i)`` vanishes outside a box of the separation
δ = y^j − y^i of the flat outputs (positions) declares that box as a :class:`CellList`. Every
evaluation then gathers at most K candidates per subsystem instead of N.

The search hashes each y into a grid of cells as large as the box (plus a skin), sorts the cell
keys once, and reads the cells each subsystem's box can reach with ``searchsorted``, a row at
a time (the cells of a row along the first coordinate are one run of the sorted keys):
O(N log N) work and O(N·3^(m−1)·M) memory, M the capacity of one such run. Nothing of size N²
is made. Both capacities are fixed at trace time, so a change of neighbours never recompiles;
what did not fit is counted,
not dropped silently: :attr:`Neighbours.counts` and :attr:`Neighbours.occupancy` report the true
sizes, and the simulator turns an overflow into an error naming the capacity needed. The
capacities are sized before a run, and regrown after an overflow, in ``_allocate.py``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ._compact import first_true

#: Fewest bits per cell coordinate for which the search packs the index into the sort key.
PACK_MIN_BITS = 16


class Neighbours(NamedTuple):
    """Padded in-neighbour candidates of every subsystem.

    Attributes:
        idx: (N, K) int32: candidates j of subsystem i; padding slots hold i itself.
        mask: (N, K) bool: True for real candidates.
        counts: (N,) int32: candidates inside i's box, which exceeds K when some did not fit.
        occupancy: () int32: most subsystems found in one run of cells looked up (the cell
            capacity needed).
        src, dst, live: optional flat edge list (E,) of the same candidates, sorted by dst, with
            padding marked by ``live`` False: a sum over it costs the actual number of pairs, not
            N·K, which matters when a few subsystems have many more neighbours than most.
    """

    idx: Array
    mask: Array
    counts: Array
    occupancy: Array
    src: Array | None = None
    dst: Array | None = None
    live: Array | None = None


def all_others(n: int) -> Neighbours:
    """Every other subsystem as a candidate (K = N − 1, at least 1): the all-pairs structure."""
    k = max(n - 1, 1)
    j = np.arange(n)[:, None] + 1 + np.arange(k)[None, :]
    idx = np.where(n > 1, j % n, 0).astype(np.int32)
    mask = np.broadcast_to(np.arange(k) < n - 1, (n, k))
    count = np.full(n, n - 1, np.int32)
    return Neighbours(jnp.asarray(idx), jnp.asarray(mask), jnp.asarray(count), jnp.asarray(0))


@dataclass(frozen=True)
class CellList:
    """Neighbour search for a coupling that acts only inside a box of the separation.

    Subsystem j is a candidate of i iff ``lower − skin < y^j − y^i < upper + skin`` in every
    boxed coordinate (y = x_1, the flat output, e.g. position; all of its m coordinates, or the
    ``axes`` given).

    Args:
        lower, upper: corners of the box [units of y], one value per boxed coordinate (m
            values, or one per entry of ``axes``); ``lower < upper``. Downwash on i comes
            from vehicles above it within the plant's reach: ``lower = (−R_x, 0)``,
            ``upper = (R_x, R_y)``.
        capacity: K, most candidates kept per subsystem.
        cell_capacity: M, most subsystems read from one run of cells (a row of the cells along
            the first coordinate that the box reaches).
        edge_capacity: E, most candidates in all, kept as a flat edge list as well (None: none);
            the couplings' sums then run over E pairs instead of N·K.
        skin: margin [units of y] added to the box, so that one list stays valid while the
            subsystems move by less than skin/2 each (across the stages of one RK4 step).
        axes: the coordinates of y the box constrains (None: all of them). A coupling that
            acts within a box of positions but whose y also holds an unbounded angle (a 3D
            quadrotor's y = (p, ψ)) boxes the positions alone: ``axes=(0, 1, 2)``.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    capacity: int = 16
    cell_capacity: int = 8
    skin: float = 0.0
    edge_capacity: int | None = None
    axes: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.lower)
        hi = tuple(float(v) for v in self.upper)
        if len(lo) != len(hi) or not lo:
            raise FlatswarmError(
                f"CellList: lower and upper need one value per coordinate, got {lo} and {hi}"
            )
        if not all(
            math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(lo, hi, strict=True)
        ):
            raise FlatswarmError(f"CellList: need finite lower < upper, got {lo} and {hi}")
        for name in ("capacity", "cell_capacity"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise FlatswarmError(f"CellList: {name} must be an integer >= 1, got {v!r}")
        e = self.edge_capacity
        if e is not None and (isinstance(e, bool) or not isinstance(e, (int, np.integer)) or e < 1):
            raise FlatswarmError(f"CellList: edge_capacity must be an integer >= 1, got {e!r}")
        if e is not None:
            object.__setattr__(self, "edge_capacity", int(e))
        s = self.skin
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 <= s < math.inf:
            raise FlatswarmError(f"CellList: skin must be a finite number >= 0, got {s!r}")
        if self.axes is not None:
            try:
                ax = tuple(self.axes)
            except TypeError:
                ax = ()
            if (
                len(ax) != len(lo)
                or len(set(ax)) != len(ax)
                or not all(
                    isinstance(a, (int, np.integer)) and not isinstance(a, bool) and a >= 0
                    for a in ax
                )
            ):
                raise FlatswarmError(
                    f"CellList: axes must be {len(lo)} distinct coordinate indices >= 0 (one per "
                    f"box coordinate), got {self.axes!r}"
                )
            object.__setattr__(self, "axes", tuple(int(a) for a in ax))
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "capacity", int(self.capacity))
        object.__setattr__(self, "cell_capacity", int(self.cell_capacity))
        object.__setattr__(self, "skin", float(s))

    @property
    def dim(self) -> int:
        """The number of boxed coordinates (m, or ``len(axes)``)."""
        return len(self.lower)

    @property
    def cell(self) -> tuple[float, ...]:
        """Cell edge per coordinate: a quarter of the (skinned) box along the first coordinate,
        whose cells are read as one run, and half of it along the others, so that the cells
        read cover at most 1.5 times the box along each coordinate."""
        return tuple(
            (b - a + 2 * self.skin) / (4.0 if d == 0 else 2.0)
            for d, (a, b) in enumerate(zip(self.lower, self.upper, strict=True))
        )

    def project(self, Y: Array) -> Array:
        """The coordinates of Y (..., m) that the box constrains (..., dim)."""
        Y = jnp.asarray(Y)
        if self.axes is None:
            return Y
        if max(self.axes) >= Y.shape[-1]:
            raise FlatswarmError(
                f"CellList boxes coordinates {self.axes} of y, but y has {Y.shape[-1]} "
                f"(shape {tuple(Y.shape)})"
            )
        return Y[..., jnp.asarray(self.axes)]

    def with_capacity(
        self, capacity: int, cell_capacity: int | None = None, edge_capacity: int | None = None
    ) -> CellList:
        """The same search with other capacities (the edge list is kept only if given)."""
        return replace(
            self,
            capacity=int(capacity),
            cell_capacity=int(self.cell_capacity if cell_capacity is None else cell_capacity),
            edge_capacity=edge_capacity,
        )

    def overflow(self, nb: Neighbours) -> Array:
        """() bool: True if some candidate was dropped (any capacity too small)."""
        over = (jnp.max(nb.counts) > self.capacity) | (nb.occupancy > self.cell_capacity)
        if self.edge_capacity is not None:
            over = over | (jnp.sum(nb.counts) > self.edge_capacity)
        return over

    def __call__(self, Y: Array) -> Neighbours:
        """Neighbours of every subsystem from the flat outputs Y (N, m); jittable, O(N log N)."""
        cand, inbox, occ = self._candidates(Y)
        N, K = cand.shape[0], self.capacity
        count = jnp.sum(inbox, axis=1, dtype=jnp.int32)
        # The first K candidates in slot order (a top_k or a row sort here costs 40 times more
        # on the CPU, and a running count with a scatter 3 to 20 times more, measured).
        slot, mask = first_true(inbox, K)
        ids = jnp.arange(N, dtype=jnp.int32)
        idx = jnp.where(mask, jnp.take_along_axis(cand, slot, axis=1), ids[:, None])
        occupancy = jnp.max(occ).astype(jnp.int32)
        if self.edge_capacity is None:
            return Neighbours(idx, mask, count, occupancy)
        E = self.edge_capacity
        flat = mask.reshape(-1)
        at = jnp.where(flat, jnp.cumsum(flat) - 1, E)  # row-major: dst comes out sorted
        src = jnp.zeros(E, jnp.int32).at[at].set(idx.reshape(-1), mode="drop")
        dst = (
            jnp.zeros(E, jnp.int32)
            .at[at]
            .set(jnp.repeat(jnp.arange(N, dtype=jnp.int32), K), mode="drop")
        )
        live = jnp.arange(E) < jnp.sum(flat)
        # padding edges point at the last subsystem so that dst stays sorted
        dst = jnp.where(live, dst, N - 1)
        src = jnp.where(live, src, N - 1)
        return Neighbours(idx, mask, count, occupancy, src, dst, live)

    def count(self, Y: Array) -> Array:
        """(3,) int64 at Y (N, m): what :meth:`needed` reads from a list (the most candidates of
        one subsystem, the fullest run of cells, the candidates in all), without building it."""
        _, inbox, occ = self._candidates(Y)
        count = jnp.sum(inbox, axis=1, dtype=jnp.int64)
        return jnp.stack([jnp.max(count), jnp.max(occ).astype(jnp.int64), jnp.sum(count)])

    def _candidates(self, Y: Array) -> tuple[Array, Array, Array]:
        """Every subsystem's S slots: (candidates (N, S), in the box (N, S), runs' sizes)."""
        Y = jax.lax.stop_gradient(self.project(Y))
        N, m = Y.shape
        if m != self.dim:
            raise FlatswarmError(
                f"CellList has a box of {self.dim} coordinates, but y has {m} (shape {Y.shape})"
            )
        M = self.cell_capacity
        # The m integer cell coordinates and the index are packed in one int64: one sort of
        # a single array is 7x cheaper than an argsort on the CPU (61 vs 460 ms at 10^6,
        # measured), and ties break by index, as a stable argsort's do. Unless that leaves
        # fewer than 2^16 cells per coordinate (3D beyond 2^15 subsystems): then an argsort.
        ib = max(1, (N - 1).bit_length())
        pack = (63 - ib) // m >= PACK_MIN_BITS
        bits = (63 - ib) // m if pack else 62 // m
        lim = 2 ** (bits - 1)
        cell = jnp.asarray(self.cell)
        lo = jnp.asarray(self.lower) - self.skin
        hi = jnp.asarray(self.upper) + self.skin

        def cells_of(P: Array) -> Array:
            # Clipped inside the key range; far-away subsystems sharing a clipped cell are only
            # extra candidates, which the box test below removes. The offset is added in int64:
            # in float64, 2^61 + c is 2^61 for every small c (all of m = 1 in one cell).
            c = jnp.clip(jnp.floor(P / cell[None]), -lim + 1, lim - 2)
            return c.astype(jnp.int64) + lim

        weights = jnp.asarray([2 ** (bits * d) for d in range(m)], jnp.int64)
        keys = cells_of(Y) @ weights
        # int32 indices: half the bytes of every gather below (N < 2^31)
        if pack:
            packed = jnp.sort((keys << ib) | jnp.arange(N, dtype=jnp.int64))
            order = (packed & ((1 << ib) - 1)).astype(jnp.int32)
            sorted_keys = packed >> ib
        else:
            order = jnp.argsort(keys).astype(jnp.int32)
            sorted_keys = keys[order]
        # Cells along the first coordinate have consecutive keys, so the cells of one row that
        # the box can reach are one run of the sorted keys: two binary searches per row, and
        # 3^(m−1) rows (the box spans at most three cells of half its size elsewhere).
        first, last = cells_of(Y + lo[None]), cells_of(Y + hi[None])  # (N, m)
        rows = jnp.asarray(list(itertools.product((0, 1, 2), repeat=m - 1)), jnp.int64)
        rows = rows.reshape(3 ** (m - 1), m - 1)  # one empty row for m = 1
        other = first[:, None, 1:] + rows[None]  # (N, R, m-1)
        rest = other @ weights[1:]  # (N, R)
        key_lo = (first[:, 0] * weights[0])[:, None] + rest
        key_hi = (last[:, 0] * weights[0])[:, None] + rest
        start = jnp.searchsorted(sorted_keys, key_lo.reshape(N, -1), side="left")
        end = jnp.searchsorted(sorted_keys, key_hi.reshape(N, -1), side="right")
        start, end = start.astype(jnp.int32), end.astype(jnp.int32)
        occ = end - start
        slot = start[..., None] + jnp.arange(M, dtype=jnp.int32)[None, None]  # (N, 3^(m-1), M)
        cand = order[jnp.minimum(slot, N - 1)].reshape(N, -1)
        found = (jnp.arange(M)[None, None] < occ[..., None]).reshape(N, -1)
        d = Y[cand] - Y[:, None, :]
        inbox = jnp.all((d > lo[None, None]) & (d < hi[None, None]), axis=-1)
        ids = jnp.arange(N, dtype=jnp.int32)
        return cand, inbox & found & (cand != ids[:, None]), occ

    def needed(self, nb: Neighbours) -> tuple[int, int, int]:
        """(capacity, cell_capacity, edge_capacity) that would have held everything (host)."""
        count = np.asarray(nb.counts)
        occupancy = int(np.asarray(nb.occupancy))
        return max(int(count.max()), 1), max(occupancy, 1), max(int(count.sum()), 1)


class NeighbourCache(NamedTuple):
    """A neighbour list carried through a scan and rebuilt only when it may have gone stale.

    The list stays valid while no subsystem has moved more than skin/2 since it was built
    (Verlet's rule), so it is rebuilt when one has; a search per step costs more than the
    couplings it serves at 10^5 subsystems.

    Attributes:
        nb: the current list.
        at: (N, dim) flat outputs where it was built (the boxed coordinates).
        worst: (4,) int32: over every build, the most candidates of one subsystem, the fullest
            cell and the most candidates in all; and 1 if a list was ever used beyond its skin.
        builds: () int32: searches so far.
    """

    nb: Neighbours
    at: Array
    worst: Array
    builds: Array

    @property
    def stats(self) -> Array:
        """(5,) int32: ``worst`` then ``builds``, a list's statistics as the simulator reports
        them (``AbstractController.list_stats``)."""
        return jnp.concatenate([self.worst, self.builds[None]])


def cache_init(cells: CellList, Y: Array) -> NeighbourCache:
    """Build the first list at Y (N, m)."""
    Y = jax.lax.stop_gradient(jnp.asarray(Y))
    nb = cells(Y)
    Y = cells.project(Y)
    worst = jnp.stack(
        [jnp.max(nb.counts), nb.occupancy, jnp.sum(nb.counts), jnp.asarray(0, jnp.int32)]
    )
    return NeighbourCache(nb, Y, worst.astype(jnp.int32), jnp.asarray(1, jnp.int32))


def displacement(cells: CellList, cache: NeighbourCache, Y: Array) -> Array:
    """() largest move of one subsystem since the list was built (in the boxed coordinates)."""
    return jnp.max(jnp.linalg.norm(jax.lax.stop_gradient(cells.project(Y)) - cache.at, axis=-1))


def cache_update(cells: CellList, cache: NeighbourCache, Y: Array, limit: float) -> NeighbourCache:
    """Rebuild at Y if some subsystem moved more than ``limit`` (≤ skin/2) since the last build."""

    def rebuild(c: NeighbourCache) -> NeighbourCache:
        new = cache_init(cells, Y)
        worst = jnp.maximum(c.worst, new.worst)
        return NeighbourCache(new.nb, new.at, worst, c.builds + 1)

    with jax.named_scope("lists"):  # a profile's name for it (bench_profile.py)
        return jax.lax.cond(displacement(cells, cache, Y) > limit, rebuild, lambda c: c, cache)


def mark_stale(cells: CellList, cache: NeighbourCache, Y: Array) -> NeighbourCache:
    """Flag the cache if Y lies beyond the skin of the list it was evaluated with."""
    stale = (displacement(cells, cache, Y) > cells.skin / 2).astype(jnp.int32)
    return cache._replace(worst=cache.worst.at[3].max(stale))


class CapacityError(FlatswarmError):
    """A neighbour list was too small during a run: some neighbour would have been dropped.

    Attributes:
        needed: ``{list: (capacity, cell_capacity, edge_capacity, stale)}`` actually required
            ("plant", or the name a controller gives its list, e.g. "model"); empty when a
            controller reported an overflow without its lists' statistics.
    """

    def __init__(self, message: str, needed: dict[str, tuple[int, int, int, bool]]) -> None:
        super().__init__(message)
        self.needed = needed
