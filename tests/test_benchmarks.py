"""Every benchmark runs in its ``--quick`` form (a smoke test: speed is measured by the scripts)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parent.parent / "benchmarks"
CASES = {
    "bench_flatmap.py": ["--quick"],
    "bench_simulation.py": ["--quick", "--skip-reproduce"],
    "bench_network.py": ["--quick"],
    "bench_scale.py": ["--quick"],
    "bench_scale3d.py": ["--quick"],
    "bench_neighbours.py": ["--quick"],
    "bench_runtime.py": ["--quick"],
    "bench_compare.py": ["--quick"],
    "bench_compare_n.py": ["--quick"],
    "bench_interop.py": ["--quick"],
    "bench_nmpc.py": ["--quick"],
    "bench_disturbance.py": ["--quick"],
    "bench_farfield.py": ["--quick"],
    "bench_processes.py": ["--quick"],
    "bench_profile.py": ["--quick"],
}
#: Smoke tests that spawn many processes, run several closed loops or compile for long: in
#: ``make test-all`` only
#: (their libraries are tested directly in make test; keeps make test within its budget).
SLOW = {"bench_scale.py", "bench_scale3d.py", "bench_runtime.py", "bench_compare.py",
        "bench_network.py", "bench_flatmap.py", "bench_nmpc.py", "bench_compare_n.py",
        "bench_disturbance.py", "bench_farfield.py", "bench_processes.py",
        "bench_profile.py"}  # fmt: skip


def test_every_benchmark_has_a_case() -> None:
    assert {p.name for p in BENCH.glob("bench_*.py")} == set(CASES)


@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(CASES)]
)
def test_benchmark_quick(name: str) -> None:
    proc = subprocess.run(
        [sys.executable, str(BENCH / name), *CASES[name]],
        capture_output=True, text=True, check=False, cwd=BENCH, timeout=590,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    # It printed its tables, with measured numbers in them and none of them NaN or infinite.
    tables = proc.stdout[proc.stdout.index("==") :] if "==" in proc.stdout else ""
    numbers = [float(v) for v in re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e[-+]?\d+)?", tables)]
    assert tables and numbers, proc.stdout[-2000:]
    assert not re.search(r"\b(nan|inf)\b", tables, re.IGNORECASE), tables[-2000:]
    assert any(v > 0 for v in numbers)
