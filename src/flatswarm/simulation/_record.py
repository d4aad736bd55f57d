"""What :func:`~flatswarm.simulate` keeps at every step, and the limits on it."""

from __future__ import annotations

from dataclasses import dataclass, replace

#: Largest recorded series, in bytes, before simulate refuses the run.
MAX_RECORD_BYTES = 8 * 2**30


#: Recorded series smaller than this [bytes] are kept automatically (``Record(series=None)``).
SERIES_AUTO_BYTES = 256 * 2**20


@dataclass(frozen=True)
class Record:
    """What :func:`simulate` keeps at every step.

    Whatever is recorded, the loop reduces in place: per-agent error sums and maxima,
    communication-set statistics and message counts, and the first failure of every check, so
    a run of 10^5 agents needs memory for its state only.

    Attributes:
        series: keep the time series (outputs, inputs, references; ``states`` and ``comm`` if
            set). None (default): keep them when they need less than ``SERIES_AUTO_BYTES``.
        states: with the series, also the full state X (K, N, r, m).
        comm: with the series, each agent's communication-set size at each step (K, N).
    """

    series: bool | None = None
    states: bool = True
    comm: bool = True

    def bytes_per_step(self, n: int, r: int, m: int, channels: int) -> int:
        """Bytes one step adds to the recorded series."""
        return (
            8 * n * m * 2
            + (8 * n * r * m if self.states else 0)
            + (4 * n if self.comm else 0)
            + 8 * n * channels
        )

    def resolve(self, steps: int, n: int, r: int, m: int, channels: int) -> Record:
        """``series`` decided: True if asked, or automatically when small enough."""
        if self.series is not None:
            return self
        size = steps * self.bytes_per_step(n, r, m, channels)
        return replace(self, series=size <= SERIES_AUTO_BYTES)


__all__ = ["MAX_RECORD_BYTES", "SERIES_AUTO_BYTES", "Record"]
