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
import jax.numpy as jnp

from .._errors import FlatswarmError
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
        entries: the (order k, axis j) entries of each subsystem's (r, m) that the remainder
            writes, zero elsewhere; a held value carries these only, (N, E) (the far field
            writes one entry of eight: at 10⁶ vehicles its hold no longer streams 64 MB through
            each RK4 stage). None: all r·m.
    """

    remainder: Remainder | None = None
    hold: bool = True
    every: int = 1
    entries: tuple[tuple[int, int], ...] | None = None

    def _build(self, P: Any) -> None:
        super()._build(P)
        if self.entries is not None:
            if not isinstance(self.entries, tuple) or not self.entries:
                raise FlatswarmError(
                    "remainder plant field 'entries' must be a non-empty tuple of (order, axis) "
                    f"pairs, or None for all of them, got {self.entries!r}"
                )
            seen: set[tuple[int, int]] = set()
            for i, e in enumerate(self.entries):
                ok = isinstance(e, tuple) and len(e) == 2 and all(isinstance(v, int) for v in e)
                if not ok or not (0 <= e[0] < self.r and 0 <= e[1] < self.m) or e in seen:
                    raise FlatswarmError(
                        f"remainder plant field 'entries'[{i}] = {e!r} must be a distinct "
                        f"(order, axis) pair in [0, {self.r}) x [0, {self.m})"
                    )
                seen.add(e)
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
            every=self.every, entries=self.entries,
        )  # fmt: skip

    @property
    def held_width(self) -> int:
        """E, the entries a held remainder carries per subsystem."""
        return self.r * self.m if self.entries is None else len(self.entries)

    def _held_index(self) -> tuple[Array, Array]:
        assert self.entries is not None
        k, j = zip(*self.entries, strict=True)
        return jnp.asarray(k), jnp.asarray(j)

    def held_pick(self, R: Array) -> Array:
        """The held form (N, E) of a remainder's value R (N, r, m): its ``entries``."""
        if self.entries is None:
            return R.reshape(R.shape[0], -1)
        k, j = self._held_index()
        return R[:, k, j]

    def held_add(self, v: Array, held: Array) -> Array:
        """v (N, r, m) plus a held remainder (N, E) at its ``entries``."""
        if self.entries is None:
            return v + held.reshape(v.shape)
        k, j = self._held_index()
        return v.at[:, k, j].add(held)


def remainder_meta(plant: Network) -> dict[str, Any]:
    """What a plant's remainder says of itself in a run's summary (its ``meta()``, e.g. the far
    field's mesh), or {} for a plant without one or a remainder that says nothing."""
    describe = getattr(getattr(plant, "remainder", None), "meta", None)
    return dict(describe()) if callable(describe) else {}
