"""A pairwise coupling on a declared static graph: its edges (j, i) as padded in-neighbour lists.

``Coupling(pair=..., edges=...)`` sums ``pair`` over the declared in-edges of each subsystem
only, Δ^i = Σ_{(j, i) ∈ E} pair(x^j, x^i, p_j, p_i): a chain, a cascade or a platoon, where
``pair`` itself need not know the indices. The edges become, once per N, the same
:class:`~flatswarm.Neighbours` a cell list yields (capacity = the largest in-degree, padding
slots hold i itself), so every neighbour-list path (the sums, the top-down pass, the
communication sets, the per-agent step) runs on them unchanged. They are constants: no search,
no overflow, nothing recompiles.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .._errors import ShapeError, StructureError
from .._types import Array
from ..neighbours._cells import Neighbours

#: ``edges=``: an integer (E, 2) array of (j, i), or ``edges(n) -> (E, 2)`` for any N.
Edges = np.ndarray | Array | Callable[[int], object] | tuple[tuple[int, int], ...]


def chain_edges(n: int) -> np.ndarray:
    """The edges (i − 1, i), i = 1..n−1, of a chain (a cascade, a platoon): (n − 1, 2) int32."""
    i = np.arange(1, max(int(n), 1), dtype=np.int32)
    return np.stack([i - 1, i], axis=1).reshape(-1, 2)


def as_edges(got: object, name: str, n: int | None = None) -> np.ndarray:
    """An integer (E, 2) array of edges (j, i), checked; indices in 0..n−1 when n is given.

    Raises one :class:`ShapeError` naming the first bad edge: a wrong shape or dtype, an index
    out of range, a self-loop or a repeated edge (which would be summed twice).
    """
    arr = np.asarray(got)
    if arr.size == 0:
        arr = arr.reshape(0, 2).astype(np.int32)
    if not np.issubdtype(arr.dtype, np.integer) or arr.ndim != 2 or arr.shape[1] != 2:
        raise ShapeError(
            f"{name}: edges must be an integer (E, 2) array of edges (j, i), got dtype "
            f"{arr.dtype} and shape {arr.shape}"
        )
    top = np.inf if n is None else n - 1
    for j, i in arr.tolist():
        if j < 0 or i < 0 or j > top or i > top:
            span = "(indices are >= 0)" if n is None else f"0..{n - 1} (N = {n})"
            raise ShapeError(f"{name}: edge (j={j}, i={i}) is out of range {span}")
        if j == i:
            raise ShapeError(f"{name}: edge (j={j}, i={i}) is a self-loop; Δ^i sums over j ≠ i")
    _, first, counts = np.unique(arr, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        j, i = arr[int(np.min(first[counts > 1]))]
        raise ShapeError(f"{name}: edge (j={j}, i={i}) is given twice; it would be summed twice")
    return arr.astype(np.int32)


def check_order(arr: np.ndarray, name: str) -> None:
    """Raise if an edge (j, i) has j > i: the index order is then not an acyclic order (Def. 1)."""
    late = np.flatnonzero(arr[:, 0] > arr[:, 1])
    if late.size:
        j, i = arr[late[0]]
        raise StructureError(
            f"{name}: edge (j={j}, i={i}) has j > i, but a 'lower' coupling without an order key "
            "needs j < i on every edge (the index order is its acyclic order)"
        )


def edge_array(edges: Edges, n: int, name: str, ordered: bool = False) -> np.ndarray:
    """The (E, 2) edges of an N-subsystem network: ``edges`` itself, or ``edges(n)``; checked,
    and with ``ordered`` also j < i on every edge (:func:`check_order`)."""
    got = edges(n) if callable(edges) else edges
    arr = as_edges(got, name, n)
    if ordered:
        check_order(arr, name)
    return arr


def static_neighbours(edges: Edges, n: int, name: str, ordered: bool = False) -> Neighbours:
    """Constant padded in-neighbour lists of the graph: ``idx[i]`` the sources j of (j, i).

    Capacity K = the largest in-degree (at least 1); the flat edge list (sorted by i) is kept
    too, so that the sums run over E pairs, not N·K.
    """
    arr = edge_array(edges, n, name, ordered)
    arr = arr[np.lexsort((arr[:, 0], arr[:, 1]))]  # by i, then j
    src, dst = arr[:, 0], arr[:, 1]
    deg = np.bincount(dst, minlength=n).astype(np.int32)
    K = max(int(deg.max()) if deg.size else 0, 1)
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    slot = np.arange(len(arr)) - start[dst]
    idx = np.repeat(np.arange(n, dtype=np.int32)[:, None], K, axis=1)
    idx[dst, slot] = src
    mask = np.zeros((n, K), bool)
    mask[dst, slot] = True
    out = Neighbours(
        jnp.asarray(idx), jnp.asarray(mask), jnp.asarray(deg), jnp.asarray(0, jnp.int32)
    )
    if not len(arr):
        return out
    live = jnp.ones(len(arr), bool)
    return out._replace(src=jnp.asarray(src), dst=jnp.asarray(dst), live=live)


def adjacency(edges: Edges, n: int, name: str, ordered: bool = False) -> np.ndarray:
    """The declared graph as a boolean (N, N) numpy matrix, ``A[j, i]`` = edge (j, i)."""
    arr = edge_array(edges, n, name, ordered)
    A = np.zeros((n, n), bool)
    A[arr[:, 0], arr[:, 1]] = True
    return A


def local_neighbours(lists: Neighbours, ids: Array, mask: Array) -> Neighbours:
    """One agent's view of the lists: slot a's in-neighbours among its own members, by slot.

    Args:
        lists: the network's static lists (N, K).
        ids: (C,) global ids of the members (padding: any id, masked out).
        mask: (C,) True for real members.

    Returns:
        (C, K) lists in the members' slots; an in-neighbour that is not a member is masked out
        (the members hold the information set, so the rows the agent needs are complete).
    """
    gj = lists.idx[ids]  # (C, K) global sources of each member's in-edges
    hit = (ids[None, None, :] == gj[..., None]) & mask[None, None, :]  # (C, K, C)
    found = jnp.any(hit, axis=-1)
    own = jnp.broadcast_to(jnp.arange(ids.shape[0], dtype=jnp.int32)[:, None], gj.shape)
    idx = jnp.where(found, jnp.argmax(hit, axis=-1).astype(jnp.int32), own)
    keep = lists.mask[ids] & found & mask[:, None]
    return Neighbours(idx, keep, jnp.sum(keep, axis=1).astype(jnp.int32), jnp.asarray(0, jnp.int32))
