"""Graph sets of Section 4: k-hop in-neighbourhoods, ancestors, and the information sets S^i_k.

All functions take a boolean adjacency ``A`` of shape (N, N) with ``A[j, i]`` True iff edge (j, i)
and return boolean membership matrices ``M[i, j]`` (True iff j belongs to the set of i).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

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
    A: np.ndarray, r: int, reads: Mapping[int, Iterable[int]], structure: str
) -> np.ndarray:
    """Sets S^i_k needed to evaluate Φ^i_k, k = 1..r+1, by the recursion behind Corollaries 1–2.

    Args:
        A: adjacency (N, N).
        r: relative degree.
        reads: for each order k at which the coupling acts, the substate orders s of other
            subsystems that Δ_k reads (see ``Coupling.read_map``).
        structure: "lower" or "strong".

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
            # Same-order dependence on Φ^j_k of upstream j < i: top-down pass.
            for i in range(N):
                ups = np.flatnonzero(In[i, :i])
                if ups.size:
                    cur[i] |= cur[ups].any(axis=0)
        S[k - 1] = cur
    return S
