"""The checks behind a network's checked maps: inputs inside the coupling's domain and order,
Assumption 1 at the recovered point, finite results, and the round-trip guard (Φ∘Λ = id) that
names the subsystem and order whose inverse or declared structure is wrong. Host-side."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._errors import NonFiniteError, SingularityError, StructureError
from .._types import Array
from . import _structure
from ._subsystem import SINGULAR_RCOND

if TYPE_CHECKING:
    from ._network import Network

#: Relative tolerance of the residual guard (Λ∘Φ = id, Φ∘Λ = id) in the checked maps.
GUARD_RTOL = 1e-6


def guard_states(net: Network, back: np.ndarray, want: np.ndarray, what: str, of: str) -> None:
    """x_{k+1} coming back wrong blames h_k (order k), or Δ_k's structure."""
    err = np.abs(back - want) / np.maximum(1.0, np.abs(want).max(axis=(1, 2), keepdims=True))
    bad = ~(err <= GUARD_RTOL)
    if bad.any():
        i, s = (int(v) for v in np.argwhere(bad.any(axis=2))[0])
        k = max(s, 1)
        raise_guard(net, i, k, f"{what} differs from {of} in x_{s + 1} by {err[i, s].max():.3g}")


def guard_flat(net: Network, back: np.ndarray, want: np.ndarray) -> None:
    """y^(q) coming back wrong blames h_q (order k = q), or Δ_q's structure."""
    err = np.abs(back - want) / np.maximum(1.0, np.abs(want).max(axis=(1, 2), keepdims=True))
    bad = ~(err <= GUARD_RTOL)
    if bad.any():
        i, q = (int(v) for v in np.argwhere(bad.any(axis=2))[0])
        name = "V = y^(r)" if q == net.r else f"y^({q})"
        raise_guard(
            net, i, max(q, 1), f"Λ(Φ(Z, V)) differs from (Z, V) in {name} by {err[i, q].max():.3g}"
        )


def raise_guard(net: Network, i: int, k: int, detail: str) -> None:
    cpl = net.coupling
    structure = (
        f"; or, if h_{k} is right here, {cpl.name} depends on more than its structure says ("
        f"structure="
        f"'{cpl.structure}', acts_on={cpl.acts_on}, reads={dict(cpl.reads or {})}"
        f"{', inferred from probes' if net.inferred else ''})"
        if cpl is not None
        else ""
    )
    hint = "give the subsystem a sampler= for that region" if net.subsystem.sampler is None else ""
    raise StructureError(
        f"residual check failed at subsystem i={i}, order k={k}: {detail}; h_{k} of "
        f"'{net.subsystem.name}' is not the inverse of f̄_{k} at this point (it may be one "
        f"only on part of the state space{': ' + hint if hint else ''}){structure}. "
        "Network(guard=False) skips this check"
    )


def check_regular(net: Network, X: Array, U: Array, *, rcond: float = SINGULAR_RCOND) -> None:
    rc = np.asarray(net._maps["regularity"](X, U))
    bad = np.isfinite(rc) & (rc < rcond)  # non-finite entries: reported by _check_finite
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0])
        raise SingularityError(
            f"singular point: subsystem i={i}, order k={k + 1}: the Jacobian of f̄_{k + 1} "
            f"with respect to {'u' if k + 1 == net.r else f'x_{k + 2}'} is singular "
            f"(reciprocal condition {rc[i, k]:.3g}); Assumption 1 fails there"
        )


def check_domain(net: Network, X: Array, *, order: bool = True) -> None:
    cpl = net.coupling
    if cpl is None:
        return
    if cpl.has_domain:
        ok = np.asarray(net._maps["domain"](X), dtype=bool)
        bad = np.flatnonzero(~ok)
        if bad.size:
            raise SingularityError(
                f"subsystem i={int(bad[0])} is outside the domain of {cpl.name}: "
                f"{cpl.domain_help or 'domain(X, P) is False there'}"
            )
    if order and cpl.structure == "lower" and cpl.is_pairwise:
        ok = np.asarray(net._maps["order"](X), dtype=bool)
        if not ok.all():
            brk = _structure.first_order_break(cpl, X, net.params)
            j, i = brk if brk is not None else (-1, int(np.flatnonzero(~ok)[0]))
            which = "its order (the coupling's order key)" if cpl.order else "the index order"
            raise SingularityError(
                f"{cpl.name}: subsystem j={j} acts on subsystem i={i} but comes after it in "
                f"{which}; the lower-triangular flat map needs every interacting pair in "
                "order (renumber the subsystems, e.g. by altitude, or give the coupling an "
                "order key)"
            )


def check_finite(net: Network, what: str, A: Array, *, order_offset: int = 0) -> None:
    a = np.asarray(A)
    bad = ~np.isfinite(a)
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0][:2])
        raise NonFiniteError(
            f"{what} is non-finite at subsystem i={i}, order k={k + 1 + order_offset}"
        )
