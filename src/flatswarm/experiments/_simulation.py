"""The paper's test bed: planar quadrotors crossing under downwash, three controllers.

``simulate(scenario)`` runs one closed loop; ``simulate_cutoffs`` runs one compiled loop for many
approximate cut-offs at once (vmapped), for the sweep.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import _graph
from .._controller import LQRWeights, flat_input_map, flat_lqr_gain, virtual_input
from .._coupling import Coupling
from .._errors import NonFiniteError, SingularityError
from .._flatmap import build_flat_to_state, build_state_to_flat, build_vector_field
from .._simulator import rollout
from .._types import Array
from ..systems import downwash_coupling, load_quadrotor_params, planar_quadrotor
from ._scenario import Scenario

#: Smallest vertical gap [m] between consecutive vehicles before the run is declared singular.
MIN_ALTITUDE_GAP = 1e-3


def reference(sc: Scenario) -> Callable[[Array], tuple[Array, Array]]:
    """Flat reference of the paper: p_ref,1 = (−1)^i (vT/2 − v t) (1-based i), constant altitude."""
    n = sc.vehicles
    sign = jnp.asarray((-1.0) ** np.arange(1, n + 1))
    alt = jnp.asarray(sc.altitude_list())
    v, T = sc.speed, sc.duration

    def ref(t: Array) -> tuple[Array, Array]:
        x = sign * (v * T / 2 - v * t)
        p = jnp.stack([x, alt], axis=-1)
        vel = jnp.stack([-sign * v, jnp.zeros(n)], axis=-1)
        zero = jnp.zeros((n, 2))
        return jnp.stack([p, vel, zero, zero], axis=1), zero

    return ref


def _model_coupling(sc: Scenario, cutoff: Array | tuple[float, float]) -> Coupling | None:
    params = load_quadrotor_params(rho=sc.rho)
    if sc.controller == "nominal":
        return None
    mode = "exact" if sc.controller == "exact" else "approximate"
    return downwash_coupling(params, mode=mode, cutoff=cutoff, torque=sc.torque)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run. Time series are sampled after each step k = 1..K (t = kτ).

    Attributes:
        t: (K,) [s]; positions, references: (K, N, 2) [m]; inputs: (K, N, 2) (T̈ [N/s²], τ [N m]);
        thrust: (K, N) [N]; downwash: (K, N) vertical downwash force on each vehicle [N];
        comm: (K, N) size of each vehicle's communication set (others whose data it needs).
    """

    scenario: Scenario
    t: np.ndarray
    positions: np.ndarray
    references: np.ndarray
    inputs: np.ndarray
    thrust: np.ndarray
    downwash: np.ndarray
    comm: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def errors(self) -> np.ndarray:
        """‖p^i(kτ) − p^i_ref(kτ)‖, shape (K, N) [m]."""
        return np.linalg.norm(self.positions - self.references, axis=-1)

    @property
    def e_pos(self) -> float:
        """The paper's mean position error: τ/(N T) Σ_i Σ_k ‖x^i_1(kτ) − p^i_ref(kτ)‖ [m]."""
        sc = self.scenario
        return float(sc.dt / (sc.vehicles * sc.duration) * self.errors.sum())

    @property
    def e_pos_per_vehicle(self) -> np.ndarray:
        """The same mean for each vehicle alone, (N,) [m]."""
        sc = self.scenario
        return sc.dt / sc.duration * self.errors.sum(axis=0)

    @property
    def e_max(self) -> float:
        """Largest position error over vehicles and time [m]."""
        return float(self.errors.max())

    @property
    def mean_comm_set(self) -> float:
        """Mean communication-set size over vehicles and steps."""
        return float(self.comm.mean())

    def save(self, path: str | Path) -> Path:
        """Write the summary and the time series (positions, references, inputs, thrust,
        downwash, communication sets) to a JSON file."""
        out = Path(path)
        series = {
            name: getattr(self, name).tolist()
            for name in ("t", "positions", "references", "inputs", "thrust", "downwash", "comm")
        }
        out.write_text(json.dumps({**self.summary(), "series": series}))
        return out

    def plot(self, path: str | Path) -> Path:
        """Trajectories with references (left) and per-vehicle error over time (right), as PNG."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
        for i in range(self.positions.shape[1]):
            ax1.plot(self.references[:, i, 0], self.references[:, i, 1], ":", color="grey")
            ax1.plot(self.positions[:, i, 0], self.positions[:, i, 1], label=f"vehicle {i}")
            ax2.semilogy(self.t, np.maximum(self.errors[:, i], 1e-12), label=f"vehicle {i}")
        ax1.set_xlabel("x [m]")
        ax1.set_ylabel("altitude y [m]")
        ax2.set_xlabel("time t [s]")
        ax2.set_ylabel("position error [m]")
        ax1.set_title(f"{self.scenario.controller}: e_pos = {self.e_pos:.3g} m")
        ax2.legend(fontsize=7)
        fig.tight_layout()
        out = Path(path)
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return out

    def summary(self) -> dict[str, Any]:
        """Scalars for JSON output."""
        return {
            "e_pos": self.e_pos,
            "e_max": self.e_max,
            "mean_comm_set": self.mean_comm_set,
            "max_comm_set": int(self.comm.max()),
            "e_pos_per_vehicle": self.e_pos_per_vehicle.tolist(),
            "min_thrust": float(self.thrust.min()),
            "scenario": self.scenario.to_dict(),
        }


@lru_cache(maxsize=32)
def _compiled(sc: Scenario) -> Callable[[Array], dict[str, Array]]:
    """The closed loop for one scenario, as a jitted function of the cut-off (2,) only."""
    params = load_quadrotor_params(rho=sc.rho)
    sub = planar_quadrotor(params)
    plant_cpl = downwash_coupling(params, mode="exact", torque=sc.torque)
    plant = build_vector_field(sub, plant_cpl)
    K = jnp.asarray(flat_lqr_gain(4, 2, LQRWeights(sc.lqr_q, sc.lqr_r)))
    ref = reference(sc)
    n, dt = sc.vehicles, sc.dt
    # The exact flat map at the reference puts every vehicle on it, at the attitude and thrust
    # trimmed for the true downwash (NOTES.md item 7).
    Z0, V0 = ref(jnp.asarray(0.0))
    X0 = build_flat_to_state(sub, plant_cpl)(Z0, V0)[0]
    lo, lo2 = sc.observer_bandwidth * 2.0, sc.observer_bandwidth**2
    sensor = sc.measurement == "sensor"

    def run(cutoff: Array) -> dict[str, Array]:
        model = _model_coupling(sc, cutoff)
        psi = flat_input_map(sub, model)
        measure_model = build_state_to_flat(sub, model)
        v_law = jax.vmap(virtual_input, in_axes=(None, 0, 0, 0))
        graph = (lambda X: jnp.zeros((n, n), bool)) if model is None else model.graph
        assert graph is not None

        def measure(X: Array, acc: Array, obs: Array) -> Array:
            if not sensor:
                return measure_model(X, None)[0]
            return jnp.stack([X[:, 0], X[:, 1], acc, obs[:, 1]], axis=1)

        def policy(k: Array, X: Array, obs: Array) -> tuple[Array, Array, dict[str, Array]]:
            acc = plant(X, jnp.zeros((n, 2)))[:, 1]  # accelerometer: the true acceleration
            Z = measure(X, acc, obs)
            Zr, Vr = ref(k * dt)
            V = v_law(K, Z, Zr, Vr)
            U = psi(Z, V)
            innov = acc - obs[:, 0]
            obs_next = obs + dt * jnp.stack([obs[:, 1] + lo * innov, V + lo2 * innov], axis=1)
            dw = plant_cpl.delta(X)[:, 1, 1] * params.mass
            return U, obs_next, {"U": U, "graph": graph(X), "downwash": dw}

        obs0 = jnp.stack([plant(X0, jnp.zeros((n, 2)))[:, 1], jnp.zeros((n, 2))], axis=1)
        Xs, rec = rollout(plant, policy, X0, obs0, sc.steps, dt)
        ts = dt * jnp.arange(1, sc.steps + 1)
        refs = jax.vmap(lambda t: ref(t)[0][:, 0])(ts)
        assert plant_cpl.domain is not None
        return {"X": Xs, "refs": refs, "domain": jax.vmap(plant_cpl.domain)(Xs), **rec}

    return jax.jit(run)


def _check_run(
    sc: Scenario, X: np.ndarray, U: np.ndarray, domain: np.ndarray | None = None
) -> None:
    """Raise at the first step that left the model's valid region: vehicles meeting in altitude
    (downwash singular, order broken), non-finite values, or T ≤ 0.

    ``domain`` (K, N) is the plant coupling's domain flag at each recorded state; without it the
    altitude order is checked directly.
    """
    t = sc.dt * np.arange(1, X.shape[0] + 1)
    if domain is None:
        gap = X[:, :-1, 0, 1] - X[:, 1:, 0, 1]
        domain = np.concatenate([np.ones((X.shape[0], 1), bool), gap > MIN_ALTITUDE_GAP], axis=1)
    bad = ~np.isfinite(X).all(axis=(2, 3)) | ~np.isfinite(U).all(axis=2)
    first_bad = int(np.argmax(bad.any(axis=1))) if bad.any() else X.shape[0]
    left = ~domain & ~bad  # a non-finite state says nothing about the altitudes
    if left.any() and np.argwhere(left)[0][0] <= first_bad:
        k, i = np.argwhere(left)[0]
        raise SingularityError(
            f"vehicle {i} reached the altitude of vehicle {i - 1} at t={t[k]:.2f} s: "
            "downwash F_D is singular at equal altitude and the coupling order breaks"
        )
    if bad.any():
        k, i = np.argwhere(bad)[0]
        raise NonFiniteError(f"simulation diverged: vehicle {i} is non-finite at t={t[k]:.2f} s")
    T = X[:, :, 2, 0]
    if (T <= 0).any():
        k, i = np.argwhere(T <= 0)[0]
        raise SingularityError(
            f"thrust of vehicle {i} reached {T[k, i]:.3g} N <= 0 at t={t[k]:.2f} s "
            "(the flat map is singular there)"
        )


def _comm_sizes(sc: Scenario, graphs: np.ndarray) -> np.ndarray:
    """Size of S^i_{r+1} \\ {i} at every step from the model's graph, (K, N)."""
    model = _model_coupling(sc, sc.cutoff)
    if model is None:
        return np.zeros(graphs.shape[:2], dtype=np.int64)
    reads = model.read_map(4)
    out = np.empty(graphs.shape[:2], dtype=np.int64)
    for k, A in enumerate(graphs):
        S = _graph.information_sets(A, 4, reads, model.structure)[-1]
        out[k] = S.sum(axis=1) - 1
    return out


