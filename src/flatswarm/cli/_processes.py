"""``flatswarm simulate`` across processes: ``--processes P`` on this host, or one member of a
cluster (``--coordinator HOST:PORT --num-processes P --process-id I``, the same command on every
host; ``--coordinator auto``: the cluster's own detection, as ``jax.distributed`` has it).

``--processes P`` starts P copies of the same command as members of a cluster on a free
localhost port, waits for them, relays process 0's stdout, and exits with the first failing
member's code (the others stopped), naming it in one line. Every member builds the same run,
joins before any JAX computation, owns a contiguous slab of N/P vehicles and runs the same
loop; only process 0 prints and writes ``--out``. N must be a multiple of the devices (it is
refused, not padded: padding would add vehicles to the plant).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from .._errors import FlatswarmError
from . import _common as _c

#: How often the launcher looks at its members [s].
POLL_S = 0.05
#: Most local processes ``--processes`` starts.
MAX_PROCESSES = 64
#: What the gloo library itself prints on a member's stdout (not relayed).
GLOO = "[Gloo] "
#: A local member's command: ``flatswarm`` by :func:`member_main`.
MEMBER = "from flatswarm.cli._processes import member_main; member_main()"


def add_process_options(p: argparse.ArgumentParser) -> None:
    """``--processes`` and the cluster options of ``simulate``."""
    p.add_argument("--processes", type=int, metavar="P",
                   help="run as P local processes (jax.distributed; P divides N)")  # fmt: skip
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="join a cluster: process 0's address (or 'auto': detected)")  # fmt: skip
    p.add_argument("--num-processes", type=int, metavar="P", help="processes in the cluster")
    p.add_argument("--process-id", type=int, metavar="I", help="this process's index, 0..P-1")


def cmd_simulate(args: argparse.Namespace) -> int:
    """``simulate``: alone, as the launcher of ``--processes``, or as one member."""
    from ._simulate import _cmd_simulate

    member = args.coordinator is not None or args.num_processes is not None
    if member or args.process_id is not None:
        if args.processes is not None and args.processes != args.num_processes:
            raise FlatswarmError("argument --processes: excludes --coordinator (each member "
                                 "is one of --num-processes)")  # fmt: skip
        return _member(args, _cmd_simulate)
    _check_count(args.processes)
    if args.processes is None or args.processes == 1:
        return _cmd_simulate(args)
    _check_divides(args, args.processes)
    return _launch(args, args.processes)


def _check_count(p: int | None) -> None:
    if p is not None and not 1 <= p <= MAX_PROCESSES:
        raise FlatswarmError(f"argument --processes: must be in [1, {MAX_PROCESSES}], got {p}")


def _vehicles(args: argparse.Namespace) -> int:
    """N of the run the options name (a ``--setup`` factory is called to learn it)."""
    from ._source import load, scenario, setup_source

    if args.setup or args.set:
        setup_source(args)
        return int(load(args).n)
    return int(scenario(args).vehicles)


def _check_divides(args: argparse.Namespace, devices: int) -> None:
    n = _vehicles(args)
    if n % devices:
        raise FlatswarmError(
            f"argument --processes: the {n} vehicles do not split into {devices} equal slabs; "
            f"choose N a multiple of {devices}"
        )


def _member(args: argparse.Namespace, run: Any) -> int:
    """Join the cluster, then run ``simulate``: process 0 reports, the others only compute."""
    from ..simulation._processes import Processes, join

    auto = args.coordinator == "auto"
    if auto and (args.num_processes is not None or args.process_id is not None):
        raise FlatswarmError("argument --coordinator auto: the cluster gives the process count "
                             "and index (no --num-processes, --process-id)")  # fmt: skip
    p = Processes() if auto else Processes(args.coordinator, args.num_processes, args.process_id)
    join(p)
    import jax

    if not (args.setup or args.set):  # a factory's N is known once built: simulate checks it
        _check_divides(args, jax.device_count())
    if jax.process_index() == 0:
        return int(run(args))
    args.out = None
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        return int(run(args))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _launch(args: argparse.Namespace, p: int) -> int:
    """P members of a localhost cluster; process 0's stdout relayed, failure in one line."""
    if args.out is not None:  # checked once here, before P processes start
        _c._output_folder(args.out, _c.SIMULATE_OUTPUTS)
    argv = list(getattr(args, "argv", None) or sys.argv[1:])
    where = f"127.0.0.1:{_free_port()}"
    with tempfile.TemporaryDirectory(prefix="flatswarm-processes-") as tmp:
        logs = [(Path(tmp) / f"{i}.out", Path(tmp) / f"{i}.err") for i in range(p)]
        procs = []
        for i, (out, err) in enumerate(logs):
            cmd = [sys.executable, "-c", MEMBER, *argv, "--coordinator", where,
                   "--num-processes", str(p), "--process-id", str(i)]  # fmt: skip
            with out.open("wb") as fo, err.open("wb") as fe:
                procs.append(subprocess.Popen(cmd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL))
        failed = _wait(procs)
        for line in logs[0][0].read_text(errors="replace").splitlines():
            if not line.startswith(GLOO):
                _c._out(line)
        if failed is None:
            return 0
        i, code = failed
        why = _reason(logs[i][1].read_text(errors="replace"))
        how = f"exit {code}" if code > 0 else f"killed by {signal.Signals(-code).name}"
        _c._say(f"flatswarm: process {i} of {p} failed ({how}): {why}")
        return code if 0 < code < 128 else 4


def _reason(err: str) -> str:
    """A member's stderr in a line: its own one-line error, else XLA's fatal log line."""
    lines = err.strip().splitlines()
    said = [ln for ln in lines if ln.startswith("flatswarm:")]
    if said:
        return said[-1]
    fatal = [ln.split("] ", 1)[-1] for ln in lines if re.match(r"[FE]\d{4} ", ln)]
    return (fatal or lines or ["no message"])[0]


def _wait(procs: list[subprocess.Popen[bytes]]) -> tuple[int, int] | None:
    """Wait for every member; at the first nonzero exit stop the others (a member left
    waiting on a collective would wait for the cluster's timeout). The failure, or None."""
    try:
        while True:
            codes = [pr.poll() for pr in procs]
            bad = [(i, c) for i, c in enumerate(codes) if c not in (None, 0)]
            if bad:
                return bad[0]
            if all(c == 0 for c in codes):
                return None
            time.sleep(POLL_S)
    finally:
        for pr in procs:
            if pr.poll() is None:
                pr.terminate()
        for pr in procs:
            try:
                pr.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pr.kill()
                pr.wait()


def member_main() -> None:
    """A local member's entry: ``flatswarm``, except that a failing member leaves at once, where
    ``jax.distributed``'s shutdown would wait for the others (which wait on it)."""
    from ._main import main

    code = main()
    if code:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(code)
    sys.exit(0)
