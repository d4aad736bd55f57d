"""Benchmark of the joint flat map (Theorem 2): compile time and evaluation time.

Targets (issue 2): compile for N = 64 planar quadrotors with a dense random lower-triangular
coupling under 10 s; N = 4 evaluation under 50 µs after compile.

Run: ``.venv/bin/python benchmarks/bench_flatmap.py``. Medians over repeats; the machine is noisy.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import flatswarm as fs
from _timing import median_seconds, timed
from flatswarm.systems import downwash_coupling, planar_quadrotor, random_coupling


def _inputs(n: int) -> tuple[jax.Array, jax.Array]:
    X = downwash_coupling().sampler(jax.random.PRNGKey(0), n, {})  # type: ignore[misc]
    return X, 0.1 * jnp.ones((n, 2))


def compile_time(n: int) -> float:
    sub = planar_quadrotor()
    cpl = random_coupling(2, n, 4, 2, "lower", density=1.0)
    net = fs.Network(sub, n=n, coupling=cpl, validate=False)
    X, V = _inputs(n)
    Z = net.pure_state_to_flat(X, None)[0]
    seconds, _ = timed(lambda: net.pure_flat_to_state.lower(Z, V).compile())  # type: ignore[attr-defined]
    return seconds


def eval_times(net: fs.Network, steps: int = 500) -> tuple[float, float]:
    """(per call from Python, amortized per evaluation inside a lax.scan), in seconds."""
    X, V = _inputs(net.n)
    Z = net.pure_state_to_flat(X, None)[0]
    f = net.pure_flat_to_state
    jax.block_until_ready(f(Z, V))
    per_call = median_seconds(lambda: jax.block_until_ready(f(Z, V)), number=200, repeat=7)

    @jax.jit
    def many(Z: jax.Array, V: jax.Array) -> jax.Array:
        def body(c: jax.Array, s: jax.Array) -> tuple[jax.Array, None]:
            _, U = f(Z + 1e-6 * s, V)
            return c + U.sum(), None

        return jax.lax.scan(body, 0.0, jnp.arange(float(steps)))[0]

    jax.block_until_ready(many(Z, V))
    total = median_seconds(lambda: jax.block_until_ready(many(Z, V)), number=1, repeat=5)
    return per_call, total / steps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for smoke tests")
    args = ap.parse_args(argv)
    sizes = (4,) if args.quick else (4, 16, 64)
    print("== compile time of flat_to_state (dense random lower-triangular, planar quadrotors)")
    for n in sizes:
        print(f"  N={n:3d}: {compile_time(n):6.2f} s   (target for N=64: < 10 s)")
    print("== evaluation after compile, N = 4")
    sub = planar_quadrotor()
    cases = {
        "dense random lower": random_coupling(2, 4, 4, 2, "lower", density=1.0),
        "downwash exact": downwash_coupling(),
        "downwash approximate": downwash_coupling(mode="approximate"),
        "uncoupled": None,
    }
    if args.quick:  # a smoke test: one coupled and one uncoupled case
        cases = {k: cases[k] for k in ("downwash exact", "uncoupled")}
    base = None
    for name, cpl in cases.items():
        net = fs.Network(sub, n=4, coupling=cpl, validate=False)
        call, amort = eval_times(net, steps=100 if args.quick else 500)
        base = base or amort
        print(
            f"  {name:22s} per call {call * 1e6:8.1f} µs   in scan {amort * 1e6:8.2f} µs"
            f"   per vehicle {amort / 4 * 1e6:7.2f} µs   ratio to first {amort / base:5.2f}"
        )
    print("  (target: < 50 µs per evaluation)")


if __name__ == "__main__":
    main()
