"""The README and the documentation site are tested: their code runs and their tables are true.

docs/your_own_system.md (the guide):

* every fenced ``python`` block runs, in order, in one namespace (headless; files go to tmp_path);
* the jet table and the list of what works are ``_jetcompat.KNOWN_PRIMITIVES`` and ``WORKS``;
* every message in the error tables is made of text that the library's source really raises.

The README and the other pages:

* every fenced ``python`` block runs, page by page, one namespace a page, except a block whose
  first line is ``# schematic`` (an outline whose names the reader defines);
* the README has at most 150 lines, and its relative links and images point at files that exist;
* every page in mkdocs.yml's nav exists, and every page under docs/ is in the nav;
* the API pages name, in ``::: target`` lines, every name in ``flatswarm.__all__`` and in each
  public subpackage's ``__all__``, and each target is the object the namespace exports;
* the benchmark page's tables are rendered from every file of benchmarks/results/;
* (slow) ``mkdocs build --strict`` succeeds, where mkdocs is installed.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import pytest

from flatswarm.model._jetcompat import KNOWN_PRIMITIVES, WORKS

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "your_own_system.md"
SRC = ROOT / "src" / "flatswarm"
DOCS = ROOT / "docs"
README = ROOT / "README.md"
MKDOCS = ROOT / "mkdocs.yml"
README_MAX_LINES = 150

# Each public namespace and the API page that documents it.
API_PAGES = {
    "flatswarm": "api/flatswarm.md",
    "flatswarm.control": "api/control.md",
    "flatswarm.systems": "api/systems.md",
    "flatswarm.experiments": "api/experiments.md",
    "flatswarm.runtime": "api/runtime.md",
    "flatswarm.interop": "api/interop.md",
    "flatswarm.baselines": "api/baselines.md",
}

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


# -- the README and the site's other pages --------------------------------------------------


def _runnable_blocks(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    blocks = [body for kind, body in FENCE.findall(text) if kind == "python"]
    return [b for b in blocks if not b.lstrip().startswith("# schematic")]


def _pages_with_code() -> list[Path]:
    pages = [README, *sorted(DOCS.rglob("*.md"))]
    return [p for p in pages if p != DOC and _runnable_blocks(p)]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("path", _pages_with_code(), ids=lambda p: str(p.relative_to(ROOT)))
def test_page_code_runs(
    path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # anything a block writes lands in tmp_path
    namespace: dict[str, object] = {"__name__": f"docs_{path.stem}"}
    for n, block in enumerate(_runnable_blocks(path), start=1):
        exec(compile(block, f"{path.name}, python block {n}", "exec"), namespace)
    if path in (README, DOCS / "index.md"):  # the carts: the comment's figures hold (Nominal last)
        assert 0.005 < float(namespace["res"].e_pos) < 0.05  # type: ignore[attr-defined]


def test_readme_example_is_the_quick_start() -> None:
    """The README's example and the getting-started page's runnable one are the same code."""
    readme, index = _runnable_blocks(README), _runnable_blocks(DOCS / "index.md")
    assert len(readme) == 1 and readme[0] in index


def test_readme_is_short() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"


def test_readme_links_exist() -> None:
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    local = [t.split("#")[0] for t in targets if "://" not in t and not t.startswith("#")]
    assert any(t.startswith("docs/") and t.endswith(".md") for t in local)
    assert any(t.endswith((".png", ".gif")) for t in local)
    missing = [t for t in local if not (ROOT / t).is_file()]
    assert not missing, f"README.md links to missing files: {missing}"


def _nav_pages() -> list[str]:
    """The .md files named in mkdocs.yml's nav (read as text: no YAML parser needed)."""
    text = MKDOCS.read_text(encoding="utf-8")
    nav = re.search(r"^nav:\n(.*?)(?=^\S)", text, re.MULTILINE | re.DOTALL)
    assert nav, "mkdocs.yml has no nav"
    return re.findall(r"([\w/.-]+\.md)\s*$", nav.group(1), re.MULTILINE)


def test_nav_pages_exist() -> None:
    pages = _nav_pages()
    assert len(pages) == len(set(pages)), "a page is listed twice in the nav"
    missing = [p for p in pages if not (DOCS / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names missing pages: {missing}"
    every = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert every <= set(pages), f"pages left out of the nav: {sorted(every - set(pages))}"
    assert set(API_PAGES.values()) <= set(pages)


def _resolve(target: str) -> object:
    """The object a ``::: target`` line names: the longest importable module, then attributes."""
    parts = target.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise AssertionError(f"cannot import {target}")


@pytest.mark.parametrize("namespace", sorted(API_PAGES))
def test_api_pages_cover_all(namespace: str) -> None:
    page = DOCS / API_PAGES[namespace]
    targets = re.findall(r"^::: ([\w.]+)\s*$", page.read_text(encoding="utf-8"), re.MULTILINE)
    module = importlib.import_module(namespace)
    names = [t.rsplit(".", 1)[-1] for t in targets]
    assert len(names) == len(set(names)), f"{page.name} documents a name twice"
    public = set(module.__all__)
    assert public <= set(names), f"{page.name} misses {sorted(public - set(names))}"
    assert set(names) <= public, f"{page.name} documents non-public {sorted(set(names) - public)}"
    for target, name in zip(targets, names, strict=True):
        exported = getattr(module, name)
        if isinstance(exported, str | int | float):
            continue  # a constant: the target names it; equal values are not one object
        assert _resolve(target) is exported, f"{target} is not {namespace}.{name}"


def _hooks() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_benchmark_tables_are_generated() -> None:
    hooks = _hooks()
    page = (DOCS / "benchmarks.md").read_text(encoding="utf-8")
    assert "<!-- results: * -->" in page  # a new results file is rendered without an edit here
    assert "hooks.py" in MKDOCS.read_text(encoding="utf-8")
    rendered = hooks.expand(page)
    assert "<!-- results:" not in rendered
    results = sorted((ROOT / "benchmarks" / "results").glob("*.json"))
    assert results
    for path in results:
        assert f"`benchmarks/results/{path.name}`" in rendered
    assert rendered.count("| --- |") >= len(results)
    with pytest.raises(hooks.ResultsError):
        hooks.expand("<!-- results: no_such_file.json -->")
    # One part of a file: its own heading and table; a missing part is an error too.
    part = hooks.expand("<!-- results: nmpc.json#machine -->")
    assert part.startswith("### `benchmarks/results/nmpc.json`, `machine`")
    assert "`cpu_count`" in part and "`rows`" not in part
    with pytest.raises(hooks.ResultsError, match=r"no part 'machine\.nope'"):
        hooks.expand("<!-- results: nmpc.json#machine.nope -->")


def test_result_cells() -> None:
    cell = _hooks().cell
    assert [cell(v) for v in (None, True, 3, 0.0, 0.012345, 1.5e-6, "a|b")] == [
        "–", "yes", "3", "0", "0.01235", "1.500e-06", "a\\|b"
    ]  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_mkdocs_build_strict(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=540,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    for page in _nav_pages():
        html = page.removesuffix(".md")
        html = "index.html" if html == "index" else f"{html.removesuffix('/index')}/index.html"
        assert (site / html).is_file(), f"{page} was not built"
