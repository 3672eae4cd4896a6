"""rbot_kinematics: rigid-body motion, screws and product-of-exponentials forward kinematics (pure numpy/scipy).

Modules: ``so3``, ``se3`` (verbs hat, vee, exp, log, inverse, compose, act, adjoint, ad), ``rotations``
(quaternions (w, x, y, z), axis-angle, Euler angles), ``screws``, ``poe`` (FK, Jacobians, twists),
``model`` (RobotModel, YAML), ``urdf`` (the URDF parser and chain importer), ``tree`` (URDF trees, tree FK),
``loader`` (``load_model``), ``mobility`` (Grübler-Kutzbach), ``cli`` (``rbot-fk``).
The ROS node lives in ``rbot_kinematics.nodes`` and is the only part that imports rclpy.
"""
from .errors import JointError, KinematicsError, ModelError, ShapeError, UrdfError
from .loader import load_model
from .model import RobotModel
from .poe import ee_twists, fk_all, fk_body, fk_space, jacobian_body, jacobian_space, manipulability
from .tree import TreeModel, fk_tree, local_transforms, tree_from_urdf

__all__ = [
    "RobotModel",
    "load_model",
    "fk_all",
    "fk_space",
    "fk_body",
    "jacobian_space",
    "jacobian_body",
    "ee_twists",
    "manipulability",
    "TreeModel",
    "tree_from_urdf",
    "local_transforms",
    "fk_tree",
    "KinematicsError",
    "ShapeError",
    "ModelError",
    "UrdfError",
    "JointError",
]
