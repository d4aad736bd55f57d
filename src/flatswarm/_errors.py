"""Exception types. All derive from ``ValueError`` so callers can catch bad input broadly."""

from __future__ import annotations


class FlatswarmError(ValueError):
    """Base class of every error flatswarm raises for bad input or an invalid region."""


class ShapeError(FlatswarmError):
    """An array has the wrong shape or rank."""


class NonFiniteError(FlatswarmError):
    """An input or a result contains NaN or infinity."""


class StructureError(FlatswarmError):
    """A coupling breaks the structure (lower / strong lower-triangular) it declares."""


class SingularityError(FlatswarmError):
    """A Jacobian of Assumption 1 is singular at the evaluation point, or a model is singular."""
