"""python-control interop: a whole coupled network as a ``control.flatsys.FlatSystem``.

python-control plans trajectories for flat systems (``point_to_point``, ``solve_flat_optimal``)
but builds no flat map for a coupled network; flatswarm builds exactly that (Theorem 2). This
module hands flatswarm's Λ and (Φ, Ψ) to python-control, so its own planners and simulators run
on the joint network.

Layouts (N agents, relative degree r, block size m):

* **state** ``x``, length N·r·m: ``X.reshape(-1)`` of the joint state (N, r, m), agent-major,
  then order k, then component: ``x[(i·r + k−1)·m + c]`` is component c of x^i_k. Labels
  ``x{i}_{k}_{c}`` (k 1-based as in the paper).
* **input** ``u``, length N·m: ``U.reshape(-1)``, ``u[i·m + c]``; labels ``u{i}_{c}``.
* **flat outputs**, N·m of them, agent-major: output j = i·m + c is y^i_c (y^i = x^i_1), labels
  ``y{i}_{c}``. python-control needs as many flat outputs as inputs; a square flat network has.
* **zflag**: a list of N·m arrays, one per flat output, each of length r+1:
  ``zflag[j] = (y_j, ẏ_j, …, y_j^(r))``: the flat state Z[i, :, c] and the virtual input
  V[i, c] = y^(r). r+1 entries is what ``point_to_point`` needs: its basis must have at least
  2·(r+1) coefficients per output (2·(nstates + ninputs) in all) to meet both end flags.

``params`` (python-control passes a dict, ``{}`` by default) overrides the network's
per-subsystem parameters by name: ``{"mass": 1.2}`` (every agent) or ``{"mass": (N,)}``; None or
``{}`` means the network's own. Constants baked into a subsystem or coupling (gravity, the
downwash constants) cannot be overridden this way: build another network.

The maps are the network's own jitted maps (compiled once per network), or, with overrides, one
more jit that takes the parameters as an argument (new values do not recompile); python-control
calls them with numpy and gets numpy back. They are the *pure* maps, with no domain or order
check per call (a planner calls reverse thousands of times). A non-finite result raises
:class:`~flatswarm.NonFiniteError`; check a plan's states with the checked
:meth:`Network.flat_to_state` where the domain matters (e.g. the exact downwash's order).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import control
import control.flatsys as cfs
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import NonFiniteError, ShapeError
from .model._network import Network, broadcast_params

__all__ = [
    "flat_from_zflag",
    "flat_reference",
    "labels",
    "to_flatsys",
    "to_iosystem",
    "trajectory_flat",
    "zflag_from_flat",
]


def labels(net: Network) -> dict[str, list[str]]:
    """Signal names ``{"states", "inputs", "outputs"}`` in the documented flat order."""
    n, r, m = net.state_shape
    return {
        "states": [f"x{i}_{k}_{c}" for i in range(n) for k in range(1, r + 1) for c in range(m)],
        "inputs": [f"u{i}_{c}" for i in range(n) for c in range(m)],
        "outputs": [f"y{i}_{c}" for i in range(n) for c in range(m)],
    }


def zflag_from_flat(Z: Any, V: Any) -> list[np.ndarray]:
    """(Z (N, r, m), V (N, m)) -> python-control's zflag: N·m arrays (y_j, …, y_j^(r))."""
    Z, V = np.asarray(Z), np.asarray(V)
    n, r, m = Z.shape
    flag = np.concatenate([Z, V[:, None, :]], axis=1)  # (N, r+1, m)
    return list(flag.transpose(0, 2, 1).reshape(n * m, r + 1))


