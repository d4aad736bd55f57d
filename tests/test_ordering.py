"""State-dependent ordering: Theorem 2 in the order of the state, and the overtake scenario."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from flatswarm import FlatswarmError, SingularityError
from flatswarm.experiments import Scenario, simulate
from flatswarm.experiments._overtake import OVERTAKE
from flatswarm.systems import downwash_coupling, planar_quadrotor, vehicle_params

ROOT = Path(__file__).parent.parent
N = 4


@pytest.fixture(scope="module")
def nets() -> tuple[fs.Network, fs.Network, np.ndarray]:
    """The same exact-downwash network with the index order and with the altitude order."""
    P = vehicle_params(n=N, mass=[1.0, 1.1, 0.9, 1.05])
    # validate=False: the library's downwash is validated elsewhere; here only the order matters.
    idx = fs.Network(
        planar_quadrotor(), n=N, coupling=downwash_coupling(), params=P, validate=False
    )
    # The altitude-ordered network holds the same vehicles renumbered out of altitude order.
    perm = np.array([2, 0, 3, 1])
    Pp = {k: np.asarray(v)[perm] for k, v in P.items()}
    alt = fs.Network(
        planar_quadrotor(), n=N, coupling=downwash_coupling(ordering="altitude"), params=Pp,
        validate=False,
    )  # fmt: skip
    return idx, alt, perm


def _state() -> jax.Array:
    X = downwash_coupling().sampler(jax.random.PRNGKey(4), N, {})  # type: ignore[misc]
    return X.at[:, 0, 0].set(0.15 * X[:, 0, 0])  # stacked closely: everyone in someone's wake


def test_flat_map_in_the_permuted_order_is_the_permuted_flat_map(nets) -> None:  # type: ignore[no-untyped-def]
    """(Φ, Ψ) of the renumbered network with the state's order equals the index-ordered
    network's, renumbered; and the index order rejects the renumbered state."""
    idx, alt, perm = nets
    X = _state()
    Z, V = idx.pure_state_to_flat(X, jnp.zeros((N, 2)))
    X1, U1 = idx.flat_to_state(Z, V)
    X2, U2 = alt.flat_to_state(Z[perm], V[perm])
    np.testing.assert_allclose(np.asarray(X2), np.asarray(X1)[perm], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(U2), np.asarray(U1)[perm], rtol=1e-12, atol=1e-12)
    Z2 = alt.state_to_flat(np.asarray(X)[perm])
    np.testing.assert_allclose(np.asarray(Z2), np.asarray(Z)[perm], rtol=1e-12, atol=1e-12)
    fixed = fs.Network(
        planar_quadrotor(), n=N, coupling=downwash_coupling(), params=alt.params, validate=False
    )
    with pytest.raises(SingularityError, match="comes after it in the index order"):
        fixed.flat_to_state(Z[perm], V[perm])


def test_one_agent_sorts_its_members_by_the_state(nets) -> None:  # type: ignore[no-untyped-def]
    """Ψ^i from an agent's own padded view equals the network's row under the state's order."""
    _, alt, perm = nets
    X = np.asarray(_state())[perm]
    ctl = fs.FlatnessController(alt)
    Z = ctl.flat_map(jnp.asarray(X))
    V = jax.random.normal(jax.random.PRNGKey(1), (N, 2))
    U = np.asarray(ctl.inputs(Z, V))
    for i in range(N):
        got = ctl.jitted_agent_input()(ctl.view(i, list(range(N))[::-1], Z, V, capacity=N + 1))
        np.testing.assert_allclose(np.asarray(got), U[i], rtol=1e-11, atol=1e-11)


def test_information_sets_follow_the_order(nets) -> None:  # type: ignore[no-untyped-def]
    """S^i_k of the renumbered network are the index network's sets, renumbered."""
    idx, alt, perm = nets
    X = np.asarray(_state())
    S1 = idx.information_sets(X)
    S2 = alt.information_sets(X[perm])
    np.testing.assert_array_equal(S2, S1[:, perm][:, :, perm])
    top = int(np.flatnonzero(perm == 0)[0])  # the highest vehicle needs nobody
    assert alt.information_set(top, 5, X[perm]) == [top]
    r = np.asarray(alt.coupling.ranks(jnp.asarray(X[perm])[:, 0]))  # type: ignore[union-attr]
    np.testing.assert_array_equal(np.argsort(r), np.argsort(-X[perm][:, 0, 1], kind="stable"))


def test_overtake_toml_is_the_shipped_scenario() -> None:
    assert Scenario.from_toml(ROOT / "examples/scenarios/overtake.toml") == OVERTAKE


def test_overtake_end_to_end(capsys: pytest.CaptureFixture[str]) -> None:
    """The shipped command: Exact with the state's order stays ≤ 1e-4 through the swap."""
    from flatswarm.cli import main

    args = ["simulate", "--scenario", str(ROOT / "examples/scenarios/overtake.toml"),
            "--controller", "exact", "--json"]  # fmt: skip
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["e_pos"] <= 1e-4
    assert out["scenario"]["ordering"] == "altitude"


@pytest.mark.slow
def test_overtake_index_order_is_rejected_and_the_cutoff_degrades() -> None:
    with pytest.raises(SingularityError, match=r"lost its acyclic order at t=\d+\.\d\d s"):
        simulate(OVERTAKE.with_(ordering="index"), record=False)
    exact = simulate(OVERTAKE, record=False)
    approx = simulate(OVERTAKE.with_(controller="approximate"), record=False)
    assert approx.e_pos > 20 * exact.e_pos


@pytest.mark.parametrize(
    ("climbs", "words"),
    [
        (((2, 1.0, 0.0, 1.0),), "vehicle must be an index in 0..1"),
        (((1, 1.0, 2.0, 1.0),), "need 0 <= t_start < t_end"),
        (((1, 1.0, 0.0, 99.0),), "need 0 <= t_start < t_end <= duration"),
        (((1, float("nan"), 0.0, 1.0),), "must be finite"),
        (((1, 1.0, 0.0),), r"must be \[vehicle, rise, t_start, t_end\]"),
    ],
)
def test_climbs_errors(climbs: tuple, words: str) -> None:
    with pytest.raises(FlatswarmError, match=words):
        Scenario(vehicles=2, climbs=climbs)


def test_ordering_field_errors() -> None:
    with pytest.raises(FlatswarmError, match="'ordering' must be one of index, altitude"):
        Scenario(ordering="random")  # type: ignore[arg-type]
    with pytest.raises(FlatswarmError, match="or ordering = 'altitude'"):
        Scenario(vehicles=2, altitudes=(1.0, 2.0))
    assert Scenario(vehicles=2, altitudes=(1.0, 2.0), ordering="altitude").vehicles == 2
