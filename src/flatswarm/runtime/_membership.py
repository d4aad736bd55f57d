"""Who each vehicle's model reads: the member sets the world publishes, and their capacity K.

A member set is the in-neighbours of a vehicle's model at the current state (itself first,
padded to K slots with itself); for a pairwise model that is not one-hop it is the transitive
closure of those in-edges (Corollary 1: every ancestor). K is sized once, along the reference.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp

from ..control import FlatnessController
from ..model import _sums
from ..model._graph import one_hop
from ..simulation._setup import Setup
from ._checks import check_setup

#: Reference instants at which the member capacity K is sized.
SIZING_SAMPLES = 64


def member_sets(ctl: FlatnessController, hop: bool, K: int, X: Any, alive: Any) -> tuple[Any, Any]:
    """Members (N, K) int32 at X (itself first, the live ones, padding = itself) and their
    counts (N,); ``hop``: whether the model is one-hop (else its ancestors are members)."""
    ids, mask = ctl.members(X)
    cpl = ctl.model.coupling
    if cpl is not None and cpl.is_pairwise and not hop:
        # members() gives a lower-triangular model everyone (a superset); a vehicle needs
        # only its ancestors (Corollary 1): the transitive closure of G(X)'s in-edges.
        n = X.shape[0]
        struct = _sums.structure_of(cpl, X, None)
        edges = _sums.edges(cpl, X, struct, ctl.model.params) & alive[struct.idx]
        rows = jnp.arange(n)[:, None]
        A = jnp.zeros((n, n), bool).at[rows, struct.idx].max(edges)
        for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
            A = A | ((A.astype(jnp.float32) @ A.astype(jnp.float32)) > 0)
        # read A at the members' own slots (ids[:, 0] is itself): the lists may differ
        mask = jnp.concatenate([jnp.ones((n, 1), bool), A[rows, ids[:, 1:]]], axis=1)
    mask = mask & alive[ids]
    order = jnp.argsort(~mask, axis=1, stable=True)
    ids = jnp.take_along_axis(ids, order, 1)
    keep = jnp.take_along_axis(mask, order, 1)
    pad = max(K - ids.shape[1], 0)
    ids = jnp.pad(ids, ((0, 0), (0, pad)), mode="edge")[:, :K]
    keep = jnp.pad(keep, ((0, 0), (0, pad)))[:, :K]
    ids = jnp.where(keep, ids, jnp.arange(ids.shape[0])[:, None])
    return ids.astype(jnp.int32), jnp.sum(mask, axis=1).astype(jnp.int32)


def member_capacity(setup: Setup, capacity: int | None = None) -> int:
    """K: the most members (itself included) along the reference, with a margin, at most N;
    ``capacity + 1`` when a capacity (neighbours, itself excluded) is given."""
    n = setup.n
    if capacity is not None:
        return min(n, capacity + 1)
    ctl = setup.controller
    if not isinstance(ctl, FlatnessController) or ctl.model.coupling is None:
        return 1
    check_setup(setup)  # only a Setup a flight can run is sized
    hop = one_hop(ctl.model.coupling, ctl.model.r)
    plant = setup.plant

    def count(t: Any) -> Any:
        Z, V = setup.reference(t)
        X = plant.pure_flat_to_state(Z, V)[0]
        return jnp.max(member_sets(ctl, hop, n, X, jnp.ones(n, bool))[1])  # K = N: no cut

    ts = jnp.linspace(0.0, setup.t1, SIZING_SAMPLES)
    most = int(jnp.max(jax.jit(jax.vmap(count))(ts)))
    return min(n, math.ceil(1.15 * most) + 1)
