"""rbot_kinematics: product-of-exponentials forward kinematics of chains and URDF trees (pure numpy/scipy).

The rigid-body maths it builds on (SO(3), SE(3), rotations, screws) is :mod:`rbot_geometry`.
Modules: ``poe`` (FK, Jacobians, twists), ``model`` (RobotModel, YAML), ``urdf`` (the URDF parser and chain
importer), ``tree`` (URDF trees, tree FK), ``loader`` (``load_model``), ``mobility`` (Grübler-Kutzbach),
``cli`` (``rbot-fk``).
The ROS node lives in ``rbot_kinematics.nodes`` and is the only part that imports rclpy.
"""
import importlib

# The names below are imported on first use (PEP 562), so that ``from rbot_kinematics import model`` does not
# pay for the URDF parser and the compiled FK.
_EXPORTS = {
    **dict.fromkeys(("JointError", "KinematicsError", "ModelError", "UrdfError"), "errors"),
    "load_model": "loader",
    "RobotModel": "model",
    **dict.fromkeys(("ee_twists", "fk_all", "fk_body", "fk_space", "jacobian_body", "jacobian_space",
                     "manipulability"), "poe"),
    **dict.fromkeys(("TreeModel", "fk_tree", "local_transforms", "tree_from_urdf"), "tree"),
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        try:  # a submodule not imported yet, e.g. ``rbot_kinematics.poe`` after ``import rbot_kinematics``
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise  # the submodule exists but needs something that is not installed
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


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
    "local_poses",
    "fk_tree",
    "KinematicsError",
    "ModelError",
    "UrdfError",
    "JointError",
]
