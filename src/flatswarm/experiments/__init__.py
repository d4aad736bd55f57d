"""The paper's experiments: planar quadrotors crossing under downwash (§6, appendix)."""

from ._reproduce import PAPER_TABLE, acceptance, reproduce
from ._scenario import CONTROLLERS, MEASUREMENTS, Scenario
from ._simulation import SimulationResult, reference, simulate, simulate_cutoffs

__all__ = [
    "CONTROLLERS",
    "MEASUREMENTS",
    "PAPER_TABLE",
    "Scenario",
    "SimulationResult",
    "acceptance",
    "reference",
    "reproduce",
    "simulate",
    "simulate_cutoffs",
]
