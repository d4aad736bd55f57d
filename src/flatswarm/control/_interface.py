"""What the simulator and the runtime know of a controller: the interface (``init``, ``step``
and its ``info``, ``message_bytes``, ``neighbour_lists``, ``list_stats``), its explicit state and
one agent's padded view of its members."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, NamedTuple

from .._types import Array, FlatState, JointInput, VirtualInput
from ..neighbours._cells import CellList, NeighbourCache
from ._disturbance import DisturbanceState
from ._measurement import Observation

#: Reference of the flat outputs at one instant: (Z_ref (N, r, m), V_ref (N, m)).
ReferenceValue = tuple[FlatState, VirtualInput]


class ControllerState(NamedTuple):
    """Explicit state of a :class:`FlatnessController`.

    Attributes:
        measurement: the measurement's own state (an observer's estimates, or None).
        dt: the control period [s].
        neighbours: the model's neighbour list (a :class:`NeighbourCache`, rebuilt when stale),
            or None for a model summed over all pairs.
        disturbance: the disturbance observer's :class:`DisturbanceState`, or None without one.
    """

    measurement: Any
    dt: Array
    neighbours: NeighbourCache | None = None
    disturbance: DisturbanceState | None = None


class AgentView(NamedTuple):
    """What one agent holds at one instant: its own data and that of its communication set.

    K is a fixed capacity, so a change of membership never recompiles.

    Attributes:
        agent: the agent's own index i, () int.
        ids: (K,) int, global indices of the members; the agent itself must be among them.
        mask: (K,) bool, True for real members, False for padding.
        z: (K, r, m), the members' flat states (or physical states, for
            :meth:`FlatnessController.agent_flat_state`).
        v: (K, m), the members' virtual inputs (unused by ``agent_flat_state``).
    """

    agent: Array
    ids: Array
    mask: Array
    z: Array
    v: Array


class AbstractController(ABC):
    """Interface of a network controller, interchangeable in the simulator and in a vehicle.

    The simulator knows a controller through this interface alone. Besides U, a step's ``info``
    may hold, all optional: ``comm`` (N,) int32, each agent's communication-set size (−1: not
    counted); ``valid`` (N,) bool, False where the controller's model broke its acyclic order;
    ``comm_over`` () bool, a padded set was cut; ``diag``, named per-step scalars kept as
    series; and ``lists_overflow`` () bool, True if one of the controller's neighbour lists
    dropped a candidate this step (the run then raises :class:`~flatswarm.CapacityError`).

    A controller that keeps neighbour lists declares them (:meth:`neighbour_lists`) and their
    statistics (:meth:`list_stats`), so that the simulator reports them in
    ``result.neighbours`` and names the capacity an overflowing one needed.
    """

    @property
    @abstractmethod
    def truth_orders(self) -> int:
        """How many true flat derivatives the observation must carry (0: none)."""

    @abstractmethod
    def init(self, obs: Observation, dt: float) -> Any:
        """Initial controller state."""

    @abstractmethod
    def step(
        self, state: Any, t: Array, obs: Observation, reference: ReferenceValue
    ) -> tuple[JointInput, Any, dict[str, Array]]:
        """(U (N, m), new state, info) at time t."""

    @property
    def message_bytes(self) -> int:
        """Bytes of one message of Algorithm 1 (0: the controller sends none)."""
        return 0

    def neighbour_lists(self) -> dict[str, CellList]:
        """The neighbour lists this controller keeps, by name (e.g. "model"; not "plant", the
        plant's). Default: none."""
        return {}

    def list_stats(self, state: Any) -> dict[str, Array]:
        """Each list's statistics in the controller ``state``, by its :meth:`neighbour_lists`
        name: (5,) int32 [most candidates of one subsystem, fullest run of cells, most
        candidates in all, 1 if a list was used beyond its skin, builds], as
        :attr:`NeighbourCache.stats <flatswarm.neighbours._cells.NeighbourCache.stats>`; the maxima
        are over the run so far. Traceable. Default: none."""
        return {}

    @property
    def model_name(self) -> str | None:
        """The name of the controller's coupling model, in messages (None: no such model)."""
        return None

    @property
    def state_shape(self) -> tuple[int, int, int] | None:
        """(N, r, m) of the network this controller was built for, which ``simulate`` checks
        against the plant's (None, the default: not checked)."""
        return None
