"""Array aliases with their shapes, so signatures document themselves.

Naming: ``N`` subsystems, ``r`` relative degree, ``m`` block size (inputs per subsystem).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeAlias

import jax

Array: TypeAlias = jax.Array
#: Joint state, shape (N, r, m): ``X[i, k-1]`` is the substate x^i_k.
JointState: TypeAlias = jax.Array
#: Joint flat state, shape (N, r, m): ``Z[i, q]`` is the q-th derivative of y^i, q = 0..r-1.
FlatState: TypeAlias = jax.Array
#: Virtual input y^(r), shape (N, m).
VirtualInput: TypeAlias = jax.Array
#: Joint input, shape (N, m).
JointInput: TypeAlias = jax.Array
#: Coupling graph, shape (N, N): ``A[j, i]`` is True iff edge (j, i), i.e. Δ^i depends on x^j.
Adjacency: TypeAlias = jax.Array

SubMap: TypeAlias = Callable[..., jax.Array]
