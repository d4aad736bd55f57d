"""Module and class sizes, read from the source: no module over 400 lines (a CLI module over 300),
no class over 250 (``end_lineno - lineno + 1`` of its ``class`` statement).

The files still being split are allowed their size of today, no more: an entry fails the test if
its file grows, and once the split brings it within the limit the entry must go.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "flatswarm"
MODULE_LIMIT = 400
CLI_LIMIT = 300
CLASS_LIMIT = 250

#: Over the limit today, being split (issue 18): the most lines each may have until then.
#: Modules by path under src/flatswarm, classes as "path::Class".
ALLOWED: dict[str, int] = {
    "experiments/_simulation.py": 425,  # the far field's plant hook
}


def _limit(rel: str) -> int:
    return CLI_LIMIT if rel.startswith("cli/") or rel == "__main__.py" else MODULE_LIMIT


def _sizes() -> dict[str, tuple[int, int]]:
    """{module path or "path::Class": (lines, limit)} of every module and class under SRC."""
    out: dict[str, tuple[int, int]] = {}
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        text = path.read_text(encoding="utf-8")
        out[rel] = (len(text.splitlines()), _limit(rel))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                assert node.end_lineno is not None
                out[f"{rel}::{node.name}"] = (node.end_lineno - node.lineno + 1, CLASS_LIMIT)
    return out


SIZES = _sizes()


def test_no_module_or_class_over_its_limit() -> None:
    over = sorted(
        f"{name}: {lines} lines (limit {ALLOWED.get(name, limit)})"
        for name, (lines, limit) in SIZES.items()
        if lines > ALLOWED.get(name, limit)
    )
    assert over == []


def test_the_allow_list_is_current() -> None:
    """Every entry names a module or class that is still over its limit (else remove it)."""
    stale = sorted(
        name for name in ALLOWED if name not in SIZES or SIZES[name][0] <= SIZES[name][1]
    )
    assert stale == []


def test_the_sizes_are_read() -> None:
    """The reader counts modules and classes (else the tests above could not fail)."""
    lines, limit = SIZES["experiments/_scenario.py::Scenario"]
    assert 100 < lines <= limit == CLASS_LIMIT
    assert SIZES["cli/_main.py"][1] == CLI_LIMIT
    assert SIZES["experiments/_scenario.py"][1] == MODULE_LIMIT
    assert len(SIZES) > 100
