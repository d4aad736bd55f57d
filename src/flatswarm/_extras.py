"""Optional dependencies, by extra: the core needs only JAX, NumPy, SciPy and python-control.

A command that needs a missing extra ends with one line naming it (see :func:`missing_extra`),
not with an ImportError's traceback.
"""

from __future__ import annotations

#: The top-level module of each optional dependency, and the extra that installs it.
EXTRAS: dict[str, str] = {
    "zenoh": "runtime",
    "matplotlib": "plots",
    "PIL": "plots",
    "tqdm": "plots",
    "mcap": "plots",
    "casadi": "nmpc",
}


def missing_extra(exc: BaseException) -> str | None:
    """The one-line message for an import of a missing optional dependency, else None."""
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    root = exc.name.split(".")[0]
    extra = EXTRAS.get(root)
    if extra is None:
        return None
    return (
        f"this needs {root!r}, from the [{extra}] extra: "
        f"pip install 'flatswarm[{extra}]' (make installs every extra)"
    )
