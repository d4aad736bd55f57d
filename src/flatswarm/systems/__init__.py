"""Library subsystems: integrator chains, the unicycle, planar and 3D quadrotors with downwash,
and random systems."""

from ._chain import integrator_chain
from ._downwash import (
    downwash_coupling,
    downwash_force,
    downwash_tail_bound,
    downwash_torque,
    force_formula,
    torque_formula,
)
from ._downwash3d import (
    downwash3d_coupling,
    downwash3d_force,
    downwash3d_force_on_axis,
    downwash3d_tail_bound,
)
from ._farfield import FarFieldOptions, far_field
from ._quadrotor import (
    VEHICLE_FIELDS,
    QuadrotorParams,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)
from ._quadrotor3d import (
    VEHICLE3D_FIELDS,
    Quadrotor3DParams,
    body_torque,
    load_quadrotor3d_params,
    quadrotor3d,
    vehicle3d_params,
)
from ._random import random_coupling, random_network, random_subsystem
from ._unicycle import unicycle

__all__ = [
    "VEHICLE3D_FIELDS",
    "VEHICLE_FIELDS",
    "FarFieldOptions",
    "Quadrotor3DParams",
    "QuadrotorParams",
    "body_torque",
    "downwash3d_coupling",
    "downwash3d_force",
    "downwash3d_force_on_axis",
    "downwash3d_tail_bound",
    "downwash_coupling",
    "downwash_force",
    "downwash_tail_bound",
    "downwash_torque",
    "far_field",
    "force_formula",
    "integrator_chain",
    "load_quadrotor3d_params",
    "load_quadrotor_params",
    "planar_quadrotor",
    "quadrotor3d",
    "random_coupling",
    "random_network",
    "random_subsystem",
    "torque_formula",
    "unicycle",
    "vehicle3d_params",
    "vehicle_params",
]
