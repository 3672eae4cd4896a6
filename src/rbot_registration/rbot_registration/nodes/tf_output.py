"""The ``/tf`` output both registration nodes share, with KISS-ICP's meaning of its parameters.

A registration node solves ``T_model_sensor`` (the sensor frame's pose in the model frame). Broadcasting it as
``model → sensor`` gives the sensor frame a second parent when it already hangs off a robot's tree
(``base_link → camera_link``), which tf2 forbids. So, as KISS-ICP's ROS wrapper does:

- ``publish_tf``: broadcast on ``/tf`` at all (tf2_msgs/TFMessage, tf2_ros's QoS), stamped with the input's stamp;
- ``base_frame``: empty, the sensor frame is the *moving* frame; else the moving frame is ``base_frame`` and the
  node gives its pose instead, ``T_model_base = T_model_sensor @ T_sensor_base``, with ``T_sensor_base`` composed
  from what ``/tf`` and ``/tf_static`` say (KISS-ICP's ``base_frame``; our model frame plays its odom frame);
- ``invert_tf``: false, ``model → moving`` carrying ``T_model_moving``; true, ``moving → model`` carrying its
  inverse, so the moving frame keeps the parent it has and the model frame hangs below it (KISS-ICP's
  ``invert_odom_tf``).

:class:`rbot_msgs_py.tf_tree.TfTree` is the small listener ``base_frame`` needs (the newest transform of each
child frame, composed along the tree; no time interpolation: meant for a sensor's static extrinsics).
"""
from __future__ import annotations

import threading

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node

from rbot_geometry import se3
from rbot_msgs_py.geometry import matrix_to_transform_stamped
from rbot_msgs_py.node_utils import TF_QOS, Parameters
from rbot_msgs_py.registration_output import tf_message
from rbot_msgs_py.tf_tree import TfLookupError, TfTree

__all__ = ["TfLookupError", "TfTree", "RegistrationTf"]  # the listener is rbot_msgs_py.tf_tree's, re-exported


class RegistrationTf:
    """Declares ``publish_tf``, ``invert_tf`` and ``base_frame`` on ``params`` and broadcasts on ``/tf``.

    ``sensor`` names the input frame in the parameter descriptions ("measurement", "scan").
    """

    def __init__(self, node: Node, params: Parameters, sensor: str) -> None:
        params.declare("publish_tf", False, "Broadcast the result on /tf (tf2_msgs/TFMessage), stamped with the "
                       f"{sensor}'s stamp.")
        params.declare("invert_tf", False, f"false: the model frame is the parent (model -> {sensor} frame, or "
                       f"-> base_frame). true: publish the inverse, {sensor} frame (or base_frame) -> model, so a "
                       "frame that already hangs off a robot's tree keeps its one parent (KISS-ICP's "
                       "invert_odom_tf).")
        params.declare("base_frame", "", f"Empty: the {sensor} frame is the moving frame. Else the pose of this "
                       f"frame is given instead, T_model_base = T_model_{sensor} T_{sensor}_base, with "
                       f"T_{sensor}_base from /tf and /tf_static (KISS-ICP's base_frame).")
        from tf2_msgs.msg import TFMessage

        self._node, self._params = node, params
        self._pub = node.create_publisher(TFMessage, "/tf", TF_QOS)
        self._tree: TfTree | None = None
        self._lock = threading.Lock()

    def moving(self, T_model_sensor: np.ndarray, sensor_frame: str) -> tuple[np.ndarray, str]:
        """``(T_model_moving, moving frame)``: the sensor's own pose, or ``base_frame``'s. Raises TfLookupError
        while the sensor-to-base transform has not been heard."""
        base = self._params.value("base_frame")
        if not base or base == sensor_frame:
            return T_model_sensor, sensor_frame
        with self._lock:  # the listener starts on first use, so a node without base_frame hears nothing
            if self._tree is None:
                self._tree = TfTree(self._node)
            tree = self._tree
        return T_model_sensor @ tree.lookup(sensor_frame, base), base

    def transform(self, T_model_moving: np.ndarray, model_frame: str, moving_frame: str,
                  stamp_ns: int) -> TransformStamped:
        """The TransformStamped to broadcast, oriented as ``invert_tf`` says."""
        if self._params.value("invert_tf"):
            return matrix_to_transform_stamped(se3.inverse(T_model_moving), moving_frame, model_frame, stamp_ns)
        return matrix_to_transform_stamped(T_model_moving, model_frame, moving_frame, stamp_ns)

    def publish(self, T_model_moving: np.ndarray, model_frame: str, moving_frame: str, stamp_ns: int) -> None:
        if self._params.value("publish_tf"):
            self._pub.publish(tf_message([self.transform(T_model_moving, model_frame, moving_frame, stamp_ns)]))
