"""Algorithm 1: linear feedback on the Brunovsky chain, then the flat map Ψ.

The per-agent pieces are pure functions of one agent's data (``virtual_input``), vmapped by the
simulator and callable alone by a vehicle's own process. Ψ is evaluated for the whole network at
once by the composed map; by Corollaries 1–2 its row i equals what vehicle i computes from its
information set alone (``local_input`` does exactly that, and the tests compare the two).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import control
import jax
import jax.numpy as jnp
import numpy as np

from ._coupling import Coupling
from ._errors import FlatswarmError
from ._flatmap import build_flat_to_state
from ._subsystem import PureFeedbackSystem
from ._types import Array, FlatState, VirtualInput


def brunovsky(r: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of r integrators per output, ordered as ``Z.reshape(r*m)``: (rm, rm), (rm, m)."""
    shift = np.eye(r, k=1)
    last = np.zeros((r, 1))
    last[-1, 0] = 1.0
    return np.kron(shift, np.eye(m)), np.kron(last, np.eye(m))


@dataclass(frozen=True)
class LQRWeights:
    """Flat-space LQR costs: Q = q·I_{rm}, R = r·I_m (paper: q = 100, r = 1)."""

    q: float = 100.0
    r: float = 1.0

    def __post_init__(self) -> None:
        for name in ("q", "r"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise FlatswarmError(f"LQR weight {name} must be positive and finite, got {v}")


def flat_lqr_gain(r: int, m: int, weights: LQRWeights | None = None) -> np.ndarray:
    """Optimal gain K (m, r m) for the Brunovsky chain, from ``control.lqr``."""
    w = weights or LQRWeights()
    A, B = brunovsky(r, m)
    K, _, _ = control.lqr(A, B, w.q * np.eye(r * m), w.r * np.eye(m))
    return np.asarray(K, dtype=np.float64)


def virtual_input(K: Array, z: Array, z_ref: Array, v_ref: Array) -> Array:
    """One agent's v = v_ref − K (z − z_ref). z, z_ref: (r, m); v_ref: (m,); K: (m, r m)."""
    return v_ref - K @ (z - z_ref).reshape(-1)


def flat_input_map(
    sub: PureFeedbackSystem, model: Coupling | None
) -> Callable[[FlatState, VirtualInput], Array]:
    """Ψ of the controller's coupling model: (Z, V) -> U, shape (N, m)."""
    f2s = build_flat_to_state(sub, model)

    def psi(Z: FlatState, V: VirtualInput) -> Array:
        return f2s(Z, V)[1]

    return psi


def local_input(
    sub: PureFeedbackSystem,
    model: Coupling | None,
    i: int,
    members: list[int],
    Z: FlatState,
    V: VirtualInput,
) -> Array:
    """u^i computed by vehicle i from the data of ``members`` (its information set) only.

    The sub-network keeps the global index order, so the coupling's acyclic order is preserved.
    """
    if i not in members:
        raise FlatswarmError(f"vehicle {i} must belong to its own information set {members}")
    idx = np.asarray(sorted(members))
    psi = flat_input_map(sub, model)
    U = jax.jit(psi)(jnp.asarray(Z)[idx], jnp.asarray(V)[idx])
    return U[int(np.flatnonzero(idx == i)[0])]
