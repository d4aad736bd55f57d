"""The per-vehicle runtime: Algorithm 1 with one OS process per vehicle, over Zenoh.

A flight is a :class:`~flatswarm.Setup` made by a factory (so that every process can rebuild
it). ``run_world(setup, options)`` integrates the plant and waits for vehicles started anywhere
(``flatswarm world`` / ``flatswarm vehicle``); ``fly(setup, options)`` is the one-host
convenience that starts the vehicles as its children. Every process calls the core's per-agent
functions (:class:`Program`). The runtime imports the core only: neither ``experiments`` nor
``systems``.
"""

from ._checks import MAX_VEHICLES, check_setup
from ._launcher import fly, vehicle_command
from ._membership import member_capacity
from ._messages import Kind, Layouts, Rejected, decode, encode, run_hash
from ._options import FlightOptions, parse_kill
from ._program import Program
from ._result import FlightError, FlightResult
from ._transport import ROUTER_ABOVE, key, run_router
from ._vehicle import run_vehicle
from ._world import run_world

__all__ = [
    "MAX_VEHICLES",
    "ROUTER_ABOVE",
    "FlightError",
    "FlightOptions",
    "FlightResult",
    "Kind",
    "Layouts",
    "Program",
    "Rejected",
    "check_setup",
    "decode",
    "encode",
    "fly",
    "key",
    "member_capacity",
    "parse_kill",
    "run_hash",
    "run_router",
    "run_vehicle",
    "run_world",
    "vehicle_command",
]
