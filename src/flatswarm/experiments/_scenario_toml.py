"""A scenario file: a small regular file of UTF-8 TOML, its keys checked against the fields.

Anything but a small regular file is refused before it is read, and every parser failure is a
:class:`FlatswarmError`.
"""

from __future__ import annotations

import os
import stat
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._errors import FlatswarmError
from ._fields import clip, quote

if TYPE_CHECKING:
    from ._scenario import Scenario

#: Largest scenario file [bytes] :meth:`Scenario.from_toml` reads (1 MiB).
MAX_SCENARIO_BYTES = 2**20
#: Field names of the former 3D scenario, named in the message that refuses them.
RENAMED = {"per_layer": "columns", "layer_spacing": "spacing", "lane_spacing": "column_spacing"}


def scenario_from_toml(cls: type[Scenario], path: str | Path, **overrides: Any) -> Scenario:
    """Read a scenario file of any vehicle; its keys are the field names (``system``
    among them), at the top level or all in one ``[scenario]`` table (not both). Unknown
    keys are errors (the former 3D names are pointed to theirs); ``overrides`` win over the
    file.

    The file must be a regular file of at most ``MAX_SCENARIO_BYTES``, UTF-8 TOML.
    """
    name, data = _read_toml(path)
    if "scenario" in data:
        table = data["scenario"]
        if not isinstance(table, dict):
            raise FlatswarmError(
                f"scenario file {name}: 'scenario' must be a table, got {quote(table)}"
            )
        others = [k for k in data if k != "scenario"]
        twice = [k for k in others if k in table]
        if twice:
            raise FlatswarmError(
                f"scenario file {name}: key {quote(twice[0])} is given twice, in the "
                "[scenario] table and at the top level"
            )
        if others:
            raise FlatswarmError(
                f"scenario file {name}: top-level key {quote(others[0])} beside a [scenario] "
                "table; give all fields in the table or all at the top level"
            )
        data = dict(table)
    known = {f.name for f in fields(cls)}
    unknown = sorted(str(k) for k in {*data, *overrides} - known)
    if unknown:
        shown = ", ".join(
            _key(k) + (f" (now '{RENAMED[k]}')" if k in RENAMED else "") for k in unknown[:5]
        )
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        raise FlatswarmError(
            f"scenario file {name}: unknown field(s) {shown}{more}; "
            f"known: {', '.join(sorted(known))}"
        )
    for key in ("cutoff", "altitudes", "plant_reach", "climbs"):
        if key in data and isinstance(data[key], list):
            data[key] = tuple(data[key])
    data.update(overrides)
    return cls(**data)


def _key(k: str) -> str:
    """A TOML key for a message: bare if it is a short identifier, else quoted and escaped."""
    return k if k.isidentifier() and len(k) <= 40 else quote(k, 40)


def _read_toml(path: str | Path) -> tuple[str, dict[str, Any]]:
    """(quoted name, parsed table) of a scenario file; refuses anything but a small regular file
    before reading it, and turns every parser failure into a :class:`FlatswarmError`."""
    if not isinstance(path, (str, os.PathLike)):
        raise FlatswarmError(f"scenario file must be a path, got {quote(path)}")
    if os.fspath(path) in ("", b""):
        raise FlatswarmError("scenario file path is empty")
    p = Path(path)
    name = quote(str(p))
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise FlatswarmError(f"scenario file {name} does not exist") from None
    except (OSError, ValueError) as exc:
        raise FlatswarmError(f"scenario file {name} cannot be read: {_os_reason(exc)}") from None
    _check_regular(name, st)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
        with os.fdopen(fd, "rb") as fh:
            _check_regular(name, os.fstat(fh.fileno()))  # the file may have changed since stat
            raw = fh.read(MAX_SCENARIO_BYTES + 1)
    except (OSError, ValueError) as exc:
        raise FlatswarmError(f"scenario file {name} cannot be read: {_os_reason(exc)}") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise FlatswarmError(f"scenario file {name} is larger than {MAX_SCENARIO_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FlatswarmError(
            f"scenario file {name} is not UTF-8 text (byte {exc.start}: {clip(exc.reason, 60)})"
        ) from None
    try:
        data = tomllib.loads(text)
    except (RecursionError, MemoryError):
        raise FlatswarmError(
            f"scenario file {name} is not valid TOML: nested too deeply or too large to parse"
        ) from None
    except ValueError as exc:  # tomllib.TOMLDecodeError, or an integer too long for int()
        raise FlatswarmError(f"scenario file {name} is not valid TOML: {clip(str(exc))}") from None
    return name, data


def _check_regular(name: str, st: os.stat_result) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise FlatswarmError(f"scenario file {name} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device or special file"
        raise FlatswarmError(f"scenario file {name} is {kind}, not a regular file")
    if st.st_size > MAX_SCENARIO_BYTES:
        raise FlatswarmError(
            f"scenario file {name} has {st.st_size} bytes, more than the limit of "
            f"{MAX_SCENARIO_BYTES} (1 MiB)"
        )


def _os_reason(exc: BaseException) -> str:
    """The reason of an OS error without the file name (the caller quotes it, capped)."""
    if isinstance(exc, OSError) and exc.strerror:
        return clip(exc.strerror, 120)
    return clip(str(exc) or type(exc).__name__, 120)
