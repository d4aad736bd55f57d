"""After a run: its checks (the first invalid step, named by the most specific check; a
neighbour list that overflowed) and its :class:`SimulationResult`, host-side."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, NonFiniteError, SingularityError
from ..control import AbstractController
from ..model._network import Network
from ..neighbours._cells import CapacityError, CellList
from ._remainder import remainder_meta
from ._result import SimulationResult
from ._setup import Reference, tracked_axes

#: Sentinel step of a check that never failed.
_NEVER = 2**31 - 1
#: The in-loop checks, in the order they are named when several fail at one step: the most
#: specific first (a state that leaves its region usually turns non-finite in the same step).
CHECKS = ("x0_region", "x0_domain", "region", "domain", "finite", "order", "lists")


def _controller_lists(controller: AbstractController) -> dict[str, CellList]:
    """The controller's :meth:`~flatswarm.control.AbstractController.neighbour_lists`, checked:
    names that are not the plant's ("plant"), each a CellList."""
    lists = controller.neighbour_lists()
    if not isinstance(lists, Mapping):
        raise FlatswarmError(
            f"{type(controller).__name__}.neighbour_lists() must return a dict of CellLists by "
            f"name, got {type(lists).__name__}"
        )
    for name, cells in lists.items():
        if not isinstance(name, str) or not name or name == "plant" or ":" in name:
            raise FlatswarmError(
                f"{type(controller).__name__}.neighbour_lists(): list names must be non-empty "
                f"strings without ':', other than 'plant' (the plant's list), got {name!r}"
            )
        if not isinstance(cells, CellList):
            raise FlatswarmError(
                f"{type(controller).__name__}.neighbour_lists()[{name!r}] must be a CellList, "
                f"got {type(cells).__name__}"
            )
    return dict(lists)


def finish(
    plant: Network,
    controller: AbstractController,
    reference: Reference,
    series: Mapping[str, np.ndarray],
    dt: float,
    channel_names: list[str],
    *,
    comm: bool = True,
    tracked: Sequence[int] | None = None,
) -> SimulationResult:
    """Check a run (raising at the first invalid step, or on a neighbour overflow) and build
    its result from the series and reductions of :func:`rollout`."""
    series = {k: np.asarray(v) for k, v in series.items()}
    steps = int(series["messages"].shape[0])
    N = plant.n
    ts = dt * np.arange(1, steps + 1)
    # A list that dropped a neighbour invalidates what follows it, and a run that diverged
    # overflows its lists: report whichever came first.
    fail = np.asarray(series["acc:fail"])
    lists_at = int(fail[CHECKS.index("lists"), 0])
    others_at = int(np.delete(fail[:, 0], CHECKS.index("lists")).min())
    if lists_at <= others_at:
        _check_capacity(plant, controller, series, dt)
    _check_run(plant, controller, series, ts)
    has = "y" in series
    refs = None
    if has:
        refs = np.asarray(jax.jit(jax.vmap(lambda t: reference(t)[0][:, 0]))(jnp.asarray(ts)))
    chans = {name: series[f"ch:{name}"] for name in channel_names if f"ch:{name}" in series}
    comm_steps = series.get("comm") if comm else None
    counted = int(series["acc:comm_max"]) >= 0
    if not counted:
        comm_steps = None
    return SimulationResult(
        t=ts,
        outputs=series["y"] if has else None,
        references=refs,
        inputs=series["U"] if has else None,
        states=series.get("X"),
        comm=comm_steps,
        channels=chans,
        dt=dt,
        error_sum=series["acc:err_sum"],
        error_max=float(series["acc:err_max"]),
        comm_mean=series["acc:comm_sum"] / steps if counted else None,
        comm_max=int(series["acc:comm_max"]) if counted else None,
        messages=series["messages"] if counted else None,
        comm_truncated=bool(series["acc:comm_over"]),
        message_bytes=int(controller.message_bytes),
        channel_range={
            name: (float(series[f"acc:min:{name}"]), float(series[f"acc:max:{name}"]))
            for name in channel_names
        },
        neighbours=_neighbour_meta(plant, controller, series),
        n=N,
        diagnostics={k[5:]: series[k] for k in series if k.startswith("diag:")},
        tracked=tracked_axes(tracked, plant.state_shape[2]),
        meta=remainder_meta(plant),
    )


def _lists(plant: Network, controller: AbstractController) -> list[tuple[str, str, CellList]]:
    """(series key, name in messages, CellList) of every neighbour list in the loop: the plant's
    and the controller's (:meth:`~flatswarm.control.AbstractController.neighbour_lists`)."""
    out = []
    if plant.coupling is not None and plant.coupling.neighbours is not None:
        out.append(("nb:plant", plant.coupling.name, plant.coupling.neighbours))
    own = _controller_lists(controller)
    model = controller.model_name
    for name, cells in own.items():
        if model is None:
            label = f"controller list '{name}'"
        elif len(own) == 1:
            label = f"controller model {model}"
        else:
            label = f"controller model {model}, list '{name}'"
        out.append((f"nb:{name}", label, cells))
    return out


