"""Command-line interface: a thin stateful shell over the pure library.

Bad input exits with code 2 and one line on stderr naming the field; no traceback.
"""

from __future__ import annotations

import argparse
import sys

from ._errors import FlatswarmError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"flatswarm: error: {message}\n")
        raise SystemExit(2)


def _cmd_demo(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp

    from . import Network
    from .systems import downwash_coupling, planar_quadrotor

    n = args.vehicles
    net = Network(planar_quadrotor(), n=n, coupling=downwash_coupling())
    X = downwash_coupling().sampler(jax.random.PRNGKey(0), n)  # type: ignore[misc]
    Z = net.state_to_flat(X)
    X2, _ = net.flat_to_state(Z, jnp.zeros((n, 2)))
    print(f"planar quadrotors under exact downwash, N={n}: stages {net.stages}")
    print(f"round trip |Φ(Λ(X)) − X| = {float(jnp.max(jnp.abs(X2 - X))):.2e}")
    for i in range(n):
        print(f"  vehicle {i}: information set of Ψ = {net.information_set(i, 5, X)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``flatswarm`` command."""
    ap = _Parser(prog="flatswarm", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    demo = sub.add_parser("demo", help="evaluate the joint flat map on a quadrotor formation")
    demo.add_argument("--vehicles", type=int, default=4, help="number of vehicles N (default 4)")
    demo.set_defaults(run=_cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flatswarm`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except FlatswarmError as exc:
        sys.stderr.write(f"flatswarm: error: {exc}\n")
        return 2
