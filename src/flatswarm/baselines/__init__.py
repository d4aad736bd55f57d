"""Baselines users would otherwise pick, run through the same simulator as Algorithm 1.

``nmpc``: a centralized CasADi NMPC (needs the ``[nmpc]`` extra, ``casadi``).
"""

from .nmpc import NMPC, NMPCOptions, NMPCState, casadi_field

__all__ = ["NMPC", "NMPCOptions", "NMPCState", "casadi_field"]
