"""The per-vehicle runtime: Algorithm 1 with one OS process per vehicle, over Zenoh.

``fly(scenario, FlightOptions(...))`` spawns a process per vehicle, each calling the core's
per-agent functions (:class:`Program`), and runs the world (the plant) in the launcher. See the
README's "Flying it" section for the key space, the message layouts and the faults.
"""

from ._launcher import FlightError, FlightResult, fly
from ._messages import Kind, Layouts, Rejected, decode, encode, run_hash
from ._options import FlightOptions, parse_kill
from ._program import MAX_VEHICLES, Program, member_capacity
from ._transport import ROUTER_ABOVE, key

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
    "decode",
    "encode",
    "fly",
    "key",
    "member_capacity",
    "parse_kill",
    "run_hash",
]
