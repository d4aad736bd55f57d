"""The r-fold integrator chain: ẋ_k = x_{k+1}, ẋ_r = u."""

from __future__ import annotations

from .._types import Array
from ..model._subsystem import PureFeedbackSystem


def _shift(*args: Array) -> Array:
    return args[-2]  # the last block; the parameters (none) come after it


def integrator_chain(relative_degree: int, block_dim: int = 1) -> PureFeedbackSystem:
    """Chain of r integrators per output; f̄_k returns x_{k+1} and h_k returns w."""
    r = relative_degree
    return PureFeedbackSystem(
        relative_degree=r,
        block_dim=block_dim,
        dynamics=(_shift,) * r,
        inverses=(_shift,) * r,
        name=f"integrator_chain(r={r}, m={block_dim})",
    )
