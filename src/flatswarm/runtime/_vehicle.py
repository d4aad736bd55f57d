"""One vehicle's process: Algorithm 1 over Zenoh.

Per tick k: take its measurement (and, for the ``model`` measurement, its members' states from
the motion-capture record ``mocap`` that comes in the same put), form z^i and v^i, publish
(z^i, v^i), gather the (z^j, v^j) of its members, compute u^i = Ψ^i and publish it to the world.

Members come from the world's measurement message: the world plays the vehicle's neighbour
sensor (its model's in-neighbours at the current state). A vehicle subscribes to each member's
(z, v) key when it first appears (once its own (z, v) of the tick is out), and, because a
subscription declared late can miss a message already sent, asks that member's queryable for
its latest (z, v) at once, and again, with backoff, while it is missing. Members whose
liveliness token is gone are dropped from the information set.

Missing data: a member whose (z, v) for tick k has not arrived by the wait bound (lockstep:
half the tick timeout; real time: 60 % of the period after the measurement), was dropped by
the loss injection, or is held back by ``--delay`` past that bound, is *missing*: under
``hold`` the vehicle uses the last (z, v) it received from it, under ``drop`` it leaves it out
of Ψ^i's model for the tick. Data for a tick already computed is *late*: counted, never used for
its own tick, and kept as the member's last value under ``hold``.

Start-up: the vehicle rebuilds its Setup from the source it was given, asks the world's
queryable ``flatswarm/<run>/world/info`` for the flight (the run id may be left out when one
world answers), and compares the two Setups' digests; on a mismatch it tells the world
(``<i>/refuse``) and exits with code 3, so the flight ends instead of flying a wrong Setup.

This module is the process: its start-up, the handshake with the world, and its report. The
tick is :class:`~._tick.Vehicle`'s, what the world sends comes in through its
:class:`~._inbox.Inbox`, and the (z, v) of its members through its :class:`~._exchange.Exchange`.

Run as ``flatswarm vehicle`` or ``python -m flatswarm.runtime._vehicle --source-file F --id I
--connect ENDPOINT``; it exits by itself when the world says stop, when the world's liveliness
token vanishes, when its parent (``--parent``) dies, or at the flight's deadline. Its report
(counters, timings) goes to the world over ``<i>/report``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from ._stats import peak_rss_mib
from ._tick import Vehicle
from ._transport import direct


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent (the launcher) dies: no orphans."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def configure_cache(cache_dir: str) -> None:
    """JAX's persistent compilation cache, for every compile of this process."""
    import jax

    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


#: Seconds a vehicle waits for the world's flight description before it gives up.
WORLD_WAIT_S = 300.0


class Refused(Exception):
    """The vehicle must not fly (its Setup differs, or its id is not in the roster)."""


def ask_world(session: Any, run: str | None, timeout: float) -> dict[str, Any]:
    """The world's flight description (its info queryable), waited for up to ``timeout`` s."""
    from ._transport import key, payload

    end = time.monotonic() + timeout
    while True:
        found: dict[str, dict[str, Any]] = {}
        for reply in session.get(key(run or "*", "world", "info"), timeout=1.0):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                info = json.loads(payload(ok))
                found[str(info["run"])] = info
            except (ValueError, KeyError, TypeError):
                continue
        if len(found) == 1:
            return next(iter(found.values()))
        if len(found) > 1:
            raise Refused(
                f"several worlds answer ({', '.join(sorted(found))}); name one with --run"
            )
        if time.monotonic() > end:
            where = f"run {run!r}" if run else "any run"
            raise Refused(f"no world answered for {where} within {timeout:g} s")
        time.sleep(0.2)


