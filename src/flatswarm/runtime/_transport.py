"""Zenoh sessions and the key space ``flatswarm/<run>/<vehicle>/<kind>``.

Defaults keep everything on this host: peer mode, TCP on 127.0.0.1 only, multicast scouting
off, explicit listen and connect endpoints. The launcher listens; every vehicle connects to it
(and, as a peer, listens on an ephemeral loopback port that gossip tells the others, so peers
talk directly). For larger N the launcher opens its session as a router and the vehicles connect
as clients: one hub instead of a full mesh of N² links.

The per-tick subscriptions are called back on the Zenoh thread that receives the message
(:func:`direct`), each such thread keeping its Python thread state between calls.

Keys (``<vehicle>`` is the vehicle the data is about, ``world`` for the world):

* ``flatswarm/<run>/<i>/meas``  world → i: its measurement and member list, per tick, followed
  in the same put by the ``mocap`` record of its members' states (``model`` measurement);
* ``flatswarm/<run>/<i>/zv``    i → neighbours: (z^i, v^i); also a queryable of the latest;
* ``flatswarm/<run>/<i>/u``     i → world: u^i;
* ``flatswarm/<run>/<i>/alive`` liveliness token of vehicle i (``world/alive`` of the world);
* ``flatswarm/<run>/world/stop`` the end of the run.
"""

from __future__ import annotations

import functools
import json
import re
import socket
import threading
from collections.abc import Callable
from typing import Any

from .._errors import FlatswarmError

PREFIX = "flatswarm"
#: Above this many vehicles the launcher is a Zenoh router and vehicles are its clients.
ROUTER_ABOVE = 16
_ENDPOINT = re.compile(r"^(tcp|udp|quic|tls|unixsock-stream)/.+$")
_RUN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_ID = re.compile(r"0|[1-9][0-9]{0,8}", re.ASCII)


def key(run: str, vehicle: int | str, kind: str) -> str:
    """``flatswarm/<run>/<vehicle>/<kind>``."""
    return f"{PREFIX}/{run}/{vehicle}/{kind}"


def check_run_id(run: str) -> str:
    """A run id is one key segment: 1–64 letters, digits, '-' or '_'."""
    if not isinstance(run, str) or not _RUN.match(run):
        raise FlatswarmError(
            f"run id must be 1-64 letters, digits, '-' or '_' (one key segment), got {run!r}"
        )
    return run


def check_endpoint(endpoint: str, option: str = "--listen") -> str:
    """A Zenoh endpoint such as ``tcp/127.0.0.1:7447``, with a fixed port (the vehicles are told
    where to connect)."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint) or len(endpoint) > 200:
        raise FlatswarmError(
            f"argument {option}: expected a Zenoh endpoint such as tcp/127.0.0.1:7447, got "
            f"{endpoint!r}"
        )
    port = endpoint.rsplit(":", 1)[-1] if ":" in endpoint.split("/", 1)[1] else ""
    if endpoint.split("/", 1)[0] in ("tcp", "udp", "quic", "tls") and (
        not port.isdigit() or not 0 < int(port) < 65536
    ):
        raise FlatswarmError(
            f"argument {option}: the endpoint needs a port in 1..65535, got {endpoint!r}"
        )
    return endpoint


def connect_to(listen: str) -> str:
    """Where local vehicles connect for a launcher listening on ``listen`` (an unspecified
    address such as 0.0.0.0 is reached on loopback)."""
    for anyaddr in ("0.0.0.0", "[::]"):
        if f"/{anyaddr}:" in listen:
            return listen.replace(anyaddr, "127.0.0.1" if anyaddr == "0.0.0.0" else "[::1]")
    return listen


def vehicle_id(segment: str, n: int) -> int:
    """The vehicle a key segment names (canonical decimal in 0..n-1), or -1."""
    if _ID.fullmatch(segment) is None:
        return -1
    i = int(segment)
    return i if i < n else -1


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


def config(mode: str, listen: list[str], connect: list[str]) -> Any:
    """A Zenoh config: ``mode`` (peer, router or client), explicit endpoints, no multicast."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def open_session(mode: str, listen: list[str], connect: list[str]) -> Any:
    """An open Zenoh session, or a :class:`FlatswarmError` naming the endpoint."""
    import zenoh

    try:
        return zenoh.open(config(mode, listen, connect))
    except Exception as exc:  # zenoh raises its own ZError on a busy or bad endpoint
        where = ", ".join(listen or connect)
        # Zenoh's message carries its source paths; its first clause is what a user needs
        reason = str(exc).split(" at ")[0].splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise FlatswarmError(f"cannot open a Zenoh {mode} session on {where}: {reason}") from None


