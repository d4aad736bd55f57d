"""``fly``: a world and its vehicles on one host, the vehicles as the world's children.

Each child runs the same program as ``flatswarm vehicle`` (:mod:`._vehicle`), told only the
Setup's source, its id and where to connect; it rebuilds the Setup itself and checks its digest
against the world's. Start-up is a handshake: vehicle 0 starts first and fills JAX's persistent
compilation cache, then the others start and load from it; tick 0 begins only when every
vehicle's liveliness token is up.

A flight of k ticks ends within startup + k·tick_timeout + SHUTDOWN_GRACE_S, after which every
child is SIGKILLed and reaped. Vehicles also die with the launcher (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..simulation._setup import Setup
from ._checks import check_setup
from ._loop import wait_roster
from ._options import FlightOptions, default_cache_dir
from ._result import FlightResult
from ._transport import connect_to
from ._world import WorldHooks, _World, run_world


class Children:
    """The vehicle processes: spawned, watched, killed and reaped."""

    def __init__(self, source: Path, logs: Path, run: str, endpoint: str, mode: str,
                 cache_dir: str) -> None:  # fmt: skip
        self.source, self.logs, self.run = source, logs, run
        self.endpoint, self.mode, self.cache_dir = endpoint, mode, cache_dir
        self.procs: dict[int, subprocess.Popen[bytes]] = {}
        self.files: list[Any] = []

    def spawn(self, i: int, warm_flag: Path | None = None) -> None:
        log = open(self.logs / f"vehicle-{i}.log", "wb")
        self.files.append(log)
        cmd = vehicle_command(
            self.source, i, self.endpoint, run=self.run, mode=self.mode, parent=os.getpid(),
            cache_dir=self.cache_dir, warm_flag=warm_flag,
        )  # fmt: skip
        self.procs[i] = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            env=vehicle_env(),
        )  # fmt: skip

    def exited(self) -> dict[int, int]:
        return {i: p.returncode for i, p in self.procs.items() if p.poll() is not None}

    def kill(self, i: int) -> None:
        p = self.procs.get(i)
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGKILL)

    def last_line(self, i: int) -> str:
        try:
            lines = (self.logs / f"vehicle-{i}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        lines = [ln for ln in lines if ln.strip()]
        return lines[-1][:300] if lines else ""

    def reap(self, grace: float) -> dict[int, int]:
        """Wait up to ``grace`` s for every child, SIGKILL the rest; their exit codes."""
        end = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in self.files:
            if not f.closed:
                f.close()
        return {i: int(p.returncode) for i, p in self.procs.items()}


def vehicle_env() -> dict[str, str]:
    """A vehicle process's environment: one XLA thread (N processes of spinning Eigen pools
    starve the cores) and unbuffered output."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        env["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false").strip()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def vehicle_command(
    source: Path, i: int, endpoint: str, *, run: str | None = None, mode: str = "client",
    parent: int | None = None, cache_dir: str | None = None, warm_flag: Path | None = None,
) -> list[str]:  # fmt: skip
    """The command line of one vehicle's process (``python -m flatswarm.runtime._vehicle``)."""
    cmd = [sys.executable, "-m", "flatswarm.runtime._vehicle", "--source-file", str(source),
           "--id", str(i), "--connect", endpoint, "--mode", mode]  # fmt: skip
    if run is not None:
        cmd += ["--run", run]
    if parent is not None:
        cmd += ["--parent", str(parent)]
    if cache_dir is not None:
        cmd += ["--cache-dir", cache_dir]
    if warm_flag is not None:
        cmd += ["--warm-flag", str(warm_flag)]
    return cmd


def fly(
    setup: Setup,
    options: FlightOptions | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> FlightResult:
    """Fly ``setup`` with one OS process per vehicle over Zenoh, all on this host (see module
    and :func:`~flatswarm.runtime.run_world`).

    Raises:
        FlatswarmError: bad options or a Setup no process can rebuild (before anything starts).
        FlightError: start-up failed (the failed vehicles are named, every child is killed),
            or the world left the valid region (with the summary so far).
    """
    check_setup(setup)  # before anything reads it
    opt = options or FlightOptions()
    say = progress or (lambda s: None)
    work = Path(tempfile.mkdtemp(prefix="flatswarm-fly-"))
    children: list[Children] = []

    def start(world: _World, info: dict[str, Any]) -> Children:
        src = work / "source.json"
        src.write_text(json.dumps(info["source"]))
        ch = Children(src, work, info["run"], connect_to(_listen_of(world)), info["mode"],
                      opt.cache_dir or default_cache_dir())  # fmt: skip
        children.append(ch)
        n, bound = info["n"], opt.startup_bound(info["n"])
        end = time.monotonic() + bound
        flag = work / "warm"
        ch.spawn(0, warm_flag=flag)
        wait_roster(world, ch, [0], end, bound, ready=flag.exists)
        say("fly: vehicle 0 compiled (the others load from the cache)")
        for i in range(1, n):
            ch.spawn(i)
        return ch

    def reap(grace: float) -> dict[int, int]:
        return children[0].reap(grace) if children else {}

    try:
        return run_world(
            setup, opt, hooks=WorldHooks(start=start, reap=reap), progress=say, local=setup.n
        )
    finally:
        reap(0.0)
        shutil.rmtree(work, ignore_errors=True)


def _listen_of(world: _World) -> str:
    return str(world.listen)
