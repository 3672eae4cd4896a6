"""launch_testing: fk_node started by its own launch file (defaults: the UR5e, /joint_states), the arm bag's joint
states replayed into it losslessly, every ee_pose of a complete JointState compared with pinocchio at the truth
file's joint values (tests/launch/bag_checks.py), and every process's exit code checked after shutdown.

    launch_test tests/launch/lt_fk_node.py
"""
from __future__ import annotations

import pathlib
import sys
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
from geometry_msgs.msg import PoseStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_checks import FIXTURES, check_arm  # noqa: E402

from rbot_testing.playback import play_and_collect  # noqa: E402

EE = "/fk_node/ee_pose"


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_kinematics"), "launch", "fk_node.launch.py"])
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file)),
                              launch_testing.actions.ReadyToTest()]), {}


class TestArmBag(unittest.TestCase):
    def test_every_ee_pose_equals_pinocchio(self):
        got = play_and_collect(FIXTURES / "arm", {EE: PoseStamped}, topics=["/joint_states"],
                               wait_for_publishers=30.0, timeout=120, settle=1.0)
        check_arm(got, EE)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
