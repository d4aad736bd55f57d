"""Graph sets of Section 4: k-hop in-neighbourhoods, ancestors, and the information sets S^i_k.

All functions take a boolean adjacency ``A`` of shape (N, N) with ``A[j, i]`` True iff edge (j, i)
and return boolean membership matrices ``M[i, j]`` (True iff j belongs to the set of i).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np


def k_hop(A: np.ndarray, k: int) -> np.ndarray:
    """Nodes within k hops upstream of each node, itself included: M[i, j] iff j ∈ N^{≤k}(i).

    The paper's N^k is read cumulatively (N^0 = {i}); this is what Corollary 2 needs, since
    S^i_k always contains i itself.
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    N = A.shape[0]
    M = np.eye(N, dtype=bool)
    In = A.T.astype(bool)  # In[i, j]: edge j -> i
    for _ in range(k):
        new = M | ((M.astype(np.int64) @ In.astype(np.int64)) > 0)
        if np.array_equal(new, M):
            break
        M = new
    return M


def ancestors(A: np.ndarray) -> np.ndarray:
    """Anc(i), itself included: M[i, j] iff there is a directed path j -> … -> i."""
    return k_hop(A, A.shape[0])


def information_sets(
    A: np.ndarray,
    r: int,
    reads: Mapping[int, Iterable[int]],
    structure: str,
    perm: np.ndarray | None = None,
) -> np.ndarray:
    """Sets S^i_k needed to evaluate Φ^i_k, k = 1..r+1, by the recursion behind Corollaries 1–2.

    Args:
        A: adjacency (N, N).
        r: relative degree.
        reads: for each order k at which the coupling acts, the substate orders s of other
            subsystems that Δ_k reads (see ``Coupling.read_map``).
        structure: "lower" or "strong".
        perm: the acyclic order (N,), first the subsystem nobody before it acts on; default the
            index order.

    Returns:
        Boolean array S of shape (r + 1, N, N): ``S[k-1, i, j]`` iff j ∈ S^i_k.

    The recursion follows eq. (pert-flat-map-construction): Φ^i_k uses Φ^i_{<k}, the time
    derivative of Φ^i_{k-1}, and Δ^i_{k-1}, which reads Φ^j_s of in-neighbours j for the orders
    s < k it reads and, for a lower-triangular coupling, Φ^j_k of in-neighbours j < i. The result
    lies inside the corollaries' bounds (ancestors, or N^{≤k-1}) and equals the true support for
    generic couplings.
    """
    N = A.shape[0]
    In = A.T.astype(np.int64)
    S = np.zeros((r + 1, N, N), dtype=bool)
    S[0] = np.eye(N, dtype=bool)
    for k in range(2, r + 2):
        cur = S[k - 2].copy()
        orders = set(reads.get(k - 1, ())) if (k - 1) in reads else set()
        for s in sorted(o for o in orders if o < k):
            cur |= (In @ S[s - 1].astype(np.int64)) > 0
        if structure == "lower" and k <= r and k in orders:
            # Same-order dependence on Φ^j_k of upstream j (earlier in the order): top-down pass.
            order = np.arange(N) if perm is None else np.asarray(perm)
            for pos, i in enumerate(order):
                ups = np.flatnonzero(In[i, order[:pos]])
                if ups.size:
                    cur[i] |= cur[order[ups]].any(axis=0)
        S[k - 1] = cur
    return S


# -- the same sets inside jit, from padded neighbour lists: no (N, N) array --------------------
#: Largest N at which a lower-triangular coupling's sets are counted (bitsets of N²/8 bytes).
BITSET_MAX_N = 16384
#: Capacity of one padded set of a strongly lower-triangular coupling beyond one hop.
SET_CAPACITY = 256


def _plan(r: int, reads: Mapping[int, Iterable[int]], structure: str) -> list[tuple[int, ...]]:
    """For k = 2..r+1: the orders s whose sets of in-neighbours join S_k (0 marks top-down)."""
    plan: list[tuple[int, ...]] = []
    for k in range(2, r + 2):
        orders = set(reads.get(k - 1, ())) if (k - 1) in reads else set()
        step = tuple(sorted(o for o in orders if o < k))
        if structure == "lower" and k <= r and k in orders:
            step = (*step, 0)
        plan.append(step)
    return plan


