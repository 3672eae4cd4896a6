"""``rbot-sim-calibration``: the hand-eye calibration scenario over real topics (see
:mod:`rbot_sim.calibration_scenario` for the truth and the noise model).

- ``/joint_states`` (sensor_msgs/JointState, ``arm_rate``, 100 Hz): the UR5e's joints visiting the stations, with
  encoder noise, and off at ``bad_stations``;
- ``/robot_description`` (std_msgs/String, latched): the UR5e URDF;
- ``/tracker/marker_fiducials`` (geometry_msgs/PoseArray, ``tracker_rate``, 30 Hz): the marker's fiducials in the
  tracker frame, noisy;
- ``/tracker/marker_model`` (geometry_msgs/PoseArray, latched): the marker's fiducials in the marker frame.

Stamps come from this node's clock; the simulation starts (t = 0) once every sensor topic has
``wait_for_subscribers`` subscribers and stops after the scenario's last dwell.  The truth (the scenario, and the
stamp of every station's dwell) is written as JSON to ``truth_path`` on exit.
"""
from __future__ import annotations

import json
import pathlib

import numpy as np
import rclpy.duration
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS, Parameters, run_node, sensor_qos
from rbot_msgs_py.time import ns_to_time

from .calibration_scenario import make_scenario


def _urdf() -> str:
    import rbot_kinematics

    return (pathlib.Path(rbot_kinematics.__file__).parent / "data" / "ur5e.urdf").read_text()


class CalibrationSimNode(Node):
    def __init__(self) -> None:
        super().__init__("rbot_sim_calibration")
        p = Parameters(self)
        seed = p.declare("seed", 7, "seed of the scenario and the noise", read_only=True, integer_range=(0, 2**31 - 1))
        stations = p.declare("stations", 16, "stations the arm visits", read_only=True, integer_range=(3, 1000))
        self.wait_subs = p.declare("wait_for_subscribers", 0, "start once every sensor topic has this many "
                                   "subscribers", read_only=True, integer_range=(0, 100))
        self.truth_path = p.declare("truth_path", "", "write the truth JSON here on exit ('' = don't)", read_only=True)
        arm_rate = p.declare("arm_rate", 100.0, "joint state rate [Hz]", read_only=True, floating_range=(1.0, 1000.0))
        tracker_rate = p.declare("tracker_rate", 30.0, "tracker rate [Hz]", read_only=True,
                                 floating_range=(1.0, 500.0))
        p.ready()
        self.sc = make_scenario(seed=seed, stations=stations)
        self.rng = np.random.default_rng(seed)
        self.t0_ns: int | None = None
        self.js_pub = self.create_publisher(JointState, "/joint_states", sensor_qos(1000))
        self.fid_pub = self.create_publisher(PoseArray, "/tracker/marker_fiducials", sensor_qos(100))
        self.create_publisher(String, "/robot_description", LATCHED_QOS).publish(String(data=_urdf()))
        self.model_pub = self.create_publisher(PoseArray, "/tracker/marker_model", LATCHED_QOS)
        self.model_pub.publish(numpy_to_pose_array(self.sc.marker_fiducials, None, "marker",
                                                   self.get_clock().now().nanoseconds))
        self.truth = {"description": "rbot-sim-calibration truth: T_target_source, 4x4 row-major, metres; "
                                     "dwells[k] = [start_ns, end_ns] of station k", "seed": seed,
                      **self.sc.truth(), "dwells": [[0, 0] for _ in range(stations)]}
        self.create_timer(1.0 / arm_rate, self._arm_tick)
        self.create_timer(1.0 / tracker_rate, self._tracker_tick)
        self.create_timer(0.02, self._start_and_stop)
        self.get_logger().info(f"rbot-sim-calibration ready: {stations} stations, {self.sc.duration_s:.1f} s")

    def _t(self) -> tuple[int, float] | None:
        if self.t0_ns is None:
            return None
        stamp = self.get_clock().now().nanoseconds
        return stamp, (stamp - self.t0_ns) / 1e9

    def _start_and_stop(self) -> None:
        if self.t0_ns is None:
            if min(pub.get_subscription_count() for pub in (self.js_pub, self.fid_pub)) >= self.wait_subs:
                self.t0_ns = self.get_clock().now().nanoseconds
                self.truth["start_ns"] = self.t0_ns
                self.get_logger().info("simulation started")
        elif (self.get_clock().now().nanoseconds - self.t0_ns) / 1e9 >= self.sc.duration_s:
            self.get_logger().info("scenario done; stopping")
            self.write_truth()
            for pub in (self.js_pub, self.fid_pub):
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
            self.context.try_shutdown()

    def _arm_tick(self) -> None:
        now = self._t()
        if now is None:
            return
        stamp, t = now
        q, k, dwelling = self.sc.joints_at(t)
        if dwelling:
            span = self.truth["dwells"][k]
            span[0] = span[0] or stamp
            span[1] = stamp
        reported = self.sc.reported_joints(q, k, dwelling, self.rng)
        msg = JointState(name=list(self.sc.joint_names), position=reported.tolist())
        msg.header.stamp = ns_to_time(stamp)
        self.js_pub.publish(msg)

    def _tracker_tick(self) -> None:
        now = self._t()
        if now is None:
            return
        stamp, t = now
        q, k, dwelling = self.sc.joints_at(t)
        pts = self.sc.fiducials_in_tracker(q, k, dwelling, self.rng)
        self.fid_pub.publish(numpy_to_pose_array(pts, None, "tracker", stamp))

    def write_truth(self) -> None:
        if self.truth_path:
            path = pathlib.Path(self.truth_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.truth, indent=1))

    def destroy_node(self) -> None:
        self.write_truth()  # on every exit, Ctrl-C included, as rbot-sim does: the stations visited so far
        super().destroy_node()


def main(args=None) -> int:
    return run_node(CalibrationSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
