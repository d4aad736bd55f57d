"""Your own coupled network, end to end, through the public API only.

A platoon of point-mass vehicles with quadratic drag (r = 2, m = 2, masses differ). Each vehicle
rides in the wake of those ahead of it: the wake carries it along with the leader's velocity,
so the coupling enters the *position* equation and reads the velocity of vehicles ahead
(x^j_2 in Δ^i_1, lower-triangular, Def. 1). Three controllers track a weaving reference:

* Exact: the controller models the wake as it is;
* Approximate: only vehicles within a cut-off radius, with the cruise velocity in place of the
  leader's true one (strongly lower-triangular, Def. 2: reads positions only);
* Nominal: no wake at all.

``setup(model=...)`` is the run as a factory: what ``flatswarm simulate --setup
examples/your_own_network.py:setup --set model=approximate`` runs, and what ``flatswarm fly`` flies
with one process per vehicle (each process calls the factory itself).

Run: ``.venv/bin/python examples/your_own_network.py [OUT_DIR]``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import flatswarm as fs

N = 5
DRAG = 0.3  # quadratic drag coefficient [1/m]
WAKE = 0.4  # wake strength [-]
CRUISE = jnp.array([1.0, 0.0])  # cruise velocity [m/s]


# -- the subsystem: f̄_k and its inverses h_k (Assumption 2), with per-vehicle mass ---------
# Every map takes the vehicle's parameters last, p (here {"mass": ...}).
def f1(pos: jax.Array, v: jax.Array, p: dict) -> jax.Array:
    return v


def f2(pos: jax.Array, v: jax.Array, u: jax.Array, p: dict) -> jax.Array:
    return u / p["mass"] - DRAG * v * jnp.linalg.norm(v)


def h1(pos: jax.Array, w: jax.Array, p: dict) -> jax.Array:
    return w  # v = ẏ − Δ_1: flatswarm subtracts the coupling before calling h_1


def h2(pos: jax.Array, v: jax.Array, w: jax.Array, p: dict) -> jax.Array:
    return p["mass"] * (w + DRAG * v * jnp.linalg.norm(v))


vehicle = fs.PureFeedbackSystem(
    relative_degree=2, block_dim=2, dynamics=(f1, f2), inverses=(h1, h2),
    name="drag point mass", params={"mass": 1.0},
)  # fmt: skip


# -- the coupling, in pairwise form: the effect of vehicle j on vehicle i --------------------
def wake_profile(d: jax.Array) -> jax.Array:
    """Strongest 1 m behind the vehicle ahead; d = p^j − p^i."""
    return jnp.exp(-((d[0] - 1.0) ** 2 + d[1] ** 2) / 0.5)


def exact_pair(xj: jax.Array, xi: jax.Array, pj: dict, pi: dict) -> jax.Array:
    d = xj[0] - xi[0]
    ahead = d[0] > 0.0  # j leads i; vehicle 0 leads the platoon, so the index order is acyclic
    drift = jnp.where(ahead, WAKE * wake_profile(d), 0.0) * xj[1]  # reads j's velocity x^j_2
    return jnp.stack([drift, jnp.zeros(2)])  # Δ^i_1 (positions), Δ^i_2 = 0


RADIUS = 1.3  # cut-off of the approximate model [m]


def approx_pair(xj: jax.Array, xi: jax.Array, pj: dict, pi: dict) -> jax.Array:
    d = xj[0] - xi[0]
    near = (d[0] > 0.0) & (jnp.linalg.norm(jnp.where(d[0] > 0.0, d, 1.0)) < RADIUS)
    drift = jnp.where(near, WAKE * wake_profile(d), 0.0) * CRUISE  # positions only
    return jnp.stack([drift, jnp.zeros(2)])


def leaders_first(key: jax.Array, n: int, P: dict) -> jax.Array:
    """Probe states for the structure check: a platoon along x, leader first."""
    X = 0.3 * jax.random.normal(key, (n, 2, 2))
    return X.at[:, 0, 0].set(-1.0 * jnp.arange(n) + 0.1 * jax.random.uniform(key, (n,)))


exact = fs.Coupling(pair=exact_pair, structure="lower", sampler=leaders_first, name="wake")
approximate = fs.Coupling(pair=approx_pair, structure="strong", sampler=leaders_first,
                          name="wake (cut-off)")  # fmt: skip

masses = {"mass": jnp.array([1.0, 1.2, 0.9, 1.1, 1.0])}


def reference(t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Cruise along x in a column 1 m apart, each vehicle weaving sideways with its own phase."""
    i = jnp.arange(N)
    w, a, ph = 1.5, 0.3, 0.7 * i
    p = jnp.stack([CRUISE[0] * t - 1.0 * i, a * jnp.sin(w * t + ph)], axis=-1)
    v = jnp.stack([jnp.full(N, CRUISE[0]), a * w * jnp.cos(w * t + ph)], axis=-1)
    acc = jnp.stack([jnp.zeros(N), -a * w**2 * jnp.sin(w * t + ph)], axis=-1)
    return jnp.stack([p, v], axis=1), acc  # Z = (y, ẏ), V = ÿ


MODELS = ("exact", "approximate", "nominal")


def setup(model: str = "exact", t1: float = 6.0, dt: float = 0.01) -> fs.Setup:
    """The platoon under the true wake, tracked by the controller with coupling ``model``."""
    if model not in MODELS:
        raise fs.FlatswarmError(f"setup field 'model': expected one of {MODELS}, got {model!r}")
    plant = fs.Network(vehicle, n=N, coupling=exact, params=masses)
    coupling = {"exact": exact, "approximate": approximate, "nominal": None}[model]
    ctl_model = plant if model == "exact" else fs.Network(vehicle, n=N, coupling=coupling,
                                                          params=masses)  # fmt: skip
    Z0, V0 = reference(jnp.asarray(0.0))
    x0, _ = plant.flat_to_state(Z0, V0)  # start on the reference, in the true wake
    return fs.Setup(plant, fs.FlatnessController(ctl_model), x0, reference, t1=t1, dt=dt,
                    name=f"platoon, {model}")  # fmt: skip


def main(out_dir: str | None = None) -> dict[str, float]:
    out = Path(out_dir or tempfile.mkdtemp(prefix="flatswarm_"))
    errors = {}
    for name in MODELS:
        run = setup(name)
        res = fs.simulate(run)
        errors[name] = res.e_pos
        print(f"{name:11s} e_pos = {res.e_pos:.2e} m, mean communication set "
              f"{res.mean_comm_set:.2f}")  # fmt: skip
        if name == "exact":
            sets = [run.plant.information_set(i, 3, run.x0) for i in range(N)]
            print(f"  information sets of Ψ at the start: {sets}")
    path = res.plot(out / "nominal.png", title=f"nominal: e_pos = {res.e_pos:.2g} m")
    print(f"plot of the nominal run: {path}")
    assert np.isfinite(list(errors.values())).all()
    return errors


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