def _neighbour_meta(
    plant: Network, controller: AbstractController, series: Mapping[str, np.ndarray]
) -> dict[str, Any]:
    meta = {}
    for key, name, cells in _lists(plant, controller):
        if key not in series:  # a controller list without statistics (list_stats)
            continue
        w = series[key]
        meta[key.split(":")[1]] = {
            "coupling": name,
            "capacity": cells.capacity,
            "cell_capacity": cells.cell_capacity,
            "skin": cells.skin,
            "edge_capacity": cells.edge_capacity,
            "most_neighbours": int(w[0]),
            "fullest_cell": int(w[1]),
            "most_edges": int(w[2]),
            "builds": int(w[4]),
        }
    return meta


def _check_capacity(
    plant: Network, controller: AbstractController, series: Mapping[str, np.ndarray], dt: float
) -> None:
    """Raise :class:`CapacityError` if any neighbour list dropped a candidate during the run."""
    needed: dict[str, tuple[int, int, int, bool]] = {}
    words = []
    for key, name, cells in _lists(plant, controller):
        if key not in series:
            continue
        w = np.asarray(series[key])
        most, cell, total, stale = int(w[0]), int(w[1]), int(w[2]), bool(w[3])
        E = cells.edge_capacity
        if most > cells.capacity or cell > cells.cell_capacity or stale or (E and total > E):
            needed[key.split(":")[1]] = (most, cell, total, stale)
            what = []
            if most > cells.capacity:
                what.append(f"capacity {most} (had {cells.capacity})")
            if cell > cells.cell_capacity:
                what.append(f"cell_capacity {cell} (had {cells.cell_capacity})")
            if E is not None and total > E:
                what.append(f"edge_capacity {total} (had {E})")
            if stale:
                what.append(f"a skin larger than {cells.skin:g} (a list was used beyond it)")
            words.append(f"{name} needed {' and '.join(what)}")
    if needed:
        raise CapacityError(
            "neighbour list overflow, the run is invalid (a dropped neighbour is a wrong "
            f"controller): {'; '.join(words)}",
            needed,
        )
    k = int(np.asarray(series["acc:fail"])[CHECKS.index("lists"), 0])
    if k != _NEVER:  # reported in info["lists_overflow"], with no statistics that name it
        own = ", ".join(f"'{n}'" for n in _controller_lists(controller)) or "none declared"
        raise CapacityError(
            "neighbour list overflow, the run is invalid (a dropped neighbour is a wrong "
            f"controller): {type(controller).__name__} reported one at t={(k + 1) * dt:.2f} s "
            f"(info['lists_overflow']; its lists: {own}), without statistics (list_stats) "
            "that name the capacity needed",
            {},
        )


def _check_run(
    plant: Network, controller: AbstractController, series: dict[str, np.ndarray], ts: np.ndarray
) -> None:
    """Raise at the first step that failed a check, in time order.

    Leaving the coupling's domain (e.g. vehicles meeting in altitude under downwash) usually
    causes the divergence that follows, so at the same step it is named first.
    """
    fail = np.asarray(series["acc:fail"])[: CHECKS.index("lists")]
    ks = fail[:, 0]
    if (ks == _NEVER).all():
        return
    row = int(np.lexsort((np.arange(len(ks)), ks))[0])
    k, i = int(fail[row, 0]), int(fail[row, 1])
    name = CHECKS[row]
    sub, cpl = plant.subsystem, plant.coupling
    if name == "x0_region":
        raise SingularityError(
            f"x0: {sub.name} i={i} starts outside its region (with its first input): "
            f"{sub.region_help or 'region is False there'}"
        )
    if name == "x0_domain":
        assert cpl is not None
        raise SingularityError(
            f"x0: {sub.name} i={i} starts outside the domain of {cpl.name}: "
            f"{cpl.domain_help or 'domain(X, P) is False there'}"
        )
    if name == "domain":
        assert cpl is not None
        raise SingularityError(
            f"{sub.name} i={i} left the domain of {cpl.name} at t={ts[k]:.2f} s: "
            f"{cpl.domain_help or 'domain(X, P) is False there'}"
        )
    if name == "finite":
        raise NonFiniteError(
            f"simulation diverged: {sub.name} i={i} is non-finite at t={ts[k]:.2f} s"
        )
    if name == "region":
        raise SingularityError(
            f"{sub.name} i={i} left its region at t={ts[k]:.2f} s: "
            f"{sub.region_help or 'region is False there'}"
        )
    model = controller.model_name
    raise SingularityError(
        f"the controller's model{'' if model is None else ' ' + model} lost its acyclic order at "
        f"t={k * (ts[0]):.2f} s: {sub.name} i={i} is acted on by a vehicle that comes later in "
        "the index order (a lower-triangular model needs every interacting pair in index "
        "order; use a model that needs no order, e.g. the approximate one)"
    )
