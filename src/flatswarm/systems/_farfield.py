"""The planar downwash's far field: a particle-mesh sum of what the near field's reach drops.

F_D(δ, T) depends on the separation δ = p^top − p^bottom only and is linear in the upper
vehicle's thrust, so the all-pairs sum splits, as in particle-particle particle-mesh (P3M), into

    F_D(δ, T) = F_D(δ, T)·w(δ)  +  F_D(δ, T)·(1 − w(δ)),

w the truncated plant's taper (1 near, 0 beyond the reach (R_x, R_y)). The near part is summed
exactly on the neighbour lists (``downwash_coupling(reach=..., taper=...)``); the far part, zero
wherever F_D is singular (δy → 0, which w covers), is a convolution: the thrusts are spread on a
grid, convolved by FFT with the far kernel sampled on a zero-padded grid (no periodic wrap) and
interpolated back, at O(N + M log M) for M cells.

The truncated plant's own taper (0.5 m) is too sharp for a mesh coarser than about 0.1 m, so the
far field's near part keeps the reach but tapers over ``FAR_TAPER`` = (1.5, 2.0) m: then the far
kernel is smooth at 0.25 m cells, and cubic interpolation reaches 5e-4 of the largest force at
N = 4096 (docs/swarm_scale.md, "The far field"). The far field carries the force only: the drag
torque (``torque=True``) decays faster and stays on the lists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ._downwash import force_formula, reach_pair, taper_step
from ._quadrotor import QuadrotorParams

#: Taper widths (W_x, W_y) [m] of the near part under a far field (see module).
FAR_TAPER = (1.5, 2.0)
#: Widest spacing [m] that ``coarsen`` widens a cell to: 1.3e-2 of the largest force at N = 4096
#: at 1 m, and a cell near the taper's width would no longer resolve the far kernel's rise.
COARSEST = 1.0

_SCATTER = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(1, 2), inserted_window_dims=(), scatter_dims_to_operand_dims=(0, 1)
)
_GATHER = jax.lax.GatherDimensionNumbers(
    offset_dims=(1, 2), collapsed_slice_dims=(), start_index_map=(0, 1)
)
_IN_BOUNDS = jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS


@dataclass(frozen=True)
class FarFieldOptions:
    """How the far field's mesh is laid out.

    Attributes:
        cell: (h_x, h_y) [m], the mesh spacing; the error grows about like h³ here (5.5e-4 of
            the largest force at N = 4096 at 0.25 m, 5.4e-3 at 0.5 m).
        order: points per axis of the spreading and interpolation stencil: 2 (cloud-in-cell,
            bilinear) or 4 (cubic Lagrange, the default: 5x more accurate at 0.25 m).
        hold: evaluate the far field once per step, at its start, and hold it over the RK4
            stages (default; 4x cheaper, and it moves by about v·τ over a kernel that varies
            on metres), or at every stage.
        every: evaluate it at the start of every ``every``-th step only (default: 10 under
            ``hold``, 0.1 s at the 0.01 s step; else 1), extrapolated linearly from its last
            two evaluations in between: a multiple-time-step scheme, as molecular dynamics uses
            for its slow forces. The far field moves with the formation's shape, which changes
            over tenths of a second (N = 256: e_pos −0.008 % against every step). Needs
            ``hold``. :func:`~flatswarm.experiments.simulate` and the runtime's world (``fly``)
            both honour it.
        margin: room [m] on each side of the run's extent along the reference, for the
            vehicles' deviation from it; a vehicle beyond the mesh gets a NaN far field, which the
            simulator reports as non-finite.
        max_cells: most cells of the mesh (before zero-padding), a memory and time guard.
        coarsen: where the mesh at ``cell`` would exceed ``max_cells``, widen both spacings
            by the least common factor that fits, up to ``COARSEST`` (default; the plant
            records the cell it used, ``FarField.options.cell``), or raise.
    """

    cell: tuple[float, float] = (0.25, 0.25)
    order: int = 4
    hold: bool = True
    every: int | None = None
    margin: float = 4.0
    max_cells: int = 2**23
    coarsen: bool = True

    def __post_init__(self) -> None:
        try:
            hx, hy = (float(v) for v in self.cell)
        except (TypeError, ValueError):
            raise FlatswarmError(
                f"far field option 'cell' must be two numbers (h_x, h_y) [m], got {self.cell!r}"
            ) from None
        if not all(math.isfinite(h) and 0.01 <= h <= 10.0 for h in (hx, hy)):
            raise FlatswarmError(
                f"far field option 'cell' must be two numbers in [0.01, 10] m, got {self.cell!r}"
            )
        object.__setattr__(self, "cell", (hx, hy))
        if isinstance(self.order, bool) or self.order not in (2, 4):
            raise FlatswarmError(f"far field option 'order' must be 2 or 4, got {self.order!r}")
        if not isinstance(self.hold, bool):
            raise FlatswarmError(
                f"far field option 'hold' must be true or false, got {self.hold!r}"
            )
        e = self.every
        if e is None:  # the default: 10 steps under hold, else every stage of every step
            e = 10 if self.hold else 1
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or not 1 <= e <= 10**6:
            raise FlatswarmError(
                f"far field option 'every' must be an integer in [1, 10^6], got {e!r}"
            )
        if e > 1 and not self.hold:
            raise FlatswarmError(
                f"far field option 'every' = {e} holds the field over steps, but 'hold' = false "
                "evaluates it at every RK4 stage: give one of them"
            )
        object.__setattr__(self, "every", int(e))
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0 <= m <= 1e4:
            raise FlatswarmError(f"far field option 'margin' must be in [0, 1e4] m, got {m!r}")
        c = self.max_cells
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 16:
            raise FlatswarmError(
                f"far field option 'max_cells' must be an integer >= 16, got {c!r}"
            )
        if not isinstance(self.coarsen, bool):
            raise FlatswarmError(
                f"far field option 'coarsen' must be true or false, got {self.coarsen!r}"
            )


def far_kernel(d: Array, p: QuadrotorParams, reach: tuple[float, float], taper: Any) -> Array:
    """F_D(δ, 1)·(1 − w(δ)) [N per N of thrust], δ = d (..., 2): the far part of one pair, zero
    below the upper vehicle (δy ≤ 0) and inside the near part."""
    rx, ry = reach
    wx, wy = taper
    dx, dy = d[..., 0], d[..., 1]
    on = dy > 0
    safe = jnp.where(on, dy, 1.0)  # no inf in the discarded branch
    w = taper_step((jnp.abs(dx) - (rx - wx)) / wx) * taper_step((safe - (ry - wy)) / wy)
    return jnp.where(on, force_formula(dx, safe, 1.0, p.L, p.L, p.C2, p.C3) * (1.0 - w), 0.0)


def _smooth(n: int) -> int:
    """The least 2^a·3^b·5^c ≥ n: FFT sizes that pocketfft and cuFFT do fast."""
    best = 1 << max(0, (n - 1).bit_length())
    for a in (1, 3, 9, 27, 81, 243):
        for b in (1, 5, 25, 125, 625):
            k = a * b
            while k < n:
                k *= 2
            best = min(best, k)
    return best


def _stencil(f: Array, order: int) -> list[tuple[int, Array]]:
    """(offset, weight) of the stencil at fraction f ∈ [0, 1) of a cell: linear or cubic
    Lagrange (exact for polynomials of degree order − 1)."""
    if order == 2:
        return [(0, 1.0 - f), (1, f)]
    return [
        (-1, -f * (f - 1.0) * (f - 2.0) / 6.0),
        (0, (f + 1.0) * (f - 1.0) * (f - 2.0) / 2.0),
        (1, -(f + 1.0) * f * (f - 2.0) / 2.0),
        (2, (f + 1.0) * f * (f - 1.0) / 6.0),
    ]


@dataclass(frozen=True, eq=False)
class FarField:
    """The far field on a mesh of fixed cell and shape; its origin follows the formation's lower
    corner at each evaluation. Build it with :func:`far_field`; call it inside jit.

    Attributes:
        params: the downwash constants; L is the receiver's size (per-vehicle L scales the
            source by (L_j/L)², exact for the wind; the receiver's span is taken as L).
        reach, taper: the near part's reach and taper widths [m].
        options: the mesh's :class:`FarFieldOptions`.
        shape: (M_x, M_y) cells; padded: the FFT's zero-padded shape (≥ 2M − 1 each).
        kernel_hat: rfft2 of the far kernel on the padded grid, transposed: (S_y/2 + 1, S_x).
    """

    params: QuadrotorParams
    reach: tuple[float, float]
    taper: tuple[float, float]
    options: FarFieldOptions
    shape: tuple[int, int]
    padded: tuple[int, int]
    kernel_hat: Array

    def force(self, pos: Array, thrust: Array, L: Array | None = None) -> Array:
        """(N,) far-field force [N] on each vehicle at positions (N, 2), thrusts (N,) and sizes
        (N,) (default: ``params.L``); NaN for a vehicle outside the mesh."""
        (hx, hy), (Mx, My), order = self.options.cell, self.shape, self.options.order
        h = jnp.asarray([hx, hy])
        w = thrust if L is None else thrust * (L / self.params.L) ** 2
        lo = order // 2 - 1  # cells the stencil reaches below its own
        # A non-finite vehicle must not move the mesh of the others (the simulator names it).
        finite = jnp.all(jnp.isfinite(pos), axis=1, keepdims=True)
        origin = jnp.min(jnp.where(finite, pos, jnp.inf), axis=0) - (lo + 0.5) * h
        u = (pos - origin[None]) / h[None]
        top = jnp.asarray([[Mx, My]])
        # Tested on u before the cast to int32, which a vehicle 2³¹ cells away would wrap.
        inside = jnp.all((u >= lo) & (u < top - (order - lo - 1)), axis=1)
        inside = inside & finite[:, 0] & jnp.isfinite(w)
        c = jnp.where(inside[:, None], jnp.floor(u), lo).astype(jnp.int32)
        f = u - jnp.floor(u)
        sx = jnp.stack([wt for _, wt in _stencil(f[:, 0], order)], axis=1)  # (N, order)
        sy = jnp.stack([wt for _, wt in _stencil(f[:, 1], order)], axis=1)
        wts = sx[:, :, None] * sy[:, None, :]  # (N, order, order)
        src = jnp.where(inside[:, None, None], wts * w[:, None, None], 0.0)
        # One window of order x order cells per vehicle, at its stencil's corner (in bounds:
        # ``inside``, or the corner 0 with zero weight). At 10⁶ vehicles the spreading and the
        # reading back take 0.24 s in windows against 0.69 s as order² point updates each.
        start = c - lo
        rho = jax.lax.scatter_add(
            jnp.zeros((Mx, My), src.dtype), start, src, _SCATTER, mode=_IN_BOUNDS
        )
        grid = self._convolve(rho)
        patch = jax.lax.gather(grid, start, _GATHER, (order, order), mode=_IN_BOUNDS)
        out = jnp.sum(wts * patch, axis=(1, 2))
        return jnp.where(inside, out, jnp.nan)

    def _convolve(self, rho: Array) -> Array:
        """Σ_c' G(c' − c)·ρ[c'] on the mesh, by FFT over the padded grid. The rows beyond M_x
        are zero going in and discarded coming out, so the transform along y runs on M_x rows
        only, both ways: it halves (M_x ≈ S_x/2), which saves about a quarter of a full rfft2
        and irfft2."""
        (Mx, My), (Sx, Sy) = self.shape, self.padded
        # Along x in the transposed layout, where the kernel is stored: embedded as a constant
        # in the other layout, XLA folds its transpose at compile time (5 s at 10^5 vehicles).
        # The barrier keeps XLA from folding anything else into the constant.
        At = jnp.fft.fft(jnp.fft.rfft(rho, n=Sy, axis=1).T, n=Sx, axis=1)
        Bt = jnp.fft.ifft(At * jax.lax.optimization_barrier(self.kernel_hat), axis=1)[:, :Mx]
        return jnp.fft.irfft(Bt.T, n=Sy, axis=1)[:, :My]

    #: The (order, axis) entries of Δ it writes: the vertical velocity's (order 2).
    ENTRIES = ((1, 1),)

    def meta(self) -> dict[str, Any]:
        """What a run's summary says of it: ``{"far_field": {"cell_m", "mesh"}}``, the mesh
        used (``coarsen`` may have widened the cell)."""
        return {"far_field": {"cell_m": list(self.options.cell), "mesh": list(self.shape)}}

    def __call__(self, X: Array, P: Any, alive: Array | None = None) -> Array:
        """The far field's part of Δ(X), (N, r, m): F/m on the vertical velocity (order 2)."""
        T = X[:, 2, 0] if alive is None else jnp.where(alive, X[:, 2, 0], 0.0)
        F = self.force(X[:, 0], T, P["L"])
        ((k, j),) = self.ENTRIES
        return jnp.zeros_like(X).at[:, k, j].set(F / P["mass"])


def _cells(extent: tuple[float, float], cell: tuple[float, float], options: Any) -> tuple[int, int]:
    return tuple(  # type: ignore[return-value]
        math.ceil((e + 2.0 * options.margin) / h) + options.order + 1
        for e, h in zip(extent, cell, strict=True)
    )


def grid_shape(extent: tuple[float, float], options: FarFieldOptions) -> tuple[int, int]:
    """(M_x, M_y): cells covering a formation of ``extent`` [m] plus the margin on each side
    and the stencil at ``options.cell``, or a :class:`FlatswarmError` beyond ``max_cells``."""
    Mx, My = _cells(extent, options.cell, options)
    if Mx * My > options.max_cells:
        hint = (
            f" even widened to {COARSEST:g} m (coarsen): give a larger 'max_cells', or "
            'plant_reach "truncated" for the near field alone'
            if options.coarsen
            else ": give a coarser 'cell' or a larger 'max_cells'"
        )
        raise FlatswarmError(
            f"far field mesh of {Mx} x {My} cells (extent {extent[0]:.4g} x {extent[1]:.4g} m at "
            f"cell {options.cell}) exceeds max_cells = {options.max_cells}{hint}"
        )
    return Mx, My


def fit_cell(extent: tuple[float, float], options: FarFieldOptions) -> FarFieldOptions:
    """``options`` with its cell widened, both spacings by one factor (to 1 %), until the mesh
    for ``extent`` fits ``max_cells``; unchanged where it fits, where ``coarsen`` is false, or
    where no cell up to ``COARSEST`` fits (then :func:`grid_shape` raises). The error grows
    about like h³ to 0.5 m and more slowly beyond (docs/swarm_scale.md, "The far field"), so a
    wide formation pays in accuracy, not memory, within that bound."""
    Mx, My = _cells(extent, options.cell, options)
    if Mx * My <= options.max_cells or not options.coarsen:
        return options
    s = math.sqrt(Mx * My / options.max_cells)
    while True:
        cell = (
            math.ceil(options.cell[0] * s * 1e6) / 1e6,
            math.ceil(options.cell[1] * s * 1e6) / 1e6,
        )
        if max(cell) > max(COARSEST, *options.cell):
            return options  # nothing fits within the coarsest cell: grid_shape names the limit
        Mx, My = _cells(extent, cell, options)
        if Mx * My <= options.max_cells:
            return replace(options, cell=cell)
        s *= 1.01


def _plan(
    extent: tuple[float, float], options: FarFieldOptions | None
) -> tuple[FarFieldOptions, tuple[tuple[int, int], tuple[int, int]]]:
    opt = fit_cell(extent, options if options is not None else FarFieldOptions())
    Mx, My = grid_shape(extent, opt)
    return opt, ((Mx, My), (_smooth(2 * Mx - 1), _smooth(2 * My - 1)))


def mesh_plan(
    extent: tuple[float, float], options: FarFieldOptions | None = None
) -> tuple[tuple[int, int], tuple[int, int]]:
    """((M_x, M_y), padded): the mesh :func:`far_field` lays for ``extent`` [m] and its
    zero-padded FFT shape, without building it (a :class:`FlatswarmError` where none fits)."""
    return _plan(extent, options)[1]


def far_field(
    params: QuadrotorParams,
    reach: tuple[float, float],
    extent: tuple[float, float],
    options: FarFieldOptions | None = None,
    taper: tuple[float, float] = FAR_TAPER,
) -> FarField:
    """The far field of the near part ``downwash_coupling(reach=reach, taper=taper)``, on a mesh
    for formations up to ``extent`` (width, height) [m], at the cell :func:`fit_cell` picks
    (``FarField.options``); the kernel's FFT is computed here, once."""
    opt, ((Mx, My), padded) = _plan(extent, options)
    rx, ry = reach_pair(reach, (params.L / 2 + taper[0], taper[1]))
    hx, hy = opt.cell
    # The correlation Σ_c' G((c' − c)h) ρ[c'] as a circular convolution: G(−k h) at k mod S.
    kx = np.fft.fftfreq(padded[0], 1.0 / padded[0]).astype(int)
    ky = np.fft.fftfreq(padded[1], 1.0 / padded[1]).astype(int)

    # One compiled pass over the padded grid: op by op, each of the kernel's steps would make
    # a grid-sized array (33 M points at 10^6 vehicles, 10 s in all there).
    @jax.jit
    def transform(kx: Array, ky: Array) -> Array:
        d = jnp.stack(jnp.meshgrid(-kx * hx, -ky * hy, indexing="ij"), axis=-1)
        G = far_kernel(d, params, (rx, ry), taper)
        G = jnp.where((jnp.abs(kx)[:, None] < Mx) & (jnp.abs(ky)[None, :] < My), G, 0.0)
        return jnp.fft.rfft2(G).T  # (S_y/2 + 1, S_x): the layout _convolve multiplies in

    tw = (float(taper[0]), float(taper[1]))
    hat = transform(jnp.asarray(kx), jnp.asarray(ky))
    return FarField(params, (rx, ry), tw, opt, (Mx, My), padded, hat)


def full_kernel(d: Array, p: QuadrotorParams) -> Array:
    """F_D(δ, 1) [N per N of thrust] at separations d (..., 2), zero for δy ≤ 0: the all-pairs
    plant's kernel, for checks against the near + far split."""
    on = d[..., 1] > 0
    dy = jnp.where(on, d[..., 1], 1.0)  # no inf in the discarded branch
    return jnp.where(on, force_formula(d[..., 0], dy, 1.0, p.L, p.L, p.C2, p.C3), 0.0)


def direct_force(
    pos: Array,
    thrust: Array,
    params: QuadrotorParams,
    kernel: Any = None,
    block: int = 256,
) -> Array:
    """(N,) Σ_j kernel(p_j − p_i)·T_j, by blocks of rows (float64; O(N²), for checks):
    ``kernel`` defaults to the whole F_D(δ, 1) (zero for δy ≤ 0), the all-pairs plant's force."""
    p = params
    kern = kernel if kernel is not None else (lambda d: full_kernel(d, p))

    pos = jnp.asarray(pos, jnp.float64)
    T = jnp.asarray(thrust, jnp.float64)
    N = pos.shape[0]
    nblk = -(-N // block)
    rows = jnp.pad(pos, ((0, nblk * block - N), (0, 0))).reshape(nblk, block, 2)

    @jax.jit
    def run(rows: Array) -> Array:
        return jax.lax.map(lambda r: kern(pos[None] - r[:, None]) @ T, rows)

    return run(rows).reshape(-1)[:N]


def trim(X: Array, accel: Array, field: Any, mass: Array, iterations: int = 6) -> Array:
    """X (N, 4, 2) of planar quadrotors with thrust and attitude (x_3) re-solved so that the
    acceleration of ``field(X) -> (N, 4, 2)`` (the plant's, far field included) is ``accel``
    (N, 2): the initial trim for the true downwash (NOTES.md item 7), which the near part's flat
    map alone leaves off by the far field. A fixed point: the downwash on a vehicle moves by
    about 1 % of the change in the thrusts above, so a few passes settle it to round-off."""

    def one(_: Any, X: Array) -> Array:
        T, th = X[:, 2, 0], X[:, 2, 1]
        b3 = jnp.stack([-jnp.sin(th), jnp.cos(th)], axis=-1)
        rest = field(X)[:, 1] - (T / mass)[:, None] * b3  # −g e2 + Δ(X)
        f = accel - rest
        X = X.at[:, 2, 0].set(mass * jnp.linalg.norm(f, axis=-1))
        return X.at[:, 2, 1].set(jnp.arctan2(-f[:, 0], f[:, 1]))

    return jax.lax.fori_loop(0, iterations, one, X)  # one body compiled, whatever the count
