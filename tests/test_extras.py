"""The core runs without the optional extras, and a command that needs one names it."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from flatswarm._extras import EXTRAS, missing_extra

# Every optional dependency made unimportable, as in an install without the extras.
BLOCK = textwrap.dedent(
    """
    import sys
    OPTIONAL = {"zenoh", "matplotlib", "PIL", "tqdm", "casadi", "mcap"}
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in OPTIONAL:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    sys.meta_path.insert(0, Block())
    """
)


def _python(code: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "run.py"
    script.write_text(BLOCK + textwrap.dedent(code))
    return subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=600,
        cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip


def test_every_optional_module_has_an_extra() -> None:
    assert set(EXTRAS.values()) == {"runtime", "plots", "nmpc"}
    text = missing_extra(ModuleNotFoundError("No module named 'zenoh'", name="zenoh"))
    assert text is not None and "[runtime]" in text and "pip install 'flatswarm[runtime]'" in text
    assert missing_extra(ModuleNotFoundError("x", name="numpyy")) is None
    assert missing_extra(ValueError("x")) is None


@pytest.mark.slow
def test_core_simulates_without_extras_and_commands_name_theirs(tmp_path: Path) -> None:
    out = _python(
        f"""
        import flatswarm as fs
        from flatswarm.cli import main
        sys.path.insert(0, "examples")
        import your_own_network as y
        res = fs.simulate(y.setup("nominal", t1=0.5))
        print("E_POS", res.e_pos)
        print("REPRODUCE", main(["reproduce", "--out", {str(tmp_path / "r")!r}]))
        print("FLY", main(["fly", "--vehicles", "2", "--duration", "0.1"]))
        """,
        tmp_path,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines() if " " in line)
    assert float(lines["E_POS"]) > 0
    assert lines["REPRODUCE"] == "2" and lines["FLY"] == "2"
    assert "[plots] extra" in out.stderr and "[runtime] extra" in out.stderr
    assert "Traceback" not in out.stderr
