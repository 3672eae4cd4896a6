"""launch_testing: handeye_node (fiducials from the tracker, robot poses from fk_node's ee_pose) and fk_node (by its
own launch file), the calibration bag replayed into them losslessly, the last ~/estimate compared with
rbot-sim-calibration's truth (T_flange_marker, T_base_tracker), and every process's exit code checked after
shutdown.

    launch_test tests/launch/lt_handeye_node.py
"""
from __future__ import annotations

import json
import pathlib
import sys
import time
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import numpy as np
import rclpy
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare
from scipy.spatial.transform import Rotation
from tf2_msgs.msg import TFMessage

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_checks import FIXTURES, tf_matrix  # noqa: E402

from rbot_testing.playback import play_and_collect  # noqa: E402

ESTIMATE = "/handeye_node/estimate"


def generate_test_description():
    fk = IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare("rbot_kinematics"), "launch", "fk_node.launch.py"])))
    handeye = Node(package="rbot_calibration", executable="handeye_node", name="handeye_node", output="screen",
                   parameters=[{"sensor_source": "fiducials"}],
                   remappings=[("~/robot_pose", "/fk_node/ee_pose"),
                               ("~/sensor_fiducials", "/tracker/marker_fiducials"),
                               ("~/sensor_model", "/tracker/marker_model")])
    return LaunchDescription([fk, handeye, launch_testing.actions.ReadyToTest()]), {}


def _wait_for_the_link(timeout: float = 30.0) -> None:
    """Until a third party sees fk_node's ee_pose publisher and handeye_node's subscription (bounded): the player
    waits for its own topics' subscribers, not for this link between the two nodes."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("lt_handeye_graph", context=ctx)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if node.count_publishers("/fk_node/ee_pose") and node.count_subscribers("/fk_node/ee_pose"):
                return
            time.sleep(0.1)
        raise AssertionError(f"no fk_node -> handeye_node link on /fk_node/ee_pose within {timeout} s")
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


class TestCalibrationBag(unittest.TestCase):
    def test_the_estimate_matches_the_truth(self):
        truth = json.loads((FIXTURES / "calibration.truth.json").read_text())
        _wait_for_the_link()
        got = play_and_collect(FIXTURES / "calibration", {ESTIMATE: TFMessage}, wait_for_publishers=30.0,
                               topics=["/joint_states", "/tracker/marker_fiducials", "/tracker/marker_model"],
                               timeout=120, settle=2.0)
        self.assertTrue(got[ESTIMATE], got.player_output)
        last = {(t.header.frame_id, t.child_frame_id): tf_matrix(t) for t in got[ESTIMATE][-1][1].transforms}
        for key, name in ((("tool0", "marker"), "T_flange_marker"), (("base_link", "tracker"), "T_base_tracker")):
            E = np.linalg.inv(np.array(truth[name])) @ last[key]
            mm, deg = 1e3 * np.linalg.norm(E[:3, 3]), np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude())
            self.assertTrue(mm < 2.0 and deg < 0.2, (name, mm, deg))


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
