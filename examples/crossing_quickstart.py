"""The paper's crossing in a few lines: one scenario, three controllers, one plot.

Run: ``.venv/bin/python examples/crossing_quickstart.py [OUT_DIR]``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from flatswarm.experiments import Scenario, simulate


def main(out_dir: str | None = None) -> dict[str, float]:
    out = Path(out_dir or tempfile.mkdtemp(prefix="flatswarm_"))
    base = Scenario(vehicles=4, duration=2.5)  # up to the crossing at t = T/2 of the 5 s run
    errors = {}
    for controller in ("nominal", "approximate", "exact"):
        res = simulate(base.with_(controller=controller))
        errors[controller] = res.e_pos
        print(f"{controller:11s} e_pos = {res.e_pos:.2e} m, mean comm set {res.mean_comm_set:.2f}")
    path = res.plot(out / "exact.png")
    print(f"plot of the exact run: {path}")
    return errors


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
