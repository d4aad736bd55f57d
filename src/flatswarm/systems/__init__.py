"""Library subsystems: integrator chains, the unicycle, the planar quadrotor with downwash,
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
from ._quadrotor import (
    VEHICLE_FIELDS,
    QuadrotorParams,
    load_quadrotor_params,
    planar_quadrotor,
    vehicle_params,
)
from ._random import random_coupling, random_network, random_subsystem
from ._unicycle import unicycle

__all__ = [
    "VEHICLE_FIELDS",
    "QuadrotorParams",
    "downwash_coupling",
    "downwash_force",
    "downwash_tail_bound",
    "downwash_torque",
    "force_formula",
    "integrator_chain",
    "load_quadrotor_params",
    "planar_quadrotor",
    "random_coupling",
    "random_network",
    "random_subsystem",
    "torque_formula",
    "unicycle",
    "vehicle_params",
]
