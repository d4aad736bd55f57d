"""3D quadrotors under axisymmetric downwash: the system, the force, the coupling, the crossing."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

import flatswarm as fs
from flatswarm.experiments import (
    CrossingResult,
    Scenario,
    animate3d,
    plot3d,
    reference,
    simulate,
)
from flatswarm.systems import downwash_force, load_quadrotor_params
from flatswarm.systems._downwash3d import (
    downwash3d_coupling,
    downwash3d_force,
    downwash3d_force_on_axis,
)
from flatswarm.systems._quadrotor3d import (
    Quadrotor3DParams,
    body_torque,
    load_quadrotor3d_params,
    quadrotor3d,
    vehicle3d_params,
)

P3 = load_quadrotor3d_params()


def _oracle(pts: np.ndarray) -> np.ndarray:
    """F_D at rows (δx, δy, δz, T, L_t, L_b) by a 200 × 400 polar tensor rule over the lower disk
    (Gauss–Legendre in r, the trapezoid rule, spectral for a periodic integrand, in the angle),
    written from the model: −C3 T L_t²/δz² ∬ exp(−2 C2 ‖q − δ_h‖²/δz²) dA."""
    r, w = np.polynomial.legendre.leggauss(200)
    th = np.arange(400) * 2 * np.pi / 400
    out = []
    for dx, dy, dz, T, lt, lb in pts:
        R = (r[:, None] + 1) * lb / 4
        k = 2 * P3.C2 / dz**2
        f = R * np.exp(-k * ((R * np.cos(th) - dx) ** 2 + (R * np.sin(th) - dy) ** 2))
        area = (w[:, None] * lb / 4 * f).sum() * 2 * np.pi / 400
        out.append(-P3.C3 * T * lt**2 / dz**2 * area)
    return np.array(out)


def _peak(dz: np.ndarray, T: np.ndarray, lt: np.ndarray, lb: np.ndarray) -> np.ndarray:
    """Directly below: ∬ exp(−k |q|²) over a disk of radius a is π/k (1 − exp(−k a²))."""
    k = 2 * P3.C2 / dz**2
    return -P3.C3 * T * lt**2 / dz**2 * np.pi / k * (1 - np.exp(-k * (lb / 2) ** 2))


# -- the force ------------------------------------------------------------------------------
def test_force_matches_quadrature_oracle() -> None:
    dzs = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 3.0)
    offsets = ((0.0, 0.0), (0.05, 0.02), (0.15, 0.0), (0.1, -0.2), (0.4, 0.3), (-0.8, 0.5),
               (0.0, 1.2), (1.5, 0.0), (0.2, 0.5), (0.3, 0.9))  # fmt: skip
    sizes = ((0.3, 0.3), (0.4, 0.25))
    pts = np.array([(dx, dy, dz, 9.81 if dz < 1 else 7.0, lt, lb) for dz in dzs
                    for dx, dy in offsets for lt, lb in sizes])  # fmt: skip
    got = np.asarray(
        jax.jit(jax.vmap(lambda q: downwash3d_force(q[:3], q[3], P3, L_top=q[4], L_bottom=q[5])))(
            jnp.asarray(pts)
        )
    )
    want = _oracle(pts)
    peak = _peak(pts[:, 2], pts[:, 3], pts[:, 4], pts[:, 5])
    np.testing.assert_allclose(want[pts[:, 0] ** 2 + pts[:, 1] ** 2 == 0],
                               peak[pts[:, 0] ** 2 + pts[:, 1] ** 2 == 0], rtol=1e-12)  # fmt: skip
    keep = np.abs(want) > 1e-12 * np.abs(peak)  # the far tail is below any use
    assert keep.sum() > 0.8 * len(pts)
    rel = np.abs(got - want)[keep] / np.abs(want[keep])
    assert np.max(rel) < 1e-8, np.max(rel)
    assert np.all(np.abs(got[~keep]) <= 1e-11 * np.abs(peak[~keep]))
    # the oracle itself, against scipy's adaptive rule at one point
    k = 2 * P3.C2 / 0.5**2
    ref = integrate.dblquad(
        lambda t, r: r * np.exp(-k * ((r * np.cos(t) - 0.1) ** 2 + (r * np.sin(t) + 0.2) ** 2)),
        0, 0.15, 0, 2 * np.pi, epsabs=0, epsrel=1e-12,
    )[0]  # fmt: skip
    mine = _oracle(np.array([[0.1, -0.2, 0.5, 1.0, 1.0, 0.3]]))[0] / (-P3.C3 / 0.25)
    assert abs(mine - ref) < 1e-12 * ref


def test_force_on_axis_closed_form_and_bounded() -> None:
    dz = jnp.array([0.05, 0.1, 0.5, 1.0, 4.0])  # the rule's domain: δz ≥ 0.05 m
    d = jnp.stack([jnp.zeros(5), jnp.zeros(5), dz], axis=-1)
    F = jax.jit(lambda d: downwash3d_force(d, 9.81, P3))(d)
    np.testing.assert_allclose(F, downwash3d_force_on_axis(dz, 9.81, P3), rtol=1e-9)
    limit = -P3.C3 * 9.81 * P3.L**2 * math.pi / (2 * P3.C2)
    near = float(downwash3d_force_on_axis(jnp.asarray(1e-3), 9.81, P3))
    assert abs(near / limit - 1) < 1e-12  # the 3D force stays bounded as δz → 0⁺


def test_vertical_plane_agrees_qualitatively_with_planar() -> None:
    """Same sign, peak directly below, decay with |δx| and δz; the disk over the span tends to
    πL/4 far away; near the axis the planar force diverges like 1/δz, the 3D one does not."""
    p2 = load_quadrotor_params()
    dxs = np.linspace(-2.0, 2.0, 41)
    side = [np.stack([dxs, np.full_like(dxs, dz)], -1) for dz in (0.5, 1.0, 2.0)]
    dz = np.linspace(0.3, 5.0, 41)
    below = np.stack([0 * dz, dz], -1)
    d2 = np.concatenate([*side, below])  # (δx, δz) in the plane y = 0
    d3 = np.stack([d2[:, 0], 0 * d2[:, 0], d2[:, 1]], -1)
    F3 = np.asarray(jax.jit(lambda d: downwash3d_force(d, 9.81, P3))(jnp.asarray(d3)))
    F2 = np.asarray(jax.jit(lambda d: downwash_force(d, jnp.asarray(9.81), p2))(jnp.asarray(d2)))
    assert np.all(F3 < 0) and np.all(F2 < 0)
    for b in range(3):
        f3, f2 = F3[41 * b : 41 * (b + 1)], F2[41 * b : 41 * (b + 1)]
        assert np.argmin(f3) == np.argmin(f2) == 20  # strongest directly below
        assert np.all(np.diff(np.abs(f3[20:])) < 0)  # decays with |δx|
        np.testing.assert_allclose(f3, f3[::-1], rtol=1e-12)  # even in δx
    f3, f2 = F3[123:], F2[123:]
    assert np.all(np.diff(np.abs(f3)) < 0) and np.all(np.diff(np.abs(f2)) < 0)  # decays in δz
    assert abs(f3[-1] / f2[-1] / (math.pi * P3.L / 4) - 1) < 0.01  # disk area over span length
    F2n = np.asarray(downwash_force(jnp.array([[0.0, 1e-3], [0.0, 1e-2]]), jnp.asarray(9.81), p2))
    assert F2n[0] / F2n[1] > 9.9  # planar: ∝ 1/δz
    F3n = np.asarray(downwash3d_force_on_axis(jnp.array([1e-3, 1e-2]), 9.81, P3))
    assert abs(F3n[0] / F3n[1] - 1) < 1e-12  # 3D: saturated


# -- the vehicle ----------------------------------------------------------------------------
def test_inverses_exact_and_torques_physical() -> None:
    sub = quadrotor3d()
    P = vehicle3d_params()
    J = jnp.array([P["Jx"], P["Jy"], P["Jz"]])

    def omega(x: jax.Array) -> jax.Array:
        phi, th, dphi, dth, dpsi = x[2, 1], x[2, 2], x[3, 1], x[3, 2], x[1, 3]
        return jnp.stack([dphi - jnp.sin(th) * dpsi,
                          jnp.cos(phi) * dth + jnp.sin(phi) * jnp.cos(th) * dpsi,
                          -jnp.sin(phi) * dth + jnp.cos(phi) * jnp.cos(th) * dpsi])  # fmt: skip

    def one(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        x, u = sub.sample(key)
        w = omega(x)
        wdot = jax.jvp(omega, (x,), (sub.vector_field(x, u),))[1]
        rigid = J * wdot + jnp.cross(w, J * w)  # (τ_x, τ_y, τ_z) of the rigid body
        return sub.inverse_residuals(x, u), body_torque(x, u, P) - rigid

    res, torque_err = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(7), 64))
    assert float(jnp.max(res)) < 1e-12
    assert float(jnp.max(jnp.abs(torque_err))) < 1e-12


def test_region_and_regularity_name_the_singular_set() -> None:
    """``region`` excludes T ≤ 0, |φ| ≥ π/2 and |θ| ≥ π/2, its help names them; Assumption 1
    fails exactly at T = 0 (order 2) and φ = ±π/2 (orders 2 and 4), not at θ = ±π/2."""
    sub = quadrotor3d()
    x = jnp.zeros((4, 4)).at[2].set(jnp.array([9.81, 0.1, 0.1, 0.2])).at[3].set(0.3)
    u = jnp.array([0.1, 0.02, -0.03, 0.1])
    changes = ((0, 0.0), (0, -1.0), (2, math.pi / 2), (2, -math.pi / 2), (1, math.pi / 2),
               (2, 1.4))  # fmt: skip
    xs = jnp.stack([x] + [x.at[2, k].set(v) for k, v in changes])
    ok, rc = jax.jit(jax.vmap(lambda x: (sub.in_region(x, u), sub.regularity(x, u))))(xs)
    assert np.asarray(ok).tolist() == [True, False, False, False, False, False, True]
    assert "T ≤ 0" in sub.region_help and "θ = ±π/2" in sub.region_help
    assert "φ = ±π/2" in sub.region_help
    rc = np.asarray(rc)
    assert rc[0].min() > 1e-3 and rc[3].min() > 1e-3  # regular, also at θ = π/2
    assert rc[1, 1] < 1e-12 and np.delete(rc[1], 1).min() > 1e-3  # T = 0: D_x3 f̄_2
    assert rc[5, 1] < 1e-12 and rc[5, 3] < 1e-12 and rc[5, [0, 2]].min() > 1e-3  # φ = π/2


def test_bad_parameters_name_the_field(tmp_path: Path) -> None:
    for field, v in (("Jx", -1.0), ("mass", 0.0), ("C2", float("nan")), ("L", "big")):
        with pytest.raises(fs.FlatswarmError, match=f"parameter {field} "):
            Quadrotor3DParams(**{field: v})  # type: ignore[arg-type]
    with pytest.raises(fs.FlatswarmError, match="inertia"):
        load_quadrotor3d_params(inertia=0.1)
    bad = tmp_path / "q.toml"
    bad.write_text("[vehicle]\nJz = -0.2\n")
    with pytest.raises(fs.FlatswarmError, match="parameter Jz must be positive"):
        load_quadrotor3d_params(bad)
    with pytest.raises(fs.FlatswarmError, match="per-vehicle parameter mass"):
        vehicle3d_params(n=2, mass=[1.0, -1.0])
    with pytest.raises(fs.FlatswarmError, match="mode"):
        downwash3d_coupling(mode="exactly")  # type: ignore[arg-type]
    with pytest.raises(fs.FlatswarmError, match="cutoff"):
        downwash3d_coupling(mode="approximate", cutoff=(-1.0, 2.0))
    with pytest.raises(fs.FlatswarmError, match="'column_spacing'"):
        Scenario(system="quadrotor3d", column_spacing=0.2)
    with pytest.raises(fs.FlatswarmError, match="'dt'"):
        Scenario(system="quadrotor3d", dt=0.03)
    good = tmp_path / "s.toml"
    good.write_text(
        '[scenario]\nsystem = "quadrotor3d"\nvehicles = 6\ncolumns = 3\ncutoff = [1.5, 2.0]\n'
    )
    sc = Scenario.from_toml(good)
    assert sc.system == "quadrotor3d" and sc.cutoff == (1.5, 2.0) and sc.columns == 3
    good.write_text('system = "quadrotor3d"\nvehicles = 6\nlanes = 3\n')
    with pytest.raises(fs.FlatswarmError, match=r"unknown field.*lanes"):
        Scenario.from_toml(good)


# -- the network ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exact3() -> fs.Network:
    params = vehicle3d_params(n=3, mass=[1.0, 1.2, 0.9], L=[0.3, 0.35, 0.25])
    return fs.Network(quadrotor3d(), n=3, coupling=downwash3d_coupling(), params=params)


def test_network_validates_and_round_trips(exact3: fs.Network) -> None:
    cpl = exact3.coupling
    assert cpl is not None and cpl.structure == "lower" and cpl.acts_on == (2,)
    assert dict(cpl.reads or {}) == {2: (1, 3)} and exact3.inferred == ()
    for seed in range(2):
        X = cpl.sampler(jax.random.PRNGKey(seed), 3, {})  # type: ignore[misc]
        X = X.at[:, 0, :2].multiply(0.3)  # inside one another's wake
        U = 0.3 * jax.random.normal(jax.random.PRNGKey(10 + seed), (3, 4))
        Z, V = exact3.state_input_to_flat(X, U)  # guarded: (Φ, Ψ)(Λ(X, U)) = (X, U) is checked
        X2, U2 = exact3.pure_flat_to_state(Z, V)  # and here to a tighter tolerance
        np.testing.assert_allclose(X2, X, atol=1e-11)
        np.testing.assert_allclose(U2, U, atol=1e-10)
        assert float(jnp.min(cpl.eval(X, exact3.params)[1:, 1, 2])) < -0.05  # downwash acts


def test_domain_and_order(exact3: fs.Network) -> None:
    X = downwash3d_coupling().sampler(jax.random.PRNGKey(1), 3, {})  # type: ignore[misc]
    same = X.at[1, 0, :3].set(X[0, 0, :3] + jnp.array([0.1, 0.0, 0.0]))
    with pytest.raises(fs.SingularityError, match="footprint"):
        exact3.state_to_flat(same)
    # vehicle 2 directly above vehicle 0 but after it in the index order
    swapped = X.at[2, 0, :3].set(X[0, 0, :3] + jnp.array([0.0, 0.1, 0.5]))
    with pytest.raises(fs.SingularityError, match="j=2 acts on subsystem i=0"):
        exact3.state_to_flat(swapped)
    # far aside, the same altitude order is no problem
    exact3.state_to_flat(X.at[2, 0, :3].set(X[0, 0, :3] + jnp.array([20.0, 0.0, 0.5])))


# -- the crossing ---------------------------------------------------------------------------
def test_crossing_geometry_and_figures(tmp_path: Path) -> None:
    """Layers 1 m apart at right angles; at T/2 the lanes at ±0.5 m are directly over one
    another. The figures draw from any result (here a synthetic one, no simulation)."""
    sc = Scenario(system="quadrotor3d")
    ref = jax.jit(jax.vmap(reference(sc)))
    Z, V = ref(jnp.array([2.0, 2.5, 3.0]))  # T/2 − 0.5 s, T/2, T/2 + 0.5 s
    p = np.asarray(Z[:, :, 0, :3])
    np.testing.assert_allclose(p[:, :, 2], [[2.0, 1.99, 1.0, 0.99]] * 3)
    np.testing.assert_allclose(p[0, 0, :2], p[0, 3, :2], atol=1e-12)  # 0 over 3 at T/2 − 0.5
    np.testing.assert_allclose(p[2, 1, :2], p[2, 2, :2], atol=1e-12)  # 1 over 2 at T/2 + 0.5
    np.testing.assert_allclose(p[1, :, :2], [[0, -0.5], [0, 0.5], [0.5, 0], [-0.5, 0]], atol=1e-12)
    np.testing.assert_allclose(np.asarray(Z[0, :, 0, 3]), [0, 0, math.pi / 2, math.pi / 2])
    assert float(jnp.abs(V).max()) == 0.0
    t = np.arange(1, 11) * 0.1
    y = np.asarray(ref(jnp.asarray(t))[0][:, :, 0])
    res = fs.SimulationResult(
        t=t, outputs=y + 0.01, references=y, inputs=np.zeros((10, 4, 4)), dt=0.1,
        channels={"downwash": -0.1 * np.ones((10, 4))}, tracked=(0, 1, 2),
    )  # fmt: skip
    run = CrossingResult(sc, res)
    assert abs(run.e_pos - 0.01 * math.sqrt(3)) < 1e-12 and abs(run.yaw_error_max - 0.01) < 1e-12
    summary = run.summary()
    assert summary["e_pos"] == run.e_pos and summary["system"] == "quadrotor3d"
    png = plot3d(run, tmp_path / "x.png")
    gif = animate3d(run, tmp_path / "x.gif", frames=4)
    assert png.stat().st_size > 1000 and gif.stat().st_size > 1000


@pytest.mark.slow
def test_approximate_network_validates() -> None:
    """The cut-off model passes the library's probes too (slow only for its compile time)."""
    cpl = downwash3d_coupling(mode="approximate", cutoff=(1.0, 2.5))
    net = fs.Network(quadrotor3d(), n=3, coupling=cpl)
    assert net.coupling is not None and net.coupling.structure == "strong"
    assert dict(net.coupling.reads or {}) == {2: (1,)} and net.stages[1] == "parallel"
    X = cpl.sampler(jax.random.PRNGKey(5), 3, {})  # type: ignore[misc]
    A = net.graph(X.at[:, 0, :2].set(0.0).at[2, 0, 0].set(1.5))  # 2 leaves the cylinders
    assert A[0, 1] and not A[1, 2] and not A[0, 2] and not A[1, 0]


