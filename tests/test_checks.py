"""The simulator's in-loop checks name the most specific failure: a region left within a step,
before the NaN it causes; and a start outside the region."""

from __future__ import annotations

import jax.numpy as jnp
import pytest

import flatswarm as fs

HELP = "the level h = x_1 must stay > 0 (√h in the outflow)"


def _tank() -> fs.PureFeedbackSystem:
    # ḣ = q − √h (q = x_2), q̇ = u: the outflow √h is NaN below h = 0.
    return fs.PureFeedbackSystem(
        relative_degree=2, block_dim=1,
        dynamics=(lambda h, q, p: q - jnp.sqrt(h), lambda h, q, u, p: u),
        inverses=(lambda h, w, p: w + jnp.sqrt(h), lambda h, q, w, p: w),
        name="tank", sampler=lambda key, p: (jnp.array([[1.0], [0.5]]), jnp.array([0.1])),
        region=lambda x, u, p: x[0, 0] > 0.0, region_help=HELP,
    )  # fmt: skip


def _draining(t: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    # Level 1 − t for both tanks: the reference itself goes below zero at t = 1 s.
    y = jnp.broadcast_to(1.0 - t, (2, 1))
    Z = jnp.stack([y, jnp.full((2, 1), -1.0)], axis=1)
    return Z, jnp.zeros((2, 1))


def _run(x0: jnp.ndarray) -> fs.SimulationResult:
    plant = fs.Network(_tank(), n=2)
    return fs.simulate(plant, fs.FlatnessController(plant), x0, _draining, t1=2.0, dt=0.01)


def test_region_left_within_a_step_is_named_before_the_nan() -> None:
    Z0, V0 = _draining(jnp.asarray(0.0))
    x0, _ = fs.Network(_tank(), n=2).flat_to_state(Z0, V0)
    with pytest.raises(fs.SingularityError) as err:
        _run(x0)
    text = str(err.value)
    assert "left its region" in text and HELP in text and "tank i=" in text
    t = float(text.split("at t=")[1].split(" s")[0])
    assert 0.9 <= t <= 1.05  # where h crosses zero, not at the end


def test_start_outside_the_region_is_named_as_x0() -> None:
    x0 = jnp.array([[[1.0], [0.0]], [[-0.5], [0.0]]])  # tank 1 starts below zero
    with pytest.raises(fs.SingularityError, match=r"x0: tank i=1 starts outside its region"):
        _run(x0)


def test_probe_failure_without_a_sampler_says_to_add_one() -> None:
    tank = _tank()
    bare = fs.PureFeedbackSystem(
        relative_degree=2, block_dim=1, dynamics=tank.dynamics, inverses=tank.inverses,
        name="tank",
    )  # fmt: skip
    with pytest.raises(fs.NonFiniteError, match=r"tank: .*h_1 .*non-finite.*give .*sampler="):
        fs.Network(bare, n=2)


def test_a_communication_set_not_counted_is_none_not_zero() -> None:
    # A dense coupling (delta only): the Exact controller cannot count its sets.
    def pull(X: jnp.ndarray, P: object) -> jnp.ndarray:
        ahead = jnp.concatenate([X[:1, 0], X[:-1, 0]])
        return jnp.stack([jnp.zeros_like(ahead), 0.5 * jnp.tanh(ahead - X[:, 0])], axis=1)

    def ref(t: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        y = t - jnp.arange(3.0)[:, None]
        return jnp.stack([y, jnp.ones_like(y)], axis=1), jnp.zeros_like(y)

    cart = fs.systems.integrator_chain(relative_degree=2)
    plant = fs.Network(cart, n=3, coupling=fs.Coupling(delta=pull, structure="strong"))
    x0, _ = plant.flat_to_state(*ref(jnp.asarray(0.0)))
    exact = fs.simulate(plant, fs.FlatnessController(plant), x0, ref, t1=0.5, dt=0.01)
    nominal = fs.simulate(plant, fs.FlatnessController(fs.Network(cart, n=3)), x0, ref, t1=0.5,
                          dt=0.01)  # fmt: skip
    assert exact.mean_comm_set is None and exact.max_comm_set is None
    assert exact.summary()["mean_comm_set"] is None
    assert nominal.mean_comm_set == 0.0  # counted: no coupling model, nobody to hear from