def one_hop(coupling: Any, r: int) -> bool:
    """Whether Ψ^i reads only agent i and its one-hop in-neighbours under ``coupling`` (a
    :class:`~flatswarm.Coupling` or None), read off its declared or inferred structure: true for
    no coupling, strong couplings and cut-off models; false when some order is computed top-down
    (Ψ^i then needs i's ancestors, Corollary 1)."""
    if coupling is None:
        return True
    plan = _plan(r, coupling.read_map(r), coupling.structure)
    return all(set(st) <= {1} for st in plan)


def information_set_sizes(
    idx: Any,
    edges: Any,
    r: int,
    reads: Mapping[int, Iterable[int]],
    structure: str,
    perm: Any = None,
) -> tuple[Any, Any]:
    """|S^i_{r+1}| for every i from padded in-edges, jittable: ((N,) int32, () bool overflow).

    Args:
        idx: (N, K) int, candidate j of each i; edges: (N, K) bool, (idx[i, s], i) is an edge.
        r, reads, structure, perm: as :func:`information_sets` (perm may be traced).

    A strongly lower-triangular coupling whose sets grow by one hop of S_1 only (downwash: Δ
    reads positions) is counted exactly in O(N·K); deeper hops use sorted padded sets of
    ``SET_CAPACITY`` (overflow flagged). A lower-triangular coupling uses bitsets in index order
    (the top-down pass), for N ≤ ``BITSET_MAX_N``.
    """
    import jax
    import jax.numpy as jnp

    N = idx.shape[0]
    plan = _plan(r, reads, structure)
    if all(set(step) <= {1} for step in plan):  # S grows by at most the 1-hop in-neighbours
        grows = any(1 in step for step in plan)
        size = 1 + (jnp.sum(edges, axis=1) if grows else jnp.zeros(N, jnp.int32))
        return size.astype(jnp.int32), jnp.asarray(False)
    if structure == "lower":
        if N > BITSET_MAX_N:
            raise ValueError(f"set sizes of a lower-triangular coupling need N <= {BITSET_MAX_N}")
        W = -(-N // 32)
        word, bit = jnp.arange(N) // 32, (jnp.arange(N) % 32).astype(jnp.uint32)
        own = jnp.zeros((N, W), jnp.uint32).at[jnp.arange(N), word].set(jnp.uint32(1) << bit)

        def hop(S: Any) -> Any:
            got = jnp.where(edges[..., None], S[idx], jnp.uint32(0))  # (N, K, W)
            return jax.lax.reduce(got, jnp.uint32(0), jax.lax.bitwise_or, (1,))

        sets = [own]
        for step in plan:
            cur = sets[-1]
            for s in step:
                if s:
                    cur = cur | hop(sets[s - 1])
            if 0 in step:

                def body(S: Any, i: Any) -> tuple[Any, None]:
                    got = jnp.where(edges[i][:, None], S[idx[i]], jnp.uint32(0))
                    row = S[i] | jax.lax.reduce(got, jnp.uint32(0), jax.lax.bitwise_or, (0,))
                    return S.at[i].set(row), None

                cur, _ = jax.lax.scan(body, cur, jnp.arange(N) if perm is None else perm)
            sets.append(cur)
        size = jnp.sum(jax.lax.population_count(sets[-1]), axis=1)
        return size.astype(jnp.int32), jnp.asarray(False)
    # strong, several hops: sorted padded sets, N marks an empty slot
    own_set = jnp.arange(N, dtype=jnp.int32)[:, None]
    psets = [own_set]
    over = jnp.asarray(False)
    for step in plan:
        cur = psets[-1]
        for s in step:
            S = psets[s - 1]
            got = jnp.where(edges[..., None], S[idx], N).reshape(N, -1)
            cand = jnp.sort(jnp.concatenate([cur, got], axis=1), axis=1)
            new = (cand < N) & jnp.concatenate(
                [jnp.ones((N, 1), bool), cand[:, 1:] != cand[:, :-1]], axis=1
            )
            count = jnp.sum(new, axis=1)
            C = min(SET_CAPACITY, cand.shape[1])
            over = over | jnp.any(count > C)
            pos = jnp.where(new, jnp.cumsum(new, axis=1) - 1, C)
            rows = jnp.broadcast_to(jnp.arange(N)[:, None], pos.shape)
            cur = jnp.full((N, C), N, jnp.int32).at[rows, pos].set(cand, mode="drop")
        psets.append(cur)
    size = jnp.sum(psets[-1] < N, axis=1)
    return size.astype(jnp.int32), over
