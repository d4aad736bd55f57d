"""One simulation across several processes (hosts) on ``jax.distributed``.

Every process builds the same Setup from the same description, joins the cluster (:func:`join`,
before any other JAX computation) and runs the same :func:`~flatswarm.simulate`; the agent
axis is then split over the *global* devices, each process owning a contiguous slab of agents
in index order (the formation's spatial order), and XLA's collectives (gloo on CPU) carry the
neighbour gathers across slabs. The results are gathered to every process (each runs the same
checks in the same order); which one reports them is the driver's choice (the CLI: process 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils

from .._errors import FlatswarmError


@dataclass(frozen=True)
class Processes:
    """Where this process sits in a cluster of ``num_processes``.

    Attributes:
        coordinator: ``"HOST:PORT"`` of process 0's coordinator service; None, with the other
            two None: detected by ``jax.distributed`` (Slurm, Open MPI, TPU pods).
        num_processes: processes in the cluster (≥ 1).
        process_id: this process's index in [0, num_processes).
        timeout_s: how long to wait for every process to join [s].
    """

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    timeout_s: int = 300

    def __post_init__(self) -> None:
        given = [v is not None for v in (self.coordinator, self.num_processes, self.process_id)]
        if any(given) and not all(given):
            raise FlatswarmError(
                "processes: give coordinator, num_processes and process_id together (or none "
                "of them, for the cluster's auto-detection)"
            )
        if self.coordinator is not None:
            host, sep, port = str(self.coordinator).rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise FlatswarmError(
                    f"processes: coordinator must be HOST:PORT, got {self.coordinator!r}"
                )
        n, i = self.num_processes, self.process_id
        if n is not None and (not _is_int(n) or n < 1):
            raise FlatswarmError(f"processes: num_processes must be an integer ≥ 1, got {n!r}")
        if n is not None and (not _is_int(i) or not 0 <= i < n):  # type: ignore[operator]
            raise FlatswarmError(f"processes: process_id must be an integer in [0, {n}), got {i!r}")
        if not _is_int(self.timeout_s) or self.timeout_s < 1:
            raise FlatswarmError(f"processes: timeout_s must be ≥ 1, got {self.timeout_s!r}")

    @property
    def auto(self) -> bool:
        """Whether the cluster is left to ``jax.distributed``'s auto-detection."""
        return self.coordinator is None


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def join(p: Processes) -> None:
    """Join the cluster ``p`` describes, with CPU collectives on (gloo): call it before any
    other JAX computation, in every process, with the same coordinator and count.

    Raises:
        FlatswarmError: JAX already computed something in this process, this process already
            joined another cluster, or the cluster could not be formed (named).
    """
    if jax.distributed.is_initialized():
        if p.num_processes is None or p.num_processes == jax.process_count():
            return
        raise FlatswarmError(
            f"processes: this process already joined a cluster of {jax.process_count()}"
        )
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=p.coordinator,
            num_processes=p.num_processes,
            process_id=p.process_id,
            initialization_timeout=p.timeout_s,
        )
    except (RuntimeError, ValueError) as exc:
        if "must be called before" in str(exc):
            raise FlatswarmError(
                "processes: join the cluster before any JAX computation (this process has "
                "computed already)"
            ) from None
        where = "auto-detected cluster" if p.auto else f"coordinator {p.coordinator}"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FlatswarmError(f"processes: cannot join the {where}: {first}") from None


def agent_devices() -> list[Any]:
    """The global devices in process order: process k's devices own the k-th slab of agents."""
    return sorted(jax.devices(), key=lambda d: (d.process_index, d.id))


def place(x: Any, sharding: jax.sharding.Sharding) -> jax.Array:
    """``x`` (the same host value in every process) as a global array: each process puts only
    its own slab on its own devices."""
    a = np.asarray(x)
    return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])


def to_host(v: Any) -> np.ndarray:
    """A (possibly global) array as one numpy array in every process: a collective when it
    spans other processes, so every process must call it, in the same order."""
    if isinstance(v, jax.Array) and not v.is_fully_addressable:
        return np.asarray(multihost_utils.process_allgather(v, tiled=True))
    return np.asarray(v)
