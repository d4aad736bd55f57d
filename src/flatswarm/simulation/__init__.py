"""Simulation: one run description (``Setup``), the plant's RK4 step, the closed loop scanned
over time, a run's checks and its result (save, plot, MCAP log). Above the model and the
controllers; the public names are re-exported from ``flatswarm``."""
