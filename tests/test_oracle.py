"""The generic (jet) flat map equals the closed-form planar-quadrotor map of NOTES.md.

The oracle is written by hand, vehicle by vehicle from the top; the downwash derivatives ḋ, d̈ use
nested forward-mode jvp, a different AD path from the library's Taylor mode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatswarm as fs
from conftest import rel_err, stacked_state
from flatswarm.systems import (
    downwash_coupling,
    downwash_force,
    downwash_torque,
    load_quadrotor_params,
    planar_quadrotor,
)


def oracle(Z: np.ndarray, V: np.ndarray, torque: bool) -> tuple[np.ndarray, np.ndarray]:
    p = load_quadrotor_params()
    m, inertia, g = p.mass, p.inertia, p.gravity
    N = Z.shape[0]
    pos, vel, acc, jerk, snap = Z[:, 0], Z[:, 1], Z[:, 2], Z[:, 3], V
    T = np.zeros((N, 3))  # T, Ṫ, T̈ of vehicles already done
    X = np.zeros((N, 4, 2))
    U = np.zeros((N, 2))

    def along(fn, q0, q1, q2):
        """fn(q(s)) and its first two s-derivatives at s = 0 for q(s) = q0 + s q1 + s²/2 q2."""
        path = lambda s: fn(q0 + s * q1 + 0.5 * s**2 * q2)  # noqa: E731
        d1 = lambda s: jax.jvp(path, (s,), (1.0,))[1]  # noqa: E731
        return path(0.0), d1(0.0), jax.jvp(d1, (0.0,), (1.0,))[1]

    for i in range(N):
        above = [j for j in range(N) if Z[j, 0, 1] > Z[i, 0, 1]]

        def coupling_terms(q: jnp.ndarray, i: int = i, above: list[int] = above) -> jnp.ndarray:
            # q packs [p^i, p^j..., T^j...]
            n = len(above)
            pi, pj, Tj = q[:2], q[2 : 2 + 2 * n].reshape(n, 2), q[2 + 2 * n :]
            F = jnp.sum(downwash_force(pj - pi[None], Tj, p)) if n else 0.0
            tau = jnp.sum(downwash_torque(pj - pi[None], Tj, p)) if n else 0.0
            return jnp.stack([jnp.asarray(F) / m, jnp.asarray(tau)])

        q = [np.concatenate([a[i], a[above].ravel(), T[above, o]]) for o, a in
             enumerate([pos, vel, acc])]  # fmt: skip
        c0, c1, c2 = (np.asarray(c) for c in along(coupling_terms, *map(jnp.asarray, q)))
        d, dd, ddd = (np.array([0.0, c[0]]) for c in (c0, c1, c2))
        tau_d = c0[1] if torque else 0.0

        f = acc[i] + np.array([0.0, g]) - d
        fd = jerk[i] - dd
        fdd = snap[i] - ddd
        nf = np.linalg.norm(f)
        Ti = m * nf
        th = np.arctan2(-f[0], f[1])
        Td = m * f @ fd / nf
        om = (f[0] * fd[1] - f[1] * fd[0]) / nf**2
        b3 = np.array([-np.sin(th), np.cos(th)])
        b1 = np.array([np.cos(th), np.sin(th)])
        Tdd = m * fdd @ b3 + Ti * om**2
        omd = -(m * fdd @ b1 + 2 * Td * om) / Ti
        T[i] = (Ti, Td, Tdd)
        X[i] = [pos[i], vel[i], [Ti, th], [Td, om]]
        U[i] = [Tdd, inertia * omd - tau_d]
    return X, U


@pytest.mark.parametrize("torque", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_generic_map_equals_closed_form(torque: bool) -> None:
    N = 4
    net = fs.Network(planar_quadrotor(), n=N, coupling=downwash_coupling(torque=torque))
    X0 = stacked_state(N, seed=5)
    Z = np.asarray(net.state_to_flat(X0))
    V = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (N, 2)))
    X, U = net.flat_to_state(Z, V)
    Xo, Uo = oracle(Z, V, torque)
    assert rel_err(X, Xo) < 1e-10
    assert rel_err(U, Uo) < 1e-10
    # Downwash must matter here, or the comparison proves nothing.
    _, Un = fs.Network(planar_quadrotor(), n=N).flat_to_state(Z, V)
    assert float(np.max(np.abs(np.asarray(Un) - Uo))) > 1e-3


def test_downwash_closed_forms_match_quadrature() -> None:
    """F_D and τ_D closed forms against the integrals of the appendix (NOTES.md item 3)."""
    from scipy.integrate import quad

    p = load_quadrotor_params()
    T = p.mass * p.gravity
    for dx, dy in [(0.1, 1.0), (0.3, 0.5), (-0.2, 0.8), (0.0, 2.0)]:
        k = 2 * p.C2 / dy**2
        pref = p.C3 * T * p.L**2 / dy**2
        wind = lambda l, dx=dx, k=k: np.exp(-k * (l - dx) ** 2)  # noqa: E731
        F_q = -pref * quad(wind, -p.L / 2, p.L / 2)[0]
        tau_q = -pref * quad(lambda l, w=wind: l * w(l), -p.L / 2, p.L / 2)[0]
        d = jnp.array([dx, dy])
        assert abs(float(downwash_force(d, T, p)) - F_q) < 1e-12
        assert abs(float(downwash_torque(d, T, p)) - tau_q) < 1e-12
    assert float(downwash_torque(jnp.array([0.1, 1.0]), T, p)) == pytest.approx(-3.18e-4, rel=1e-2)
    assert float(downwash_torque(jnp.array([0.3, 0.5]), T, p)) == pytest.approx(-9.05e-3, rel=1e-2)
