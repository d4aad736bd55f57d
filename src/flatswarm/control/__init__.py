"""Controllers and measurements: Algorithm 1 and the ways a controller obtains its flat state."""

from ._controller import FlatnessController
from ._disturbance import DisturbanceGains, DisturbanceObserver, DisturbanceState
from ._faults import LOSSY_MAX_AGENTS, LossyLinks, LossyState, NoisySensor, NoisyState
from ._gain import LQRWeights, as_gain, brunovsky, flat_lqr_gain
from ._interface import AbstractController, AgentView, ControllerState, ReferenceValue
from ._measurement import (
    AbstractMeasurement,
    AccelerometerObserver,
    ModelBased,
    Observation,
    ObserverState,
)

__all__ = [
    "LOSSY_MAX_AGENTS",
    "AbstractController",
    "AbstractMeasurement",
    "AccelerometerObserver",
    "AgentView",
    "ControllerState",
    "DisturbanceGains",
    "DisturbanceObserver",
    "DisturbanceState",
    "FlatnessController",
    "LQRWeights",
    "LossyLinks",
    "LossyState",
    "ModelBased",
    "NoisySensor",
    "NoisyState",
    "Observation",
    "ObserverState",
    "ReferenceValue",
    "as_gain",
    "brunovsky",
    "flat_lqr_gain",
]