@pytest.mark.slow
def test_crossing_short_orders_the_controllers() -> None:
    """N = 4 for 1 s (the layers meet at 0.5 s): Exact < Approximate < Nominal, Exact ≤ 1e-4."""
    sc = Scenario(system="quadrotor3d", vehicles=4, duration=1.0)
    runs = {c: simulate(sc.with_(controller=c)) for c in ("exact", "approximate", "nominal")}
    e = {c: r.e_pos for c, r in runs.items()}
    assert e["exact"] < e["approximate"] < e["nominal"], e
    assert e["exact"] <= 1e-4, e
    assert runs["exact"].yaw_error_max < 1e-9
    assert float(runs["exact"].downwash.min()) < -0.03  # the top layer's wake is felt


def test_cli_system_quadrotor3d(capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --system quadrotor3d`` gives the planar run's JSON fields (and its own two);
    options without a 3D meaning exit 2 with one line."""
    import json

    from flatswarm.cli import main

    assert main(["simulate", "--system", "quadrotor3d", "--vehicles", "2", "--columns", "1",
                 "--duration", "0.5", "--json"]) == 0  # fmt: skip
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["simulate", "--vehicles", "2", "--duration", "0.5", "--json"]) == 0
    planar = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(planar) - {"min_thrust", "min_downwash", "neighbours"} <= set(got)
    assert got["system"] == "quadrotor3d" and got["e_pos"] < 1e-4
    for bad in (["--torque"], ["--measurement", "sensor"], ["--capacity", "8"]):
        assert main(["simulate", "--system", "quadrotor3d", *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "not available with system 'quadrotor3d'" in err
