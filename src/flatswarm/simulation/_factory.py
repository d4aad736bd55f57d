"""Setups from factories: ``path/to/file.py:NAME`` or ``package.module:NAME`` called with
keyword arguments (``--setup``, ``--set``), the Setup carrying its source so that another process
(a vehicle, a host) rebuilds the same run."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError
from ._setup import Setup, SetupSource, _jsonable, _kind

#: Longest factory reference accepted (a guard against a command line typed wrong).
MAX_REFERENCE = 500


def _split_reference(ref: str) -> tuple[str, str]:
    if not isinstance(ref, str) or len(ref) > MAX_REFERENCE:
        raise FlatswarmError(f"--setup: expected PATH.py:NAME or package.module:NAME, got {ref!r}")
    head, sep, name = ref.rpartition(":")
    if not sep or not head or not name.isidentifier():
        raise FlatswarmError(
            f"--setup: expected PATH.py:NAME or package.module:NAME (NAME a Python identifier), "
            f"got {ref!r}"
        )
    return head, name


def resolve_factory(ref: str) -> Callable[..., Any]:
    """The callable ``ref`` names: ``path/to/file.py:NAME`` (imported from that file) or
    ``package.module:NAME`` (imported by name)."""
    head, name = _split_reference(ref)
    if head.endswith(".py"):
        path = Path(head).expanduser()
        if not path.is_file():
            raise FlatswarmError(f"--setup: no such file {head!r}")
        tag = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        mod_name = f"flatswarm_setup_{tag}"
        module = sys.modules.get(mod_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(mod_name, path)
            if spec is None or spec.loader is None:
                raise FlatswarmError(f"--setup: cannot import {head!r} as Python")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[mod_name]
                raise FlatswarmError(
                    f"--setup: importing {head!r} failed: {type(exc).__name__}: {exc}"
                ) from None
    else:
        try:
            module = importlib.import_module(head)
        except ImportError as exc:
            raise FlatswarmError(f"--setup: cannot import module {head!r}: {exc}") from None
    fn = getattr(module, name, None)
    if fn is None or not callable(fn):
        raise FlatswarmError(f"--setup: {head!r} has no callable named {name!r}")
    return fn  # type: ignore[no-any-return]


def load_setup(ref: str, /, **kwargs: Any) -> Setup:
    """Call the factory ``ref`` (see :func:`resolve_factory`) with ``kwargs`` and return its
    Setup, with its :class:`SetupSource` attached so that other processes can rebuild it (a
    factory may attach its own, with its arguments in canonical form, under the same ``ref``).

    Raises:
        FlatswarmError: the reference does not resolve, the factory refuses the arguments, or
            it does not return a Setup.
    """
    fn = resolve_factory(ref)
    try:
        setup = fn(**kwargs)
    except TypeError as exc:
        raise FlatswarmError(f"--setup {ref}: the factory refused its arguments: {exc}") from None
    if not isinstance(setup, Setup):
        raise FlatswarmError(
            f"--setup {ref}: the factory must return a flatswarm Setup, got {_kind(setup)}"
        )
    if setup.source is not None and setup.source.factory == ref:
        return setup  # the factory named its own canonical arguments
    return replace(setup, source=SetupSource(ref, _jsonable(dict(kwargs))))


def parse_set(items: Sequence[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (``--set``): each VALUE read as a TOML literal where it parses (``4``,
    ``0.5``, ``true``, ``[1, 2]``, ``"text"``), else kept as the string it is (``model=exact``)."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise FlatswarmError(
                f"argument --set: expected KEY=VALUE with KEY a Python identifier, got {item!r}"
            )
        if key in out:
            raise FlatswarmError(f"argument --set: {key!r} is given twice")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        out[key] = value
    return out
