"""Linear feedback on the Brunovsky chain of the flat outputs: the first half of Algorithm 1."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError, ShapeError

#: Range of LQR weights within which ``control.lqr`` solves the Riccati equation reliably.
WEIGHT_RANGE = (1e-8, 1e8)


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
        lo, hi = WEIGHT_RANGE
        for name in ("q", "r"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FlatswarmError(f"LQR weight {name} must be a finite number, got {v!r}")
            if not lo <= v <= hi:
                raise FlatswarmError(
                    f"LQR weight {name} must lie in [{lo:g}, {hi:g}] (the Riccati solve is "
                    f"ill-conditioned outside), got {v!r}"
                )


def flat_lqr_gain(r: int, m: int, weights: LQRWeights | None = None) -> np.ndarray:
    """Optimal gain K = R⁻¹ Bᵀ X (m, r m) for the Brunovsky chain, X from SciPy's continuous
    Riccati solver: bit for bit what ``control.lqr`` returns without slycot (tested), without
    importing python-control, which drags matplotlib into a vehicle's process."""
    from scipy.linalg import solve_continuous_are

    w = weights or LQRWeights()
    A, B = brunovsky(r, m)
    Q, R = w.q * np.eye(r * m), w.r * np.eye(m)
    try:
        K = np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))
    except Exception as exc:  # LinAlgError or ValueError from a failed Riccati solve
        raise FlatswarmError(
            f"LQR weights q={w.q:g}, r={w.r:g} give no stabilizing gain for r={r}, m={m}: {exc}"
        ) from None
    K = np.asarray(K, dtype=np.float64)
    if not np.all(np.isfinite(K)):
        raise FlatswarmError(f"LQR weights q={w.q:g}, r={w.r:g} give a non-finite gain")
    return K


def as_gain(gain: object, r: int, m: int) -> np.ndarray | jax.Array:
    """A gain from None (the paper's weights), :class:`LQRWeights`, or a matrix (m, r m).

    A concrete matrix is checked in full: shape, finite entries, and that A − B K is Hurwitz.
    A traced one (a jax array inside ``vmap``/``jit``, e.g. a sweep over LQR weights that
    compiles once) has no values to check here, so only its shape is checked: its stability was
    checked where its values exist, on the host that computed it (:func:`flat_lqr_gain`), and it
    is returned as is so that the controller stays traceable.
    """
    if gain is None or isinstance(gain, LQRWeights):
        return flat_lqr_gain(r, m, gain)
    if isinstance(gain, jax.core.Tracer):
        if tuple(gain.shape) != (m, r * m):
            raise ShapeError(
                f"traced gain must have shape (m, r·m) = ({m}, {r * m}) per vmapped point, got "
                f"{tuple(gain.shape)} (a stack of gains is vmapped over its leading axis)"
            )
        if not jnp.issubdtype(gain.dtype, jnp.floating):
            raise FlatswarmError(f"traced gain must be a float array, got dtype {gain.dtype}")
        return jnp.asarray(gain, dtype=jnp.float64)
    K = np.asarray(gain, dtype=np.float64)
    if K.shape != (m, r * m):
        raise FlatswarmError(f"gain must have shape (m, r·m) = ({m}, {r * m}), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise FlatswarmError("gain has non-finite entries")
    A, B = brunovsky(r, m)
    if np.max(np.linalg.eigvals(A - B @ K).real) >= 0:
        raise FlatswarmError("gain does not stabilize the Brunovsky chain (A − B K has an "
                             "eigenvalue with non-negative real part)")  # fmt: skip
    return K