def run_vehicle(
    source: Any, i: int, connect: str, *, run: str | None = None, mode: str = "client",
    parent: int | None = None, cache_dir: str | None = None, warm_flag: str | None = None,
    say: Any = None, wait_s: float = WORLD_WAIT_S,
) -> int:  # fmt: skip
    """One vehicle, in this process, from start-up to its report (see module). Returns the exit
    code: 0 flown, 1 the world went away or a start-up hook failed, 3 refused."""
    from ..simulation._setup import SetupSource
    from ._options import default_cache_dir
    from ._result import refusal
    from ._transport import key, open_retrying

    say = say or (lambda text: print(text, flush=True))
    configure_cache(cache_dir or default_cache_dir())
    import jax

    # A vehicle's calls are tiny: run them on this thread, not through XLA's dispatch thread
    # (half the CPU of a tick, measured).
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    import flatswarm  # noqa: F401  (float64)

    src = source if isinstance(source, SetupSource) else SetupSource.from_dict(source)
    setup = src.load()
    listen = ["tcp/127.0.0.1:0"] if mode == "peer" else []
    session = open_retrying(mode, listen, [connect], wait_s)
    try:
        try:
            info = ask_world(session, run, wait_s)
        except Refused as exc:
            say(f"vehicle {i}: {exc}")
            return 1
        run = info["run"]
        why = refusal(setup.digest(), info)
        if why is None and not 0 <= i < int(info["n"]):
            why = f"its id is not in the world's roster 0..{int(info['n']) - 1}"
        if why is not None:
            session.put(key(run, i, "refuse"), json.dumps({"reason": why}).encode())
            time.sleep(0.2)  # let the put leave before the session closes
            say(f"vehicle {i}: refused: {why}")
            return 3
        if i in info.get("fail_at_start", []):  # a test hook: a vehicle that dies at start-up
            say(f"vehicle {i}: failing at start-up as asked (fail_at_start)")
            return 1
        spec = {**info, "parent": parent}
        say(f"vehicle {i}: flying run {run} ({info['n']} vehicles)")
        code = _fly(session, spec, i, setup, warm_flag)
        say(f"vehicle {i}: done (exit {code})")
        return code
    finally:
        session.close()


def _fly(session: Any, spec: dict[str, Any], i: int, setup: Any, warm_flag: str | None) -> int:
    from ._transport import key

    veh = Vehicle(spec, i, setup)
    veh.prog.warm_vehicle()
    if warm_flag:  # the compilation cache is filled: the launcher starts the others now
        Path(warm_flag).touch()
    run = spec["run"]
    # the measurement (with the mocap record in the same put) and the members' (z, v) are
    # called back on Zenoh's receiving thread: no hand-over to a Python thread per message
    inbox, ex = veh.inbox, veh.exchange
    session.declare_subscriber(key(run, i, "meas"), direct(inbox.on_meas))
    session.declare_subscriber(key(run, "world", "stop"), inbox.on_stop)
    session.declare_subscriber(key(run, "world", "kill"), inbox.on_kill)
    session.declare_queryable(key(run, i, "zv"), ex.on_query)
    session.declare_queryable(key(run, i, "hello"), ex.on_hello)
    session.liveliness().declare_subscriber(
        key(run, "*", "alive"), inbox.on_liveliness, history=True
    )
    # Members of tick 0, subscribed before this vehicle says it is ready.
    first = [j for j in spec.get("initial_members", {}).get(str(i), []) if j != i]
    for j in first:
        ex.subs[j] = ex.subscribe_zv(session, j)
        ex.last_member[j] = 0
    # Ready only once every initial member answers: its reply comes over the link our
    # subscriptions went out on, so its publications of tick 0 will reach us.
    ex.greet(session, first, float(spec["deadline_s"]))
    token = session.liveliness().declare_token(key(run, i, "alive"))
    code = veh.run_loop(session)
    report = {
        "vehicle": i, "counters": veh.counters.snapshot(),
        "events": {**veh.events, "callback_errors": veh.callback_errors},
        "compute_s": veh.compute, "phases": veh.phases,
        "cpu_s": veh.cpu_s, "ticks": len(veh.compute), "rss_mib": peak_rss_mib(),
    }  # fmt: skip
    session.put(key(run, i, "report"), json.dumps(report).encode())
    time.sleep(0.1)  # the report leaves before the token goes
    token.undeclare()
    return code


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m flatswarm.runtime._vehicle")
    ap.add_argument("--source-file", required=True)
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--mode", choices=("client", "peer"), default="client")
    ap.add_argument("--run", default=None)
    ap.add_argument("--parent", type=int, default=None)
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--warm-flag", default=None)
    args = ap.parse_args(argv)
    if args.parent is not None:
        _die_with_parent()
        if os.getppid() != args.parent:
            return 1
    source = json.loads(Path(args.source_file).read_text())
    try:
        return run_vehicle(
            source, args.id, args.connect, run=args.run, mode=args.mode, parent=args.parent,
            cache_dir=args.cache_dir, warm_flag=args.warm_flag,
        )  # fmt: skip
    except Exception as exc:  # one line for the launcher's log, not a traceback
        from .._errors import FlatswarmError

        if isinstance(exc, FlatswarmError):
            print(f"vehicle {args.id}: {exc}", flush=True)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
