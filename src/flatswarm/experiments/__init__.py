"""The paper's experiments: planar quadrotors crossing under downwash (§6, appendix)."""

from ._reproduce import PAPER_TABLE, acceptance, reproduce
from ._scenario import CONTROLLERS, MEASUREMENTS, Scenario
from ._simulation import (
    CrossingResult,
    channels,
    controller,
    initial_state,
    model_coupling,
    plant_network,
    reference,
    simulate,
    simulate_cutoffs,
)

__all__ = [
    "CONTROLLERS",
    "MEASUREMENTS",
    "PAPER_TABLE",
    "CrossingResult",
    "Scenario",
    "acceptance",
    "channels",
    "controller",
    "initial_state",
    "model_coupling",
    "plant_network",
    "reference",
    "reproduce",
    "simulate",
    "simulate_cutoffs",
]
