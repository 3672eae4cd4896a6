"""Exceptions of rbot_kinematics. Every one is a ValueError subclass naming what was wrong."""
from __future__ import annotations


class KinematicsError(ValueError):
    """Base class: bad input to an rbot_kinematics function (wrong shape, non-finite, out of domain)."""


class ShapeError(KinematicsError):
    """An array has the wrong shape; the message gives the expected and the received shape."""


class NotRigidError(KinematicsError):
    """A matrix is not a rigid transform (:func:`rbot_kinematics.se3.check_rigid`).

    Attributes: ``name`` (what the caller called it), ``index`` (the batch index of the first bad matrix, ``()``
    for a single one) and ``reason`` (what is wrong: shape, non-finite, last row, orthonormality or det).
    """

    def __init__(self, name: str, index: tuple[int, ...], reason: str):
        self.name, self.index, self.reason = name, tuple(index), reason
        where = name + "".join(f"[{i}]" for i in self.index)
        super().__init__(f"{where}: not a rigid transform: {reason}")


class ModelError(KinematicsError):
    """A robot model (YAML or in memory) is inconsistent: names, shapes, joint types, frames."""


class UrdfError(ModelError):
    """A URDF could not be turned into a serial POE chain (unsafe XML, floating joint, branching, missing frame)."""


class JointError(KinematicsError):
    """Joint values do not fit the model (count, finiteness)."""
