"""flatswarm: distributed nonlinear control of networks of coupled, differentially flat subsystems.

Importing the package switches JAX to float64: the flat maps differentiate up to r+1 times, and
float32 loses most digits there. This is the one global setting the package makes.

Layers, bottom to top: the mathematics (subsystem, coupling, flat map, graph, network), then
``control`` (controllers and measurements), the simulator, ``systems`` (library plants and
couplings), ``experiments`` (the paper's scenarios) and the CLI.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import control, systems  # noqa: E402
from ._errors import (  # noqa: E402
    FlatswarmError,
    NonFiniteError,
    ShapeError,
    SingularityError,
    StructureError,
)
from .control import (  # noqa: E402
    AccelerometerObserver,
    AgentView,
    FlatnessController,
    LQRWeights,
    ModelBased,
    Observation,
)
from .model._coupling import Coupling  # noqa: E402
from .model._edges import chain_edges  # noqa: E402
from .model._graph import (  # noqa: E402
    ancestors,
    information_set_sizes,
    information_sets,
    k_hop,
    one_hop,
)
from .model._network import Network  # noqa: E402
from .model._subsystem import PureFeedbackSystem  # noqa: E402
from .neighbours._allocate import allocate, run_growing, sample_outputs  # noqa: E402
from .neighbours._cells import CapacityError, CellList, Neighbours  # noqa: E402
from .simulation._factory import load_setup, parse_set  # noqa: E402
from .simulation._result import SimulationResult  # noqa: E402
from .simulation._setup import Setup, SetupSource  # noqa: E402
from .simulation._simulator import Record, rollout, simulate  # noqa: E402

__version__ = "0.2.0"

__all__ = [
    "AccelerometerObserver",
    "AgentView",
    "CapacityError",
    "CellList",
    "Coupling",
    "FlatnessController",
    "FlatswarmError",
    "LQRWeights",
    "ModelBased",
    "Neighbours",
    "Network",
    "NonFiniteError",
    "Observation",
    "PureFeedbackSystem",
    "Record",
    "Setup",
    "SetupSource",
    "ShapeError",
    "SimulationResult",
    "SingularityError",
    "StructureError",
    "__version__",
    "allocate",
    "ancestors",
    "chain_edges",
    "control",
    "fly",
    "information_set_sizes",
    "information_sets",
    "k_hop",
    "load_setup",
    "one_hop",
    "parse_set",
    "rollout",
    "run_growing",
    "sample_outputs",
    "simulate",
    "systems",
]


def __getattr__(name: str) -> object:
    # fly lives in the runtime, which imports Zenoh: loaded on first use, not with the core.
    if name == "fly":
        from .runtime import fly

        return fly
    raise AttributeError(f"module 'flatswarm' has no attribute {name!r}")
