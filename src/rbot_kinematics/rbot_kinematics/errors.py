"""Exceptions of rbot_kinematics. Every one is a ValueError subclass naming what was wrong.

They derive from :class:`rbot_geometry.errors.GeometryError`, so ``except GeometryError`` catches a bad model as
well as a bad shape or a matrix that is not rigid (those two are rbot_geometry's ``ShapeError``/``NotRigidError``).
"""
from __future__ import annotations

from rbot_geometry.errors import GeometryError


class KinematicsError(GeometryError):
    """Base class: bad input to an rbot_kinematics function (a model, joint values, a mobility count)."""


class ModelError(KinematicsError):
    """A robot model (YAML or in memory) is inconsistent: names, shapes, joint types, frames."""


class UrdfError(ModelError):
    """A URDF could not be turned into a serial POE chain (unsafe XML, floating joint, branching, missing frame)."""


class JointError(KinematicsError):
    """Joint values do not fit the model (count, finiteness)."""
