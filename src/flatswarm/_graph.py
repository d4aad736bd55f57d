"""Graph sets of Section 4: k-hop in-neighbourhoods, ancestors, and the information sets S^i_k.

All functions take a boolean adjacency ``A`` of shape (N, N) with ``A[j, i]`` True iff edge (j, i)
and return boolean membership matrices ``M[i, j]`` (True iff j belongs to the set of i).
"""

from __future__ import annotations

from collections.abc import Iterable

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


def information_sets(A: np.ndarray, r: int, acting: Iterable[int], structure: str) -> np.ndarray:
    """Sets S^i_k needed to evaluate Φ^i_k, k = 1..r+1, by the recursion behind Corollaries 1–2.

    Args:
        A: adjacency (N, N).
        r: relative degree.
        acting: 1-based orders at which the coupling acts.
        structure: "lower" or "strong".

    Returns:
        Boolean array S of shape (r + 1, N, N): ``S[k-1, i, j]`` iff j ∈ S^i_k.

    The recursion follows eq. (pert-flat-map-construction): Φ^i_k uses Φ^i_{<k}, the time
    derivative of Φ^i_{k-1}, and Δ^i_{k-1}, which reads Φ^j_{<k} of in-neighbours j and, for a
    lower-triangular coupling, Φ^j_k of in-neighbours j < i. The result always lies inside the
    corollaries' bounds (ancestors, or N^{≤k-1}) and equals the true support for generic couplings.
    """
    N = A.shape[0]
    acting = set(acting)
    In = A.T.astype(bool)
    S = np.zeros((r + 1, N, N), dtype=bool)
    S[0] = np.eye(N, dtype=bool)
    for k in range(2, r + 2):
        prev = S[k - 2]
        cur = prev.copy()
        if (k - 1) in acting:
            cur |= (In.astype(np.int64) @ prev.astype(np.int64)) > 0
            if structure == "lower" and k <= r:
                # Same-order dependence on Φ^j_k of upstream j < i: top-down pass.
                for i in range(N):
                    ups = np.flatnonzero(In[i, :i])
                    if ups.size:
                        cur[i] |= cur[ups].any(axis=0)
        S[k - 1] = cur
    return S
