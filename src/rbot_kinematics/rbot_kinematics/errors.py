"""Exceptions of rbot_kinematics. Every one is a ValueError subclass naming what was wrong."""
from __future__ import annotations


class KinematicsError(ValueError):
    """Base class: bad input to an rbot_kinematics function (wrong shape, non-finite, out of domain)."""


class ShapeError(KinematicsError):
    """An array has the wrong shape; the message gives the expected and the received shape."""


class ModelError(KinematicsError):
    """A robot model (YAML or in memory) is inconsistent: names, shapes, joint types, frames."""


class UrdfError(ModelError):
    """A URDF could not be turned into a serial POE chain (unsafe XML, floating joint, branching, missing frame)."""


class JointError(KinematicsError):
    """Joint values do not fit the model (count, finiteness)."""
