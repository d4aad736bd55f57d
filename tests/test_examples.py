"""Every example runs headless and returns its figures."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("*.py"))


@pytest.mark.timeout(300)
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path: Path) -> None:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main()
    assert isinstance(out, dict) and out
    if "roundtrip_error" in out:
        assert out["roundtrip_error"] < 1e-9
    if "exact" in out:  # modelling the coupling must pay off, on the crossing and on your own
        assert out["exact"] < out["approximate"] < out["nominal"]