def flat_from_zflag(zflag: Any, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """python-control's zflag (a list of N·m arrays, or an (N·m, r+1) array) -> (Z, V).

    Trailing axes (e.g. time) are kept: an (N·m, r+1, T) array gives Z (N, r, m, T).
    """
    n, r, m = shape
    F = np.asarray(zflag, dtype=np.float64)
    if F.shape[:2] != (n * m, r + 1):
        raise ShapeError(
            f"zflag must hold N·m = {n * m} flat outputs of r+1 = {r + 1} derivatives each, "
            f"got shape {F.shape}"
        )
    F = F.reshape(n, m, r + 1, *F.shape[2:]).swapaxes(1, 2)  # (N, r+1, m, ...)
    return F[:, :r], F[:, r]


def _merge_params(net: Network, params: Any) -> Any:
    """The network's per-subsystem parameters with python-control's overrides applied."""
    if not params:
        return net.params
    base = net.params
    if not isinstance(params, dict) or not isinstance(base, dict):
        raise ShapeError(
            "params overrides must be a dict of the network's per-subsystem parameters by name "
            f"(got {type(params).__name__}; this network's parameters are {type(base).__name__})"
        )
    unknown = sorted(set(params) - set(base))
    if unknown:
        raise ShapeError(
            f"unknown parameter(s) {', '.join(map(str, unknown))}; the network takes "
            f"{', '.join(map(str, base))}"
        )
    n = net.n
    full = {
        k: jnp.broadcast_to(jnp.asarray(v, jnp.float64), jnp.shape(base[k])) if jnp.ndim(v) == 0
        else v
        for k, v in params.items()
    }  # fmt: skip
    return {**base, **broadcast_params(net.subsystem, n, full)}


def _vector(name: str, a: Any, size: int) -> np.ndarray:
    v = np.asarray(a, dtype=np.float64).reshape(-1)
    if v.size != size:
        raise ShapeError(f"{name} must have {size} entries, got {v.size}")
    return v


def _finite(what: str, a: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise NonFiniteError(
            f"{what} is non-finite (first at flat index {int(np.flatnonzero(~np.isfinite(a))[0])}"
            "); the point is likely outside the network's domain"
        )
    return a


class _Maps:
    """The network's maps, numpy in and out.

    Without overrides these are the network's own jitted maps (compiled once per network and
    shared with everything else that uses it); with overrides, one more jit of each map that
    takes the parameters as an argument, so new values never recompile.
    """

    def __init__(self, net: Network) -> None:
        self.net = net
        self.shape = net.state_shape
        self._own = {
            "f2s": net.pure_flat_to_state,
            "s2f": net.pure_state_to_flat,
            "field": net.pure_vector_field,
        }
        self._with_params: dict[str, Callable[..., Any]] = {}

    def call(self, which: str, a: Any, b: Any, params: Any) -> Any:
        if not params:
            return self._own[which](a, b)
        if not self._with_params:
            f2s, s2f, field = self.net.maps()
            self._with_params = {
                "f2s": jax.jit(lambda Z, V, P: f2s(Z, V, P, None)),
                "s2f": jax.jit(lambda X, U, P: s2f(X, U, P, None)),
                "field": jax.jit(lambda X, U, P: field(X, U, P, None)),
            }
        return self._with_params[which](a, b, _merge_params(self.net, params))

    def forward(self, x: Any, u: Any, params: Any = None) -> list[np.ndarray]:
        n, r, m = self.shape
        X = _vector("x", x, n * r * m).reshape(self.shape)
        U = _vector("u", u, n * m).reshape(n, m)
        Z, V = self.call("s2f", X, U, params)
        Z, V = np.asarray(Z), np.asarray(V)
        _finite("forward: flat flag", np.concatenate([Z.reshape(-1), V.reshape(-1)]))
        return zflag_from_flat(Z, V)

    def reverse(self, zflag: Any, params: Any = None) -> tuple[np.ndarray, np.ndarray]:
        Z, V = flat_from_zflag(zflag, self.shape)
        X, U = self.call("f2s", Z, V, params)
        x, u = np.asarray(X).reshape(-1), np.asarray(U).reshape(-1)
        _finite("reverse: state and input", np.concatenate([x, u]))
        return x, u

    def updfcn(self, t: float, x: Any, u: Any, params: Any = None) -> np.ndarray:
        n, r, m = self.shape
        X = _vector("x", x, n * r * m).reshape(self.shape)
        U = _vector("u", u, n * m).reshape(n, m)
        return np.asarray(self.call("field", X, U, params)).reshape(-1)

    def outfcn(self, t: float, x: Any, u: Any, params: Any = None) -> np.ndarray:
        n, r, m = self.shape
        return _vector("x", x, n * r * m).reshape(self.shape)[:, 0].reshape(-1)


def to_flatsys(net: Network, X_example: Any = None, *, name: str | None = None) -> cfs.FlatSystem:
    """The network as a python-control ``FlatSystem`` (layouts: see the module docstring).

    ``forward(x, u, params)`` is Λ with the input (y..y^(r) along the coupled flow), ``reverse(
    zflag, params)`` is (Φ, Ψ); the system's dynamics are the joint vector field f(X, U) and its
    outputs the flat outputs y, so the same object also simulates.

    Args:
        net: the network (its coupling and per-subsystem parameters).
        X_example: optional joint state, (N, r, m) or flat. If given, it is checked against the
            network (shape, domain, order, round trip: the checked ``state_to_flat``) and the
            maps are compiled at it now, so the first planner call does not pay compilation.
            Unused otherwise (the maps then compile on their first call).
        name: the system's name in python-control.
    """
    maps = _Maps(net)
    if X_example is not None:
        n, r, m = net.state_shape
        X = _vector("X_example", X_example, n * r * m).reshape(net.state_shape)
        Z = net.state_to_flat(jnp.asarray(X))
        zero = np.zeros((n, m))
        maps.forward(X, zero)
        maps.reverse(zflag_from_flat(Z, zero))
    lab = labels(net)
    return cfs.FlatSystem(
        maps.forward, maps.reverse, updfcn=maps.updfcn, outfcn=maps.outfcn,
        inputs=lab["inputs"], outputs=lab["outputs"], states=lab["states"], params={},
        name=name or f"flatswarm_{net.subsystem.name}_{net.n}",
    )  # fmt: skip


def to_iosystem(net: Network, *, name: str | None = None) -> control.NonlinearIOSystem:
    """The joint dynamics f(X, U) = f̄(X, U) + Δ(X) as a python-control ``NonlinearIOSystem``.

    States and inputs in the module's flat order; outputs are the flat outputs y (agent-major,
    N·m), what a formation is specified in (``input_output_response`` returns the full state
    too, with ``return_states``/``resp.states``). ``params`` overrides as in :func:`to_flatsys`.
    """
    maps = _Maps(net)
    lab = labels(net)
    return control.NonlinearIOSystem(
        maps.updfcn, maps.outfcn, inputs=lab["inputs"], outputs=lab["outputs"],
        states=lab["states"], params={}, name=name or f"flatswarm_{net.subsystem.name}_{net.n}_io",
    )  # fmt: skip


def trajectory_flat(
    traj: cfs.SystemTrajectory, t: Sequence[float] | np.ndarray, net: Network
) -> tuple[np.ndarray, np.ndarray]:
    """The flat flag of a planned trajectory at times t: Z (T, N, r, m), V (T, N, m).

    ``SystemTrajectory.eval`` builds the flag point by point in Python loops over outputs, basis
    functions and derivatives (about 40 ms a point at N = 4, where ``reverse`` itself takes
    65 µs); here every basis derivative is evaluated for all t at once (4001 points: 0.08 s),
    and a caller that needs states maps the flags in one vmapped (Φ, Ψ).
    """
    n, r, m = net.state_shape
    tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
    flag = np.zeros((n * m, r + 1, tt.size))
    basis = traj.basis
    for j in range(n * m):
        for k in range(r + 1):
            flag[j, k] = sum(
                traj.coeffs[j][b] * basis.eval_deriv(b, k, tt, var=j)
                for b in range(basis.var_ncoefs(j))
            )
    Z, V = flat_from_zflag(flag, (n, r, m))
    return np.moveaxis(Z, -1, 0), np.moveaxis(V, -1, 0)


def _power_coefficients(basis: Any, j: int) -> tuple[np.ndarray, float]:
    """Basis functions of output j as polynomials in u = t/T: (ncoefs, degree+1), low-first."""
    P = np.polynomial.polynomial
    nc = basis.var_ncoefs(j)
    T = float(basis.T)
    if isinstance(basis, cfs.BezierFamily):
        n = basis.N - 1
        rows = []
        for i in range(nc):
            ui = np.zeros(i + 1)
            ui[i] = 1.0
            rows.append(math.comb(n, i) * P.polymul(ui, P.polypow([1.0, -1.0], n - i)))
        return np.stack([np.pad(c, (0, n + 1 - c.size)) for c in rows]), T
    if isinstance(basis, cfs.PolyFamily):
        return np.eye(nc), T
    raise ShapeError(
        f"flat_reference needs a BezierFamily or PolyFamily basis (polynomials that jax can "
        f"evaluate), got {type(basis).__name__}; sample trajectory_flat instead"
    )


def flat_reference(traj: cfs.SystemTrajectory, net: Network) -> Callable[[Any], tuple[Any, Any]]:
    """A planned trajectory as a flatswarm reference: ``ref(t) -> (Z_ref (N, r, m), V_ref (N, m))``.

    Pure jax (``simulate`` traces it inside its loop), exact: the plan's polynomials and their
    derivatives up to r, in u = t/T. Outside [0, T] it holds the end flag, which is consistent
    for a rest-to-rest plan (derivatives zero at both ends).
    """
    n, r, m = net.state_shape
    polys = []
    T = 1.0
    for j in range(n * m):
        B, T = _power_coefficients(traj.basis, j)
        polys.append(np.asarray(traj.coeffs[j]) @ B)  # y_j(u), low-first
    deg = max(p.size for p in polys)
    C = np.zeros((r + 1, n * m, deg))
    for j, p in enumerate(polys):
        for k in range(r + 1):
            d = np.polynomial.polynomial.polyder(p, k) / T**k if k else p
            C[k, j, : d.size] = d
    Cj = jnp.asarray(C)

    def ref(t: Any) -> tuple[Any, Any]:
        u = jnp.clip(jnp.asarray(t, jnp.float64) / T, 0.0, 1.0)
        powers = u ** jnp.arange(deg, dtype=jnp.float64)
        flag = (Cj @ powers).reshape(r + 1, n, m).transpose(1, 0, 2)  # (N, r+1, m)
        return flag[:, :r], flag[:, r]

    return ref
