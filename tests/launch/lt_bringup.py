"""launch_testing: the composed bringup started by its launch file with no remaps (its nodes listen on the
conventional names the bags were recorded on) and a params file that gives fk_node the UR5e and icp_node the
Kinect scan as models; the tracker, depth and arm bags replayed into it one after the other, losslessly, each
compared with its truth (tests/launch/bag_checks.py); every process's exit code checked after shutdown.

    launch_test tests/launch/lt_bringup.py
"""
from __future__ import annotations

import pathlib
import sys
import tempfile
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import yaml
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_checks import FIXTURES, check_arm, check_depth, check_tracker  # noqa: E402

from rbot_msgs_py.data import data_file  # noqa: E402
from rbot_testing.playback import play_and_collect  # noqa: E402

SHARE = pathlib.Path(__file__).resolve().parents[2] / "src" / "rbot_bringup" / "config" / "rbot_bringup.yaml"
PAIRED, ICP, ICP_POSE, EE = ("/paired_registration_node/transform", "/icp_node/transform", "/icp_node/pose",
                             "/fk_node/ee_pose")


def _params_file() -> str:
    """The shipped params file with the two models set (the bags carry no ICP model, and the arm bag's joint
    states would outrun a robot built from its latched description)."""
    params = yaml.safe_load(SHARE.read_text())
    params["fk_node"]["ros__parameters"]["model_path"] = "ur5e"
    params["icp_node"]["ros__parameters"]["model_path"] = str(data_file("kinect_seq_0.pcd"))
    f = tempfile.NamedTemporaryFile("w", suffix=".yaml", prefix="lt_bringup_", delete=False)
    with f:
        yaml.safe_dump(params, f)
    return f.name


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_bringup"), "launch", "bringup.launch.py"])
    bringup = IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file),
                                       launch_arguments={"params_file": _params_file()}.items())
    return LaunchDescription([bringup, launch_testing.actions.ReadyToTest()]), {}


class TestBagsThroughTheBringup(unittest.TestCase):
    def test_tracker_depth_and_arm_bags_match_their_truth(self):
        # Half and a tenth of real time: the three nodes share one process, and under make stress's load (the
        # machine 4x over its cores, or more) the newest input wins often at full rate (rate is a benchmark).
        got = play_and_collect(FIXTURES / "tracker", {PAIRED: TransformStamped}, rate=0.5, wait_for_publishers=60.0,
                               timeout=120, settle=1.0)
        check_tracker(got, PAIRED)
        got = play_and_collect(FIXTURES / "depth", {ICP: TransformStamped, ICP_POSE: PoseWithCovarianceStamped},
                               rate=0.1, wait_for_publishers=60.0, timeout=240, settle=3.0)
        check_depth(got, ICP, ICP_POSE)
        got = play_and_collect(FIXTURES / "arm", {EE: PoseStamped}, topics=["/joint_states"],
                               wait_for_publishers=30.0, timeout=120, settle=1.0)
        check_arm(got, EE)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
