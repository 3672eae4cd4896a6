"""launch_testing: icp_node started by its own launch file (the default params file and scan topic
/camera/depth/points, ``model_path:=`` the real Kinect scan kinect_seq_0.pcd), the depth bag replayed into it
losslessly at a fifth of real time, every frame of that scan compared with rbot-sim's truth (1 mm, 0.1 deg;
tests/launch/bag_checks.py), and every process's exit code checked after shutdown.

    launch_test tests/launch/lt_icp_node.py
"""
from __future__ import annotations

import pathlib
import sys
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_checks import FIXTURES, check_depth  # noqa: E402

from rbot_msgs_py.data import data_file  # noqa: E402
from rbot_testing.playback import play_and_collect  # noqa: E402

TF, POSE = "/icp_node/transform", "/icp_node/pose"


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_registration"), "launch", "icp_node.launch.py"])
    icp = IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file),
                                   launch_arguments={"model_path": str(data_file("kinect_seq_0.pcd"))}.items())
    return LaunchDescription([icp, launch_testing.actions.ReadyToTest()]), {}


class TestDepthBag(unittest.TestCase):
    def test_frames_of_the_model_scan_match_the_truth(self):
        # A tenth of real time, so that every scan is registered on a 2-core machine loaded 4x over its cores or
        # more (make stress; rate is a benchmark).
        got = play_and_collect(FIXTURES / "depth", {TF: TransformStamped, POSE: PoseWithCovarianceStamped},
                               rate=0.1, wait_for_publishers=60.0, timeout=240, settle=3.0)
        check_depth(got, TF, POSE)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
