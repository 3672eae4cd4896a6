"""Exceptions shared by every rbot_registration module.

All of them derive from :class:`RegistrationError`, itself a ``ValueError``, so a caller (a node callback,
the CLI) can catch one class and report the message, which always names what was wrong and the shape or
value received.
"""
from __future__ import annotations

__all__ = [
    "RegistrationError",
    "TooFewPointsError",
    "MismatchedPointsError",
    "NonFiniteError",
    "InvalidWeightsError",
    "DegenerateConfigurationError",
    "ConvergenceError",
    "EmptyInputError",
]


class RegistrationError(ValueError):
    """Base class: the input to a registration or closest-point routine cannot give a trustworthy answer."""


class TooFewPointsError(RegistrationError):
    """Fewer points than the problem needs (paired registration needs at least 3)."""


class MismatchedPointsError(RegistrationError):
    """Two arrays that must correspond row by row have different shapes (e.g. model (N, 3) vs measured (M, 3))."""


class NonFiniteError(RegistrationError):
    """An input array holds NaN or infinity."""


class InvalidWeightsError(RegistrationError):
    """Weights are negative, non-finite, all zero, or of the wrong shape."""


class DegenerateConfigurationError(RegistrationError):
    """The points cannot fix a rotation: they are coincident or collinear.

    Attributes:
        kind: ``"coincident"`` (all points at one place, no direction at all) or ``"collinear"``
            (all on one line, the rotation about that line is free).
    """

    KINDS = ("coincident", "collinear")

    def __init__(self, message: str, kind: str) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"DegenerateConfigurationError kind must be one of {self.KINDS}, got {kind!r}")
        super().__init__(message)
        self.kind = kind

    def __reduce__(self):  # keep `kind` through pickling (multiprocessing, pytest-xdist)
        return (type(self), (str(self), self.kind))


class ConvergenceError(RegistrationError):
    """An iterative method (ICP, Newton) did not reach its tolerance and the caller asked for that to be an error."""


class EmptyInputError(RegistrationError):
    """An input set is empty (no points, no segments, no triangles), or became empty after filtering."""
