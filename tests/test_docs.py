"""docs/your_own_system.md is tested: its code runs, and its tables match the library.

* every fenced ``python`` block runs, in order, in one namespace (headless; files go to tmp_path);
* the jet table and the list of what works are ``_jetcompat.KNOWN_PRIMITIVES`` and ``WORKS``;
* every message in the error tables is made of text that the library's source really raises.
"""

from __future__ import annotations

import ast
import re
import tempfile
from pathlib import Path

import pytest

from flatswarm._jetcompat import KNOWN_PRIMITIVES, WORKS

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "your_own_system.md"
SRC = ROOT / "src" / "flatswarm"

FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.MULTILINE | re.DOTALL)


def _text() -> str:
    return DOC.read_text(encoding="utf-8")


def _blocks(lang: str) -> list[str]:
    return [body for kind, body in FENCE.findall(_text()) if kind == lang]


def _section(number: int) -> str:
    """The text of ``## <number>.`` up to the next level-2 heading."""
    match = re.search(rf"^## {number}\.(.*?)(?=^## |\Z)", _text(), re.MULTILINE | re.DOTALL)
    assert match, f"section {number} not found in {DOC.name}"
    return match.group(1)


def _table_rows(text: str) -> list[list[str]]:
    """Cells of every markdown table row in ``text``, header and separator rows left out."""
    rows = []
    for line in text.splitlines():
        if not line.startswith("|") or re.match(r"^\|[\s\-|:]+\|$", line):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        rows.append(cells)
    return [r for r in rows if r[0].startswith("`")]


@pytest.mark.timeout(300)
def test_doc_code_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _blocks("python")
    assert len(blocks) >= 6
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the doc's mkdtemp() lands here
    namespace: dict[str, object] = {"__name__": "docs_your_own_system"}
    for n, block in enumerate(blocks, start=1):
        code = compile(block, f"{DOC.name}, python block {n}", "exec")
        exec(code, namespace)
    assert list(tmp_path.rglob("*.png")) and list(tmp_path.rglob("*.json"))


def test_jet_table_is_known_primitives() -> None:
    rows = _table_rows(_section(4))
    doc = {name.strip("`"): advice.replace("\\*", "*") for name, advice in rows}
    assert set(doc) == set(KNOWN_PRIMITIVES), (
        f"only in the doc: {sorted(set(doc) - set(KNOWN_PRIMITIVES))}; "
        f"only in KNOWN_PRIMITIVES: {sorted(set(KNOWN_PRIMITIVES) - set(doc))}"
    )
    assert len(rows) == len(doc)  # no primitive listed twice
    for name, advice in KNOWN_PRIMITIVES.items():
        assert doc[name] == advice, f"the doc's advice for '{name}' differs from KNOWN_PRIMITIVES"
    works = [b for b in _blocks("text") if "jnp.exp" in b]
    assert len(works) == 1 and works[0].splitlines() == list(WORKS)


def _source_messages() -> list[str]:
    """Every string literal in the package, with each f-string field replaced by a NUL."""
    out = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.JoinedStr):
                out.append(
                    "".join(v.value if isinstance(v, ast.Constant) else "\0" for v in node.values)
                )
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                out.append(node.value)
    return out


def test_error_tables_quote_the_source() -> None:
    rows = _table_rows(_section(3))
    assert len(rows) > 30
    source = "\n".join(_source_messages())
    for row in rows:
        for message in re.findall(r"`([^`]+)`", row[0]):
            for piece in message.split("…"):
                piece = piece.strip()
                if len(piece) >= 3:
                    assert piece in source, f"{piece!r} (from {message!r}) is not in the source"