def _result(
    sc: Scenario, raw: dict[str, np.ndarray], cutoff: tuple[float, float]
) -> SimulationResult:
    X, U = raw["X"], raw["U"]
    _check_run(sc, X, U, raw["domain"])
    return SimulationResult(
        scenario=sc.with_(cutoff=cutoff),
        t=sc.dt * np.arange(1, sc.steps + 1),
        positions=X[:, :, 0],
        references=raw["refs"],
        inputs=U,
        thrust=X[:, :, 2, 0],
        downwash=raw["downwash"],
        comm=_comm_sizes(sc, raw["graph"]),
        extras={"states": X},
    )


def simulate(sc: Scenario) -> SimulationResult:
    """Run one closed loop of ``sc``. Deterministic: no randomness enters."""
    run = _compiled(sc.with_(cutoff=(1.0, 1.0)))  # cut-off is traced, so one compile serves all
    raw = jax.tree_util.tree_map(np.asarray, run(jnp.asarray(sc.cutoff)))
    return _result(sc, raw, sc.cutoff)


def simulate_cutoffs(sc: Scenario, cutoffs: list[tuple[float, float]]) -> list[SimulationResult]:
    """Run ``sc`` once per cut-off, vmapped in one compiled loop (approximate controller)."""
    run = _compiled(sc.with_(cutoff=(1.0, 1.0)))
    raw = jax.tree_util.tree_map(np.asarray, jax.vmap(run)(jnp.asarray(cutoffs, dtype=float)))
    return [
        _result(sc, {k: v[b] for k, v in raw.items()}, tuple(c))  # type: ignore[arg-type]
        for b, c in enumerate(cutoffs)
    ]
