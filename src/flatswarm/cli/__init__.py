"""The ``flatswarm`` command: a thin stateful shell over the pure library.

Exit codes:

* 0 success;
* 1 ``reproduce`` ran but missed an acceptance bound (nothing else exits 1);
* 2 bad input: one line on stderr, ``flatswarm: error: ...``, naming the field or option, no
  traceback. This includes an unusable ``--out`` folder or scenario file, an output that
  cannot be written (a full or closed standard output: ``cannot write to standard output``)
  and other failures of the environment (``OS error: <reason>: <file>``, e.g. a full disk);
* 3 a run left the model's valid region (thrust ≤ 0, vehicles meeting in altitude, divergence),
  or, for ``fly``, a flight failed (a vehicle died at start-up, or died unasked during the run),
  one line ``flatswarm: run failed: ...``;
* 4 an internal error, i.e. a bug: one line ``flatswarm: internal error: <type>: <message>``;
* 130 interrupted (Ctrl-C).

Every line written to stderr is escaped onto one line and capped at ``MESSAGE_LIMIT`` characters;
output is written with ``errors="backslashreplace"``, so any locale can show it.
"""

from __future__ import annotations

from ._common import REPRODUCE_OUTPUTS
from ._main import build_parser, main

__all__ = ["REPRODUCE_OUTPUTS", "build_parser", "main"]
