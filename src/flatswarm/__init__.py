"""flatswarm: distributed nonlinear control of networks of coupled, differentially flat subsystems.

Importing the package switches JAX to float64: the flat maps differentiate up to r+1 times, and
float32 loses most digits there. This is the one global setting the package makes.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import systems  # noqa: E402
from ._coupling import Coupling, dependency_pattern  # noqa: E402
from ._errors import (  # noqa: E402
    FlatswarmError,
    NonFiniteError,
    ShapeError,
    SingularityError,
    StructureError,
)
from ._graph import ancestors, information_sets, k_hop  # noqa: E402
from ._network import Network  # noqa: E402
from ._subsystem import PureFeedbackSystem  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Coupling",
    "FlatswarmError",
    "Network",
    "NonFiniteError",
    "PureFeedbackSystem",
    "ShapeError",
    "SingularityError",
    "StructureError",
    "__version__",
    "ancestors",
    "dependency_pattern",
    "information_sets",
    "k_hop",
    "systems",
]
