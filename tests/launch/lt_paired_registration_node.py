"""launch_testing: paired_registration_node started by its own launch file (default arguments: the conventional
/tracker/fiducials and /tracker/model_fiducials), the tracker bag replayed into it losslessly, every transform
compared with rbot-sim's truth within the noise bound
(tests/launch/bag_checks.py), and every process's exit code checked after shutdown.

    launch_test tests/launch/lt_paired_registration_node.py
"""
from __future__ import annotations

import pathlib
import sys
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
from geometry_msgs.msg import TransformStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_checks import FIXTURES, check_tracker  # noqa: E402

from rbot_testing.playback import play_and_collect  # noqa: E402

TF = "/paired_registration_node/transform"


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_registration"), "launch",
                                        "paired_registration_node.launch.py"])
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file)),
                              launch_testing.actions.ReadyToTest()]), {}


class TestTrackerBag(unittest.TestCase):
    def test_every_frame_within_the_noise_bound(self):
        got = play_and_collect(FIXTURES / "tracker", {TF: TransformStamped}, wait_for_publishers=30.0, timeout=120,
                               settle=1.0)
        check_tracker(got, TF)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
