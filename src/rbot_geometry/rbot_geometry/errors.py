"""Exceptions of rbot_geometry. Every one is a ValueError subclass naming what was wrong."""
from __future__ import annotations


class GeometryError(ValueError):
    """Base class: bad input to a rigid-body function (wrong shape, non-finite, out of domain)."""


class ShapeError(GeometryError):
    """An array has the wrong shape; the message gives the expected and the received shape."""


class NotRigidError(GeometryError):
    """A matrix is not a rigid transform (:func:`rbot_geometry.se3.check_rigid`).

    Attributes: ``name`` (what the caller called it), ``index`` (the batch index of the first bad matrix, ``()``
    for a single one) and ``reason`` (what is wrong: shape, non-finite, last row, orthonormality or det).
    """

    def __init__(self, name: str, index: tuple[int, ...], reason: str):
        self.name, self.index, self.reason = name, tuple(index), reason
        where = name + "".join(f"[{i}]" for i in self.index)
        super().__init__(f"{where}: not a rigid transform: {reason}")
