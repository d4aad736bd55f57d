"""Benchmark of the python-control interop: one forward and one reverse call through
``control.flatsys.FlatSystem`` against the jitted maps they wrap (N = 4 planar quadrotors,
exact downwash, the formation-change example's network).

Run: ``.venv/bin/python benchmarks/bench_interop.py [--quick]``. Medians of repeats, side by
side in one process, after a warm-up call each.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from _timing import median_seconds
from flatswarm import interop
from flatswarm.systems import downwash_coupling

EXAMPLE = Path(__file__).parent.parent / "examples" / "formation_change.py"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke test)")
    args = ap.parse_args()
    number, repeat = (20, 3) if args.quick else (200, 5)

    spec = importlib.util.spec_from_file_location("formation_change", EXAMPLE)
    assert spec is not None and spec.loader is not None
    fc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fc)
    net = fc.network()
    x0 = downwash_coupling().sampler(jax.random.PRNGKey(0), net.n, {})  # type: ignore[misc]
    sys_ = interop.to_flatsys(net, x0)
    rng = np.random.default_rng(6)
    X = np.asarray(x0) + 0.05 * rng.standard_normal(net.state_shape)
    U = 0.3 * rng.standard_normal((net.n, net.m))
    x, u = X.reshape(-1), U.reshape(-1)
    zflag = sys_.forward(x, u)
    Z, V = (jnp.asarray(a) for a in interop.flat_from_zflag(zflag, net.state_shape))
    Xj, Uj = jnp.asarray(X), jnp.asarray(U)
    calls = {
        "forward (FlatSystem)": lambda: sys_.forward(x, u),
        "Λ (net.pure_state_to_flat)": lambda: jax.block_until_ready(net.pure_state_to_flat(Xj, Uj)),
        "reverse (FlatSystem)": lambda: sys_.reverse(zflag),
        "(Φ, Ψ) (net.pure_flat_to_state)": lambda: jax.block_until_ready(
            net.pure_flat_to_state(Z, V)
        ),
    }
    print(f"== interop, N = {net.n}: µs per call (median of {repeat} × {number}) ==")
    for name, fn in calls.items():
        fn()
        us = 1e6 * median_seconds(fn, number=number, repeat=repeat)
        print(f"  {name:34s} {us:8.1f}")


if __name__ == "__main__":
    main()
