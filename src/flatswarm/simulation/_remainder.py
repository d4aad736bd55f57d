"""A plant whose coupling has a remainder beyond its pairs: Δ = Σ pairs + R(X).

The pairwise coupling is summed on neighbour lists as in any plant; ``remainder(X, P, alive)``
adds what no list can carry, evaluated on the whole state at once (the downwash's particle-mesh
far field, ``systems._farfield``). Only the plant integrates it: the controllers' models, the
flat maps and the sensors see the pairwise coupling alone, so for them the remainder is a
disturbance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax

from .._types import Array, JointInput, JointState
from ..model._network import Network

Remainder = Callable[..., Array]


@dataclass(frozen=True)
class RemainderPlant(Network):
    """A :class:`Network` whose dynamics add ``remainder(X, P, alive=None) -> (N, r, m)``.

    Args:
        remainder: the extra Δ; None: none (the plain network).
        hold: the plant's step evaluates it once, at the step's start, and holds it over the RK4
            stages (else at every stage).
        every: with ``hold``, :func:`~flatswarm.simulation.simulate` evaluates it at every
            ``every``-th step only and holds it in between, as the runtime's world does.
    """

    remainder: Remainder | None = None
    hold: bool = True
    every: int = 1

    def _build(self, P: Any) -> None:
        super()._build(P)
        rem, base = self.remainder, self._maps["vector_field"]
        if rem is not None:

            def field(X: JointState, U: JointInput) -> JointState:
                return base(X, U) + rem(X, P)

            self._maps["vector_field"] = jax.jit(field)

    def with_params(self, params: Any) -> RemainderPlant:
        """The same plant with other per-subsystem parameters."""
        return RemainderPlant(
            self.subsystem, self.n, self.coupling, params=params, validate=self.validate,
            guard=self.guard, seed=self.seed, remainder=self.remainder, hold=self.hold,
            every=self.every,
        )  # fmt: skip
