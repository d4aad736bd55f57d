"""What every command shares: output on one escaped line, the argument types, the output
folder, and the helpers that format a run's summary."""

from __future__ import annotations

import argparse
import io
import math
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any, TextIO

from .._errors import FlatswarmError

#: Longest line the command writes to stderr [characters].
MESSAGE_LIMIT = 500
#: Longest quoted command-line value in a message [characters].
QUOTE_LIMIT = 80
#: Most vehicles ``flatswarm demo`` takes (it prints one line per vehicle).
DEMO_MAX_VEHICLES = 100
#: The files ``reproduce`` writes into ``--out``, checked before it runs. Kept in step with
#: ``experiments/_reproduce.py`` (tests/test_cli.py compares the two).
REPRODUCE_OUTPUTS = (
    "results.json",
    "fig2_downwash.png",
    "fig3_error.png",
    "fig4_trajectories.png",
    "fig5_sweep.png",
    "crossing.gif",
    "crossing_torque.gif",
)
#: The files ``simulate --out`` writes.
SIMULATE_OUTPUTS = ("result.json", "result.png", "trajectories.mcap")


class _StdoutError(Exception):
    """Writing to standard output failed (full disk, closed pipe)."""

    def __init__(self, exc: BaseException) -> None:
        super().__init__(_reason(exc))


