"""The paper's experiments (planar quadrotors crossing under downwash, §6 and the appendix) and
what goes beyond them: the NMPC comparison, the gain and robustness studies, overtaking in
altitude, and 3D quadrotors."""

from ._compare import CompareSettings, compare, format_compare, plot_compare
from ._crossing3d import (
    Crossing3DResult,
    Scenario3D,
    animate3d,
    plot3d,
    simulate3d,
    table3d,
)
from ._gains import format_gains, plot_gains, run_gains
from ._overtake import OVERTAKE, format_overtake, overtake_figures, run_overtake
from ._reproduce import PAPER_TABLE, acceptance, reproduce
from ._robustness import format_robustness, plot_robustness, run_robustness
from ._scenario import CONTROLLERS, MEASUREMENTS, Scenario
from ._setups import crossing_setup, scenario_of, scenario_setup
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
    "OVERTAKE",
    "PAPER_TABLE",
    "CompareSettings",
    "Crossing3DResult",
    "CrossingResult",
    "Scenario",
    "Scenario3D",
    "acceptance",
    "animate3d",
    "channels",
    "compare",
    "controller",
    "crossing_setup",
    "format_compare",
    "format_gains",
    "format_overtake",
    "format_robustness",
    "initial_state",
    "model_coupling",
    "overtake_figures",
    "plant_network",
    "plot3d",
    "plot_compare",
    "plot_gains",
    "plot_robustness",
    "reference",
    "reproduce",
    "run_gains",
    "run_overtake",
    "run_robustness",
    "scenario_of",
    "scenario_setup",
    "simulate",
    "simulate3d",
    "simulate_cutoffs",
    "table3d",
]
