"""MkDocs hook: the benchmark tables, rendered from ``benchmarks/results/*.json`` at build time.

A page asks for a file with the marker ``<!-- results: NAME.json -->`` on a line of its own, for
one part of it with ``<!-- results: NAME.json#KEY.KEY -->`` (dict keys, dot-separated), and
for every file it has not named with ``<!-- results: * -->``. Each marker is replaced by the
file's content as markdown tables, by one generic rule (no file is special-cased):

* a list of flat records (dicts of scalars) is one table, a column per key;
* a dict of records that share their keys is a table with one row per key; otherwise the dict's
  scalars form a ``key | value`` table, and each nested value gets a heading of its own and the
  same rule;
* a list of other things is rendered item by item, as "run 1", "run 2", ...

Numbers keep 4 significant digits; booleans read "yes"/"no"; a value that is itself nested
inside a table cell is written as compact JSON. A missing file is an error, so that
``mkdocs build --strict`` fails instead of publishing a page without its numbers.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"
MARKER = re.compile(r"^<!-- results: (\S+) -->[ \t]*$", re.MULTILINE)


class ResultsError(Exception):
    """A marker names a results file that does not exist or does not parse."""


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def _flat(value: Any) -> bool:
    """A record whose values are scalars or short lists of scalars."""
    return isinstance(value, dict) and all(
        _scalar(v) or (isinstance(v, list) and all(_scalar(x) for x in v)) for v in value.values()
    )


def cell(value: Any) -> str:
    """One table cell."""
    if value is None:
        text = "–"
    elif isinstance(value, bool):
        text = "yes" if value else "no"
    elif isinstance(value, int):
        text = str(value)
    elif isinstance(value, float):
        if math.isnan(value) or math.isinf(value):
            text = str(value)
        elif value == 0 or 1e-3 <= abs(value) < 1e5:
            text = f"{value:.4g}"
        else:
            text = f"{value:.3e}"
    elif isinstance(value, str):
        text = value
    else:
        text = json.dumps(value, separators=(", ", ": "))
    return text.replace("|", "\\|").replace("\n", " ")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return [*out, ""]


def _columns(records: list[dict[str, Any]]) -> list[str]:
    """Every key of the records, in first-seen order."""
    keys: list[str] = []
    for record in records:
        keys += [k for k in record if k not in keys]
    return keys


def render(value: Any, title: str, level: int) -> list[str]:
    """Markdown for ``value`` under a heading ``title`` of ``level`` (no heading when empty)."""
    out = [f"{'#' * level} {title}", ""] if title else []
    if isinstance(value, list) and value and all(_flat(v) for v in value):
        keys = _columns(value)
        rows = [[cell(r.get(k)) for k in keys] for r in value]
        return out + _table([f"`{k}`" for k in keys], rows)
    if isinstance(value, list):
        if all(_scalar(v) for v in value):
            return [*out, cell(value), ""]
        for n, item in enumerate(value, start=1):
            out += render(item, f"{title + ', ' if title else ''}run {n}", min(level + 1, 6))
        return out
    if not isinstance(value, dict):
        return [*out, cell(value), ""]
    subs = list(value.values())
    if subs and all(_flat(v) for v in subs) and len({tuple(v) for v in subs}) == 1:
        keys = list(subs[0])  # a dict of like records: one row per key
        rows = [[f"`{k}`"] + [cell(r[c]) for c in keys] for k, r in value.items()]
        return out + _table(["", *(f"`{c}`" for c in keys)], rows)
    simple = {k: v for k, v in value.items() if _flat({k: v})}
    if simple:
        out += _table(["key", "value"], [[f"`{k}`", cell(v)] for k, v in simple.items()])
    for key, sub in value.items():
        if key not in simple:
            out += render(sub, f"`{key}`", min(level + 1, 6))
    return out


def render_file(name: str, level: int = 3) -> str:
    """The tables of ``NAME.json`` or of its part ``NAME.json#KEY.KEY``."""
    name, _, part = name.partition("#")
    path = RESULTS / name
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ResultsError(f"benchmarks/results/{name}: {err}") from err
    for key in part.split(".") if part else ():
        if not isinstance(data, dict) or key not in data:
            raise ResultsError(f"benchmarks/results/{name}: no part {part!r}")
        data = data[key]
    title = f"`benchmarks/results/{name}`" + (f", `{part}`" if part else "")
    lines = [f"{'#' * level} {title}", ""]
    lines += render(data, "", level)
    return "\n".join(lines)


def expand(markdown: str) -> str:
    """Replace every results marker in ``markdown`` by its tables."""
    named = {m.group(1).partition("#")[0] for m in MARKER.finditer(markdown)} - {"*"}

    def one(match: re.Match[str]) -> str:
        name = match.group(1)
        if name != "*":
            return render_file(name)
        rest = sorted(p.name for p in RESULTS.glob("*.json") if p.name not in named)
        return "\n".join(render_file(n) for n in rest) if rest else "(no other results files)"

    return MARKER.sub(one, markdown)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """MkDocs event: expand the results markers of each page."""
    return expand(markdown)
