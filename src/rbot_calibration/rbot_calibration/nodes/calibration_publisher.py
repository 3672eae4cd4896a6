"""``calibration_publisher``: a saved calibration (rbot-handeye ``--out`` / handeye_node ``~/save``) on /tf_static.

    ros2 run rbot_calibration calibration_publisher --ros-args -p calibration_file:=cell.yaml

Both transforms of the file are published once, latched (transient local, depth 1: tf2's static broadcaster
QoS, so a late listener gets this one message, not a history);
``frame_prefix`` is prepended to every frame name.  A missing or malformed file is one ``error:`` line and exit 1.
"""
from __future__ import annotations

from rclpy.node import Node

from rbot_msgs_py.geometry import matrix_to_transform_stamped
from rbot_msgs_py.node_utils import LATCHED_QOS, NodeConfigError, Parameters, run_node

from ..io import load_result


class CalibrationPublisher(Node):
    def __init__(self) -> None:
        super().__init__("calibration_publisher")
        p = Parameters(self)
        path = p.declare("calibration_file", "", "YAML written by rbot-handeye --out or handeye_node ~/save",
                         read_only=True)
        prefix = p.declare("frame_prefix", "", "prepended to every frame name", read_only=True)
        p.ready()
        try:
            doc = load_result(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise NodeConfigError(f"calibration_file {path!r}: {exc}") from None
        from tf2_msgs.msg import TFMessage  # built from its interface files where no /opt/ros provides it

        stamp = self.get_clock().now().nanoseconds
        msg = TFMessage(transforms=[matrix_to_transform_stamped(T, prefix + parent, prefix + child, stamp)
                                    for parent, child, T in doc["transforms"]])
        self.create_publisher(TFMessage, "/tf_static", LATCHED_QOS).publish(msg)
        names = ", ".join(f"{prefix}{parent} -> {prefix}{child}" for parent, child, _ in doc["transforms"])
        self.get_logger().info(f"calibration_publisher ready: {names} on /tf_static")


def main(args=None) -> int:
    return run_node(CalibrationPublisher, args)


if __name__ == "__main__":
    raise SystemExit(main())
