"""The import graph, read from the source (function-level imports included): layers import
downward only, and ``runtime`` depends on the core alone.

Layers, bottom to top, one folder each: the base (``flatswarm/_*.py``: errors, types, extras),
``neighbours``, ``model``, ``control``, ``simulation``, ``systems``, then ``experiments`` and
``baselines``, ``interop``, ``runtime``, and the CLI. ``flatswarm/__init__.py`` is the public
namespace and may name any layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "flatswarm"


def _module(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every flatswarm module ``path`` imports, anywhere in it."""
    mod = _module(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("flatswarm")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("flatswarm"):
                out.add(target)
                out |= {f"{target}.{a.name}" for a in node.names}
    return out


def _layer(mod: str) -> str:
    parts = mod.split(".")
    if len(parts) == 1:
        return "namespace"
    head = parts[1]
    if head in ("cli", "__main__"):
        return "cli"
    if head.startswith("_"):
        return "base"
    return head


GRAPH = {_module(p): _imports(p) for p in SRC.rglob("*.py")}
#: What each layer must never import.
UP = {"systems", "experiments", "baselines", "interop", "runtime", "cli"}
FORBIDDEN = {
    "base": {"neighbours", "model", "control", "simulation", *UP},
    "neighbours": {"model", "control", "simulation", *UP},
    "model": {"control", "simulation", *UP},
    "control": {"simulation", *UP},
    "simulation": UP,
    "systems": {"experiments", "baselines", "interop", "runtime", "cli"},
    "experiments": {"runtime", "cli"},
    "baselines": {"experiments", "runtime", "cli"},
    "interop": {"experiments", "runtime", "cli"},
    "runtime": {"systems", "experiments", "baselines", "interop", "cli"},
}


def _real(mod: str) -> str:
    """The module an imported name lives in (``flatswarm.x.y`` may be a name in ``flatswarm.x``)."""
    while mod not in GRAPH and "." in mod:
        mod = mod.rpartition(".")[0]
    return mod


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_no_upward_import(layer: str) -> None:
    bad = sorted(
        f"{mod} imports {_real(dep)}"
        for mod, deps in GRAPH.items()
        if _layer(mod) == layer
        for dep in deps
        if _layer(_real(dep)) in FORBIDDEN[layer]
    )
    assert bad == []


def test_runtime_depends_on_the_core_only() -> None:
    deps = {_layer(_real(d)) for m, ds in GRAPH.items() if _layer(m) == "runtime" for d in ds}
    core = {"base", "neighbours", "model", "control", "simulation"}
    assert deps <= core | {"runtime", "namespace"}, deps


def test_no_cycle_between_layers() -> None:
    edges = {
        (_layer(m), _layer(_real(d)))
        for m, ds in GRAPH.items()
        for d in ds
        if "namespace" not in (_layer(m), _layer(_real(d))) and _layer(m) != _layer(_real(d))
    }
    cycles = sorted((a, b) for a, b in edges if (b, a) in edges)
    assert cycles == []


def test_the_graph_is_read() -> None:
    """The reader sees relative, absolute and function-level imports (else the tests above
    could not fail)."""
    assert "flatswarm.simulation._setup" in GRAPH["flatswarm.simulation._simulator"]
    assert "flatswarm.runtime._program" in GRAPH["flatswarm.runtime._world"]
    assert any(d.startswith("flatswarm.runtime") for d in GRAPH["flatswarm"])  # lazy fly
    assert _layer("flatswarm.experiments._setups") == "experiments"
    assert _layer("flatswarm.model._network") == "model"
    assert _layer("flatswarm._errors") == "base"


def test_the_folders_are_the_layers() -> None:
    """No concept module left loose at the top: only the base, the namespace and interop."""
    loose = sorted(p.name for p in SRC.glob("*.py"))
    assert loose == [
        "__init__.py",
        "__main__.py",
        "_errors.py",
        "_extras.py",
        "_types.py",
        "interop.py",
    ]


def test_a_vehicle_process_imports_only_what_it_needs() -> None:
    """A vehicle of the crossing scenario loads the core, control, its factory and Zenoh:
    no plotting, no python-control, no CasADi, no progress bars."""
    import subprocess
    import sys

    code = (
        "import sys, flatswarm.runtime._vehicle\n"
        "from flatswarm import load_setup\n"
        "load_setup('flatswarm.experiments:crossing_setup', vehicles=4, controller='exact')\n"
        "print(sorted(m for m in ('matplotlib', 'control', 'casadi', 'PIL', 'tqdm')"
        " if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
