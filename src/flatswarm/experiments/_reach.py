"""The plant's downwash reach: "all" pairs, "auto", "far" (near lists plus a particle-mesh far
field), "truncated", or a truncated (R_x, R_y)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FlatswarmError
from .._types import Array
from ..model._coupling import Coupling
from ..simulation._remainder import RemainderPlant
from ..systems._farfield import FAR_TAPER, FarField, FarFieldOptions, far_field, trim
from ._fields import _number, quote
from ._vehicles import PLANAR

if TYPE_CHECKING:
    from ._scenario import Scenario

#: Largest N whose plant sums downwash over all pairs by default (``plant_reach = "auto"``).
ALL_PAIRS_MAX = 256
#: Reach (R_x, R_y) [m] of the plant's neighbour lists when ``plant_reach`` is "far",
#: "truncated", or "auto" above ``ALL_PAIRS_MAX`` vehicles (planar: far): the truncated plant has
#: full force within (2.25, 4.25) m, tapered to zero at the reach; at most 0.0093 N dropped per
#: pair at hover (downwash_tail_bound). In the 2 m grid it keeps the next columns and two layers
#: above: the near field, not the 1/δy² far field, which "far" adds on a mesh (README).
DEFAULT_REACH = PLANAR.default_reach
#: The words ``plant_reach`` takes besides two numbers.
WORDS = ("auto", "all", "far", "truncated")


def plant_reach_field(reach: Any, names: str) -> str | tuple[float, float]:
    """A scenario's ``plant_reach`` checked: one of ``WORDS``, or two numbers (``names``, e.g.
    "[R_x, R_y]") above half a vehicle plus the taper (0.65 m) and the taper (0.5 m)."""
    if isinstance(reach, str) and reach in WORDS:
        return reach
    if isinstance(reach, (tuple, list)) and len(reach) == 2:
        a, b = (_number("plant_reach", v) for v in reach)
        if a <= 0.65 or b <= 0.5:
            raise FlatswarmError(
                f"scenario field 'plant_reach': {names} must exceed [0.65, 0.5] m (half a "
                f"vehicle plus the 0.5 m taper), got {quote(reach)}"
            )
        return (a, b)
    raise FlatswarmError(
        f'scenario field \'plant_reach\' must be "auto", "all", "far", "truncated" or two numbers '
        f"{names}, got {quote(reach)}"
    )


def resolve_reach(
    plant_reach: str | tuple[float, float], n: int, default: tuple[float, float]
) -> tuple[float, float] | None:
    """A checked ``plant_reach`` as the reach of the plant's lists, or None for all pairs
    ("all", and "auto" up to ``ALL_PAIRS_MAX`` vehicles; "auto" above, "far" and "truncated":
    ``default``)."""
    if plant_reach == "all" or (plant_reach == "auto" and n <= ALL_PAIRS_MAX):
        return None
    if isinstance(plant_reach, str):
        return default
    return (float(plant_reach[0]), float(plant_reach[1]))


def far_field_on(plant_reach: str | tuple[float, float], n: int, vehicle: Any) -> bool:
    """Whether the plant adds the particle-mesh far field: "far", and "auto" above
    ``ALL_PAIRS_MAX`` vehicles, for the planar quadrotor. Its near lists alone (``"truncated"``)
    drop the 1/δy² wake above the reach, whose sum over a tall formation grows like the log of
    its height: at N = 256, approximate e_pos is half the all-pairs plant's. The 3D plant has
    no far field: "auto" stays truncated there and "far" is refused."""
    if plant_reach == "far" and vehicle is not PLANAR:
        raise FlatswarmError(
            f"scenario field 'plant_reach' = \"far\": the far field is the planar plant's; "
            f'{vehicle.label} take "auto", "all", "truncated" or two numbers {vehicle.reach_names}'
        )
    if vehicle is not PLANAR:
        return False
    return plant_reach == "far" or (plant_reach == "auto" and n > ALL_PAIRS_MAX)


def run_extent(sc: Scenario, samples: int = 65) -> tuple[float, float]:
    """The formation's largest width and height [m] along the reference over the run, at
    ``samples`` instants evenly spaced over [0, duration]: each reduced as it is evaluated
    (no (samples, N, m) array: 1 GB at 10^6)."""
    ref = sc.vehicle.reference(sc)

    def extent(t: Array) -> Array:
        y = ref(t)[0][:, 0, :2]
        return jnp.max(y, axis=0) - jnp.min(y, axis=0)

    ts = jnp.linspace(0.0, sc.duration, samples)
    ext = np.asarray(jax.jit(lambda ts: jax.lax.map(extent, ts))(ts)).max(axis=0)
    return float(ext[0]), float(ext[1])


def far_plant(sc: Scenario, near: Coupling, options: FarFieldOptions | None) -> RemainderPlant:
    """The planar plant of ``sc``: ``near`` (its lists, tapered by ``FAR_TAPER``) plus the far
    field on a fixed mesh (``options``, default :class:`FarFieldOptions`) sized for the run's
    extent along the reference plus the margin."""
    reach = sc.reach()
    assert reach is not None
    opt = options if options is not None else FarFieldOptions()
    v, params = sc.vehicle, sc.vehicle.load_params(rho=sc.rho)
    ff = far_field(params, reach, run_extent(sc), opt, FAR_TAPER)
    return RemainderPlant(
        v.subsystem(params), n=sc.vehicles, coupling=near,
        params=v.vehicle_params(params, sc.vehicles), validate=False, remainder=ff,
        hold=opt.hold, every=opt.every or 1,  # set by FarFieldOptions: never None
        entries=FarField.ENTRIES,
    )  # fmt: skip


def far_trim(net: RemainderPlant, X0: Array, accel: Array) -> Array:
    """X0 with thrust and attitude re-trimmed (``systems._farfield.trim``) so that the whole
    plant, near part and remainder, gives the reference's acceleration ``accel`` (N, m)."""
    vf, P, rem = net.maps()[2], net.params, net.remainder
    assert rem is not None
    cells = None if net.coupling is None else net.coupling.neighbours

    @jax.jit
    def trimmed(X0: Array, accel: Array) -> Array:
        # The trim moves no vehicle: one neighbour list serves all its passes.
        nb = None if cells is None else cells(X0[:, 0])
        zero = jnp.zeros(accel.shape, X0.dtype)  # made inside: no (N, m) constant to embed
        return trim(X0, accel, lambda X: vf(X, zero, P, None, nb) + rem(X, P), P["mass"])

    return trimmed(X0, accel)