def _escape(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _one_line(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` with line breaks and control characters escaped, capped at ``limit``."""
    text = _escape(text[: 2 * limit])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _q(text: str) -> str:
    """A command-line value quoted for a message: repr-escaped, capped at ``QUOTE_LIMIT`` by
    cutting out its middle (a path keeps its start and its file name)."""
    if len(text) > 2 * QUOTE_LIMIT:
        text = text[:QUOTE_LIMIT] + text[-QUOTE_LIMIT:]
        cut = True
    else:
        cut = False
    s = _escape(repr(text))
    if not cut and len(s) <= QUOTE_LIMIT:
        return s
    half = (QUOTE_LIMIT - 3) // 2
    return s[:half] + "..." + s[-half:]


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    try:
        return str(exc) or type(exc).__name__
    except Exception:
        return type(exc).__name__


def _silence(stream: TextIO) -> None:
    """Point a broken stream's descriptor at /dev/null, so that the interpreter's final flush
    succeeds instead of printing 'Exception ignored ...'."""
    try:
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):
        return
    try:
        os.dup2(null, fd)
    except OSError:
        pass
    finally:
        os.close(null)


def _say(text: str) -> None:
    """One line on stderr; a broken stderr is silenced, never raised."""
    try:
        sys.stderr.write(_one_line(text) + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        _silence(sys.stderr)


def _out(text: str) -> None:
    """One line on stdout; a failure becomes :class:`_StdoutError`."""
    try:
        print(text)
    except (OSError, ValueError) as exc:  # ValueError: stdout closed
        raise _StdoutError(exc) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        _say(f"flatswarm: error: {message}")
        raise SystemExit(2)

    def _print_message(self, message: str, file: Any = None) -> None:
        # argparse ignores a failed write; a failed --help on stdout must be reported.
        if not message:
            return
        stream = file or sys.stderr
        try:
            stream.write(message)
        except (OSError, ValueError) as exc:
            if stream is sys.stdout:
                raise _StdoutError(exc) from None


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {_q(text)}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {_q(text)}")
    return v


def _demo_vehicles(text: str) -> int:
    try:
        n = int(text) if len(text) <= 20 else 0
    except ValueError:
        n = 0
    if not 1 <= n <= DEMO_MAX_VEHICLES:
        raise argparse.ArgumentTypeError(
            f"must be an integer in [1, {DEMO_MAX_VEHICLES}], got {_q(text)}"
        )
    return n


def _output_folder(text: str, names: tuple[str, ...] = REPRODUCE_OUTPUTS) -> Path:
    """``--out`` made and checked before anything runs: a writable folder in which none of
    ``names`` (default ``REPRODUCE_OUTPUTS``) is taken by a folder or an unwritable file."""
    if text == "":
        raise FlatswarmError("argument --out: must not be empty")
    name, p = _q(text), Path(text)
    try:
        exists_elsewise = p.exists() and not p.is_dir()
        if not exists_elsewise:
            p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlatswarmError(
            f"argument --out: cannot create folder {name}: {_reason(exc)}"
        ) from None
    except ValueError as exc:  # an embedded NUL
        raise FlatswarmError(f"argument --out: {name} is not a valid path: {exc}") from None
    if exists_elsewise:
        raise FlatswarmError(f"argument --out: {name} exists and is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flatswarm-write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise FlatswarmError(
            f"argument --out: folder {name} is not writable: {_reason(exc)}"
        ) from None
    for fname in names:
        target = p / fname
        try:
            st = os.stat(target)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise FlatswarmError(
                f"argument --out: cannot use '{fname}' in {name}: {_reason(exc)}"
            ) from None
        if stat.S_ISDIR(st.st_mode):
            raise FlatswarmError(
                f"argument --out: '{fname}' in {name} is a folder; reproduce writes that file"
            )
        if not stat.S_ISREG(st.st_mode):
            raise FlatswarmError(
                f"argument --out: '{fname}' in {name} is not a regular file; "
                "reproduce writes that file"
            )
        try:
            with open(target, "ab"):  # neither truncates nor changes it
                pass
        except OSError as exc:
            raise FlatswarmError(
                f"argument --out: existing file '{fname}' in {name} is not writable: {_reason(exc)}"
            ) from None
    return p


def _reach(values: list[str]) -> str | tuple[float, float]:
    """``--plant-reach``: all, auto, far, truncated, or two numbers R_x R_y."""
    if len(values) == 1 and values[0] in ("all", "auto", "far", "truncated"):
        return values[0]
    if len(values) != 2:
        raise FlatswarmError(
            "argument --plant-reach: expected 'all', 'auto', 'far', 'truncated' or two numbers "
            f"RX RY, got "
            f"{' '.join(_q(v) for v in values[:3])}"
        )
    try:
        return (_finite(values[0]), _finite(values[1]))
    except argparse.ArgumentTypeError as exc:
        raise FlatswarmError(f"argument --plant-reach: {exc}") from None


#: Estimated run time [s] above which ``simulate`` shows a progress bar on stderr.
PROGRESS_AFTER_S = 10.0


def _add_timing(summary: dict[str, Any], timing: dict[str, float], wall: float, vs: int) -> None:
    """The JSON timing fields of ``simulate``: wall times, and µs per vehicle-step (vs of them)."""
    run = timing.get("run_s", 0.0)
    summary["wall_s"] = {"run": run, "compile": timing.get("compile_s", 0.0), "total": wall}
    summary["us_per_vehicle_step"] = 1e6 * run / vs
    summary["us_per_vehicle_step_all_in"] = 1e6 * wall / vs


def _check_record_size(steps: int, n: int, r: int, m: int) -> None:
    """``--record`` refused up front when its series would exceed the simulator's limit."""
    from ..simulation._simulator import MAX_RECORD_BYTES, Record

    size = steps * Record(series=True).bytes_per_step(n, r, m, 2)
    if size > MAX_RECORD_BYTES:
        raise FlatswarmError(
            f"argument --record: {steps} steps of {n} vehicles need about "
            f"{size / 2**30:.1f} GiB of series (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB); "
            "leave out --record (the run then keeps its reductions only) or run fewer steps"
        )


def _comm_text(v: float | None) -> str:
    return "not counted" if v is None else f"{v:.2f}"


def _save_log(res: Any, out: Path) -> None:
    """``trajectories.mcap`` beside the result, or one line saying why there is none."""
    if res.save_log(out / "trajectories.mcap") is None:
        _say("flatswarm: no trajectories.mcap: the run is longer than the log's limit")


def _dead_text(d: dict[str, Any]) -> str:
    killed = "" if d.get("killed_at_s") is None else f"killed at {d['killed_at_s']:g} s, "
    ms = d.get("detection_ms")
    after = "" if ms is None else f" ({ms:.0f} ms after the kill)"
    return f"vehicle {d['vehicle']} ({killed}removed at {d.get('detected_at_s', 0):g} s{after})"


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _positive_int(name: str, v: Any, most: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= most:
        raise FlatswarmError(f"argument {name}: must be an integer in [1, {most}], got {v!r}")
    return v


def _robust_streams() -> None:
    """Write what the locale cannot encode as backslash escapes instead of failing."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError, TypeError, io.UnsupportedOperation):
                pass


def _stdout_broken() -> BaseException | None:
    """The error of flushing stdout, or None when it flushes."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError) as exc:
        return exc
    return None
