"""The plant's step: RK4 with the input held, on the plant's own coupling (all pairs, a
neighbour list, or summed block by block; a list-summed coupling at two stages of four,
:func:`rk4_split`), and its per-step checks. Shared by :func:`simulate`
and the runtime's world, so that both integrate the same plant."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from .._types import Array, JointInput, JointState
from ..model import _sums
from ..model._flatmap import coupling_delta
from ..model._network import Network
from ..neighbours._cells import Neighbours
from ._remainder import RemainderPlant

Field = Callable[[JointState, JointInput], JointState]


def rk4_step(field: Field, X: JointState, U: JointInput, dt: float) -> JointState:
    """One classical Runge–Kutta step with U held constant."""
    k1 = field(X, U)
    k2 = field(X + 0.5 * dt * k1, U)
    k3 = field(X + 0.5 * dt * k2, U)
    k4 = field(X + dt * k3, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_stages(
    field: Field, X: JointState, U: JointInput, dt: float, probe: Field
) -> tuple[JointState, Array]:
    """:func:`rk4_step`'s result, the same arithmetic, and ``probe(Y, U)`` (a (N,) bool test of
    a state) and-ed over the three intermediate points where it evaluates the field: a region left
    within the step is seen there. The points are probed one by one, not stacked: a stack of
    three states is a pass over memory that costs more than the probe (measured)."""
    k1 = field(X, U)
    y2 = X + 0.5 * dt * k1
    k2 = field(y2, U)
    y3 = X + 0.5 * dt * k2
    k3 = field(y3, U)
    y4 = X + dt * k3
    k4 = field(y4, U)
    ok = probe(y2, U) & probe(y3, U) & probe(y4, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), ok


def rk4_split(
    own: Field,
    coupling: Callable[[JointState], Array],
    X: JointState,
    U: JointInput,
    dt: float,
    probe: Field | None = None,
) -> Any:
    """RK4 of Ẋ = own(X, U) + coupling(X) with the coupling evaluated at two of the four
    stages: at the step's start and at its first midpoint, reused at the second midpoint and
    extrapolated linearly to the end. Its weights then sum to dt·coupling(y2), the explicit
    midpoint rule: second order in the coupling, while the subsystems' own field keeps RK4's
    fourth. With ``probe``: ``(X, ok)`` as :func:`rk4_stages`."""
    d1 = coupling(X)
    k1 = own(X, U) + d1
    y2 = X + 0.5 * dt * k1
    d2 = coupling(y2)
    k2 = own(y2, U) + d2
    y3 = X + 0.5 * dt * k2
    k3 = own(y3, U) + d2
    y4 = X + dt * k3
    k4 = own(y4, U) + (2.0 * d2 - d1)
    Xn = X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if probe is None:
        return Xn
    return Xn, probe(y2, U) & probe(y3, U) & probe(y4, U)


PlantStep = Callable[..., JointState]


def splits(plant: Network) -> bool:
    """Whether :func:`plant_step` evaluates the plant's coupling at two RK4 stages of four
    (:func:`rk4_split`): where it is summed on neighbour lists, the swarm-scale plant, whose
    coupling is most of a step's cost (at 10⁵ vehicles 66 % of the loop, four evaluations of
    15 ms). All pairs (the paper's plant, N ≤ 256 by default) keep RK4 at every stage."""
    cpl = plant.coupling
    return cpl is not None and cpl.neighbours is not None


def plant_step(
    plant: Network,
    dt: float,
    probe: Field | None = None,
    *,
    blocked: bool = True,
    split: bool | None = None,
) -> PlantStep:
    """The plant's step, shared by :func:`simulate` and the runtime's world:
    ``step(X, U, nb=None, alive=None) -> X`` after one period dt under U held (RK4;
    see ``split``).

    ``nb``: the plant's neighbour list for this step (else the coupling sums over all pairs, or
    searches its own list at every evaluation). ``alive`` (N,) bool: the others are removed
    (their coupling vanishes and their state is frozen), as when a vehicle dies in flight.
    With ``probe(Y, U) -> (N,) bool``: ``(X, ok)``, the probe and-ed over the step's
    intermediate points (:func:`rk4_stages`).
    A :class:`RemainderPlant` adds its remainder, held over the step or at every stage; a given
    ``held`` (N, E), its ``held_pick`` form, is added in its place (a remainder held over
    several steps).
    ``blocked``: sum a list's rows block by block (cache-sized; one device), else in one pass.
    ``split``: the coupling at two stages of four (:func:`rk4_split`); None: :func:`splits`. A
    remainder not held (``hold`` false) is still evaluated at all four stages.
    Both drivers leave it None, so that ``fly`` and ``simulate`` integrate one plant.
    """
    integrate: Callable[..., Any] = rk4_step if probe is None else partial(rk4_stages, probe=probe)
    _, _, field_p = plant.maps()
    P, cpl = plant.params, plant.coupling
    fbar = jax.vmap(plant.subsystem.vector_field, in_axes=(0, 0, None if P is None else 0))
    rem = plant.remainder if isinstance(plant, RemainderPlant) else None
    hold = isinstance(plant, RemainderPlant) and plant.hold
    two = splits(plant) if split is None else bool(split) and cpl is not None

    def plus(v: Array, Y: Array, held: Array | None, alive: Array | None) -> Array:
        if rem is None:  # nothing added: a plain plant's arithmetic stays bit for bit
            return v
        if held is not None:
            assert isinstance(plant, RemainderPlant)
            return plant.held_add(v, held)
        return v + rem(Y, P, alive)

    def coupling(Y: Array, nb: Neighbours | None, alive: Array | None) -> Array:
        assert cpl is not None
        if nb is None or alive is not None:
            return coupling_delta(cpl, Y, P, alive, nb)
        # Not under jet: the coupling may be summed block by block (cache-sized).
        delta = _sums.blocked_delta if blocked else _sums.neighbour_sum
        return delta(cpl, Y, nb, P)

    def step(
        X: JointState,
        U: JointInput,
        nb: Neighbours | None = None,
        alive: Array | None = None,
        held: Array | None = None,
    ) -> Any:
        if held is None and rem is not None and hold:
            assert isinstance(plant, RemainderPlant)
            held = plant.held_pick(rem(X, P, alive))
        if alive is not None:
            assert probe is None

        def field(Y: Array, W: Array) -> Array:
            if nb is None or cpl is None:
                return plus(field_p(Y, W, P, None, nb), Y, held, None)
            return plus(fbar(Y, W, P) + coupling(Y, nb, None), Y, held, None)

        def own(Y: Array, W: Array) -> Array:
            return plus(fbar(Y, W, P), Y, held, alive)

        if two:
            out = rk4_split(own, lambda Y: coupling(Y, nb, alive), X, U, dt, probe)
        elif alive is not None:
            out = rk4_step(lambda Y, W: plus(field_p(Y, W, P, alive, nb), Y, held, alive), X, U, dt)
        else:
            out = integrate(field, X, U, dt)
        return out if alive is None else jnp.where(alive[:, None, None], out, X)

    return step


def held_remainder(plant: Network) -> Callable[..., tuple[Array, Array]] | None:
    """For a :class:`RemainderPlant` held (``hold``) and evaluated every ``every`` > 1 steps:
    ``hold(X, k, last, alive=None, reset=False) -> (held, last)``, the remainder at step k's
    start for ``plant_step``'s ``held`` (N, E), and its last two evaluations (2, N, E) (the
    plant's ``held_pick`` form, ``held_shape``), the loop's carry (``simulate``'s scan, the
    runtime world's tick). Else None.

    ``reset`` (a traced bool) evaluates it now and holds it flat until the next evaluation, as
    at k = 0: the world resets it when a vehicle is removed, whose wake would otherwise stay in
    the held value and then in its slope. (The next interval's slope then spans fewer than
    ``every`` steps, so it is under-estimated, never over.)

    ``held`` is extrapolated linearly from the last two evaluations: second order in the hold,
    where the last value alone would lag by up to every − 1 steps (at N = 64, every = 10: e_pos
    −0.19 % against evaluating at every step, −1.0 % holding the last value)."""
    if not isinstance(plant, RemainderPlant) or plant.remainder is None:
        return None
    if not plant.hold or plant.every <= 1:
        return None
    rp, rem, P, every = plant, plant.remainder, plant.params, plant.every

    def hold(
        X: Array, k: Array, last: Array, alive: Array | None = None, reset: Any = False
    ) -> tuple[Array, Array]:
        j = k % every
        first = (k == 0) | reset

        def fresh() -> Array:
            new = rp.held_pick(rem(X, P, alive))
            return jnp.stack([jnp.where(first, new, last[1]), new])

        last = jax.lax.cond((j == 0) | first, fresh, lambda: last)
        return last[1] + (j / every) * (last[1] - last[0]), last

    return hold


def held_shape(plant: Network, n: int) -> tuple[int, ...]:
    """The shape of ``held_remainder``'s carry for n subsystems: (2, n, E), or (0,) for a plant
    that holds nothing over steps."""
    if held_remainder(plant) is None:
        return (0,)
    assert isinstance(plant, RemainderPlant)
    return (2, n, plant.held_width)


def plant_checks(plant: Network) -> Callable[..., tuple[Array, Array, Array]]:
    """``checks(X, U, nb=None) -> (finite, domain, region)``, each (N,) bool, after a step:
    the state and input finite, inside the coupling's domain, inside the subsystem's region.
    Domain and region are reported True where the state is not finite (that check names it),
    but evaluated where only the input is (a controller's NaN input from outside its region)."""
    P, cpl, sub = plant.params, plant.coupling, plant.subsystem
    region = jax.vmap(sub.in_region, in_axes=(0, 0, None if P is None else 0))

    def checks(X: JointState, U: JointInput, nb: Neighbours | None = None) -> Any:
        xok = jnp.all(jnp.isfinite(X), axis=(1, 2))
        ok = xok & jnp.all(jnp.isfinite(U), axis=1)
        dom = _sums.in_domain(cpl, X, P, nb) if cpl is not None and cpl.has_domain else ok | True
        return ok, dom | ~xok, region(X, U, P) | ~xok

    return checks