def open_retrying(mode: str, listen: list[str], connect: list[str], wait_s: float) -> Any:
    """:func:`open_session`, retried for up to ``wait_s`` seconds while nothing listens on the
    endpoints yet (a vehicle may start before its world or router)."""
    import time

    end = time.monotonic() + wait_s
    while True:
        try:
            return open_session(mode, listen, connect)
        except FlatswarmError:
            if time.monotonic() > end:
                raise
            time.sleep(0.5)


def publisher(session: Any, key_expr: str) -> Any:
    """A publisher that blocks rather than drops when a queue is full: a lost measurement or
    input would stall a lockstep tick until its timeout."""
    import zenoh

    return session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.BLOCK)


def direct(fn: Callable[[Any], Any]) -> Any:
    """A Zenoh callback run on the Zenoh thread that receives the message, not handed to a
    Python thread of its own (one thread wake-up less per message).

    Each such thread keeps its Python thread state from its first call on: without it, every
    call would create and destroy one (PyGILState_Ensure on a thread Python does not know),
    which costs more than the callback itself."""
    import zenoh

    def call(arg: Any) -> Any:
        if threading.get_ident() not in _PINNED:
            _pin_thread_state()
        return fn(arg)

    return zenoh.handlers.Callback(call, indirect=False)


#: Zenoh threads whose Python thread state is kept (see :func:`direct`).
_PINNED: set[int] = set()


def _pin_thread_state() -> None:
    """Keep this (foreign) thread's Python thread state alive between callbacks: one more
    PyGILState_Ensure, never released, so the state's count never drops to zero (the GIL is
    still released after each callback by its own Ensure/Release pair)."""
    import ctypes

    ctypes.pythonapi.PyGILState_Ensure()
    _PINNED.add(threading.get_ident())


def guarded(fn: Callable[..., None]) -> Callable[..., None]:
    """A Zenoh callback that never raises into Zenoh (whose threads would log a traceback): an
    unexpected error is counted on the object's ``callback_errors`` and the message dropped."""

    @functools.wraps(fn)
    def wrapper(self: Any, *args: Any) -> None:
        try:
            fn(self, *args)
        except Exception:
            self.callback_errors = getattr(self, "callback_errors", 0) + 1

    return wrapper


def payload(sample: Any) -> bytes:
    """The bytes of a Zenoh sample."""
    return bytes(sample.payload.to_bytes())


def run_router(
    listen: list[str], connect: list[str], *, stop: Any = None, say: Callable[[str], None] = print
) -> int:
    """A Zenoh router session (``flatswarm router``) until SIGINT/SIGTERM, or until ``stop``
    (a ``threading.Event``) is set: one per host, relaying its vehicles to the others."""
    import signal
    import threading

    event = stop or threading.Event()
    for ep in listen:
        check_endpoint(ep)
    for ep in connect:
        check_endpoint(ep, "--connect")
    session = open_session("router", listen, connect)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: event.set())
    try:
        say(f"router: listening on {', '.join(listen)}"
            + (f", connected to {', '.join(connect)}" if connect else ""))  # fmt: skip
        while not event.wait(0.2):
            pass
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
        session.close()
    return 0
