"""Who an agent needs, as functions of a controller's model :class:`Network`: the padded members
of every communication set, their sizes (``comm``), one agent's local view of its members and
the checks that the per-agent step is possible. :class:`FlatnessController` delegates to these.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, ShapeError, StructureError
from .._types import Array
from ..model import _edges, _graph, _sums
from ..model._network import Network
from ..model._signature import slice_params
from ..neighbours._cells import Neighbours, all_others
from ._interface import AgentView


def check_per_agent(model: Network) -> None:
    """Raise unless one agent can evaluate its own Ψ^i under the model's coupling."""
    cpl = model.coupling
    if cpl is None:
        return
    if not cpl.is_pairwise:
        raise StructureError(
            "per_agent=True needs a pairwise coupling (Coupling(pair=...)), so that a "
            f"vehicle can sum the effects of its own neighbours; '{cpl.name}' is dense"
        )
    if cpl.neighbours is not None and not _graph.one_hop(cpl, model.r):
        raise StructureError(
            f"per_agent=True with neighbour lists needs one-hop communication sets, but "
            f"{cpl.name} ({cpl.structure}, reads={dict(cpl.reads or {})}) needs more; "
            "use per_agent=False (the same numbers) or an all-pairs model"
        )


def members(model: Network, X: Array, nb: Neighbours | None = None) -> tuple[Array, Array]:
    """See :meth:`FlatnessController.members`."""
    cpl, P, N = model.coupling, model.params, model.n
    own = jnp.arange(N, dtype=jnp.int32)[:, None]
    if cpl is None:
        return own, jnp.ones((N, 1), bool)
    struct = _sums.structure_of(cpl, X, nb)
    one_hop = _graph.one_hop(cpl, model.r)
    if cpl.edges is not None and not one_hop:
        struct = all_others(N)  # a declared graph's lists are one hop: everyone instead
    edges = _sums.edges(cpl, X, struct, P) if one_hop else struct.mask
    ids = jnp.concatenate([own, struct.idx.astype(jnp.int32)], axis=1)
    return ids, jnp.concatenate([jnp.ones((N, 1), bool), edges], axis=1)


def comm_info(model: Network, X: Array, nb: Neighbours | None = None) -> dict[str, Array]:
    """See :meth:`FlatnessController.comm_info` (named "comm" in a profile)."""
    with jax.named_scope("comm"):
        return _comm_info(model, X, nb)


def _comm_info(model: Network, X: Array, nb: Neighbours | None) -> dict[str, Array]:
    cpl, P, N = model.coupling, model.params, model.n
    if cpl is None:
        return {"comm": jnp.zeros(N, jnp.int32), "valid": jnp.ones(N, bool)}
    lists = {}
    if nb is not None and cpl.neighbours is not None:
        lists = {"lists_overflow": cpl.neighbours.overflow(nb)}
    valid = _sums.order_ok(cpl, X, nb, P)
    unknown = jnp.full(N, -1, jnp.int32)  # -1: not counted (reported as unknown)
    if not cpl.is_pairwise:
        return {"comm": unknown, "valid": valid, **lists}
    if cpl.structure == "lower" and N > _graph.BITSET_MAX_N:
        return {"comm": unknown, "valid": valid, **lists}
    struct = _sums.structure_of(cpl, X, nb)
    perm = None if cpl.order is None else cpl.permutation(X[:, 0], P)
    sizes, over = _graph.information_set_sizes(
        struct.idx, _sums.edges(cpl, X, struct, P), model.r, cpl.read_map(model.r),
        cpl.structure, perm,
    )  # fmt: skip
    return {"comm": sizes - 1, "valid": valid, "comm_over": over, **lists}


class Local(NamedTuple):
    """One agent's members in the global (acyclic) order, padding last (see :func:`local`).

    Attributes:
        z, v: (C, r, m) and (C, m), padding carrying the agent's own data.
        mask: (C,) real members; slot: () the agent's own slot; P: the members' parameters.
        nb: a declared graph's in-edges among the members, by slot (None otherwise).
    """

    z: Array
    v: Array
    mask: Array
    slot: Array
    P: Any
    nb: Neighbours | None


def local(model: Network, view: AgentView) -> Local:
    """The agent's view sorted for the flat map: what :meth:`FlatnessController.agent_input`
    evaluates the model on."""
    cpl = model.coupling
    if cpl is not None and not cpl.is_pairwise:
        raise StructureError(
            f"per-agent evaluation needs a pairwise coupling (Coupling(pair=...)), so that a "
            f"vehicle can sum the effects of its own neighbours; '{cpl.name}' is dense"
        )
    ids = jnp.asarray(view.ids)
    mask = jnp.asarray(view.mask, bool)
    own = jnp.asarray(view.agent)
    big = jnp.iinfo(ids.dtype).max
    # Members in the global (acyclic) order, padding last; padding carries the agent's own
    # data, which is valid for the subsystem, and is masked out of every coupling sum.
    order = jnp.argsort(jnp.where(mask, ids, big))
    ids, mask = ids[order], mask[order]
    slot = jnp.argmax(mask & (ids == own))
    z = jnp.asarray(view.z)[order]
    v = jnp.asarray(view.v)[order]
    z = jnp.where(mask[:, None, None], z, z[slot])
    v = jnp.where(mask[:, None], v, v[slot])
    P = slice_params(model.params, jnp.where(mask, ids, own))
    lists = None if cpl is None else cpl.static_lists(model.n)
    nb = None if lists is None else _edges.local_neighbours(lists, ids, mask)
    return Local(z, v, mask, slot, P, nb)


def pack_view(
    model: Network, i: int, members: list[int] | np.ndarray, Z: Array, V: Array, capacity: int
) -> AgentView:
    """See :meth:`FlatnessController.view`."""
    n, r, m = model.state_shape
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < n:
        raise ShapeError(f"agent i must be an index in 0..{n - 1}, got {i!r}")
    members = [int(j) for j in members]
    bad = [j for j in members if not 0 <= j < n]
    if bad:
        raise ShapeError(f"members of agent {i} must be indices in 0..{n - 1}, got {bad[0]}")
    Zn, Vn = np.asarray(Z), np.asarray(V)
    if Zn.shape[1:] not in ((r, m),) or Zn.shape[0] != n:
        raise ShapeError(f"Z must have shape (N, r, m) = {(n, r, m)}, got {Zn.shape}")
    if Vn.shape != (n, m):
        raise ShapeError(f"V must have shape (N, m) = {(n, m)}, got {Vn.shape}")
    if i not in members:
        members = [i, *members]
    if len(members) > capacity:
        raise FlatswarmError(
            f"agent {i} has {len(members)} members but the capacity is {capacity}; "
            f"use a capacity of at least {len(members)}"
        )
    pad = capacity - len(members)
    ids = np.array(members + [i] * pad, dtype=np.int32)
    mask = np.array([True] * len(members) + [False] * pad)
    return AgentView(
        agent=jnp.asarray(i, jnp.int32),
        ids=jnp.asarray(ids),
        mask=jnp.asarray(mask),
        z=jnp.asarray(Zn[ids]),
        v=jnp.asarray(Vn[ids]),
    )
