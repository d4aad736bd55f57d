"""The paper's experiments (planar quadrotors crossing under downwash, §6 and the appendix) and
what goes beyond them: the NMPC comparison, the gain and robustness studies, overtaking in
altitude, and 3D quadrotors (the same scenario with ``system="quadrotor3d"``)."""

from typing import Any

from ._crossing3d import animate3d, plot3d, table3d
from ._scenario import CONTROLLERS, MEASUREMENTS, Scenario
from ._setups import crossing_setup, observed_setup, scenario_of, scenario_setup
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
from ._vehicles import PLANAR, QUADROTOR3D, VEHICLES, CrossingVehicle

# The studies and the figures import matplotlib and tqdm: loaded on first use, so that a vehicle
# whose factory is a scenario (``crossing_setup``) imports neither.
_LAZY = {
    "_compare": ("CompareSettings", "compare", "format_compare", "plot_compare"),
    "_compare_n": ("compare_n", "format_compare_n", "plot_compare_n"),
    "_gains": ("format_gains", "plot_gains", "run_gains"),
    "_overtake": ("OVERTAKE", "format_overtake", "overtake_figures", "run_overtake"),
    "_reproduce": ("PAPER_TABLE", "acceptance", "reproduce"),
    "_robustness": ("format_robustness", "plot_robustness", "run_robustness"),
}
_WHERE = {name: mod for mod, names in _LAZY.items() for name in names}


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'flatswarm.experiments' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


__all__ = [
    "CONTROLLERS",
    "MEASUREMENTS",
    "OVERTAKE",
    "PAPER_TABLE",
    "PLANAR",
    "QUADROTOR3D",
    "VEHICLES",
    "CompareSettings",
    "CrossingResult",
    "CrossingVehicle",
    "Scenario",
    "acceptance",
    "animate3d",
    "channels",
    "compare",
    "compare_n",
    "controller",
    "crossing_setup",
    "format_compare",
    "format_compare_n",
    "format_gains",
    "format_overtake",
    "format_robustness",
    "initial_state",
    "model_coupling",
    "observed_setup",
    "overtake_figures",
    "plant_network",
    "plot3d",
    "plot_compare",
    "plot_compare_n",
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
    "simulate_cutoffs",
    "table3d",
]
