"""launch_testing: fk_node started by its own launch file (defaults: the UR5e, /joint_states), the arm bag's joint
states replayed into it losslessly, every ee_pose of a complete JointState compared with pinocchio at the truth
file's joint values, and every process's exit code checked after shutdown.

    launch_test tests/launch/lt_fk_node.py
"""
from __future__ import annotations

import pathlib
import sys
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import numpy as np
from geometry_msgs.msg import PoseStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "nodes"))
from node_probe import FIXTURES, pose_matrix, stamp_ns, truth  # noqa: E402

import rbot_kinematics  # noqa: E402
from rbot_testing.playback import play_and_collect  # noqa: E402

EE = "/fk_node/ee_pose"


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_kinematics"), "launch", "fk_node.launch.py"])
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file)),
                              launch_testing.actions.ReadyToTest()]), {}


def pinocchio_tool0(names: list[str], positions: list[float]) -> np.ndarray:
    """T_base_link_tool0 by pinocchio from the shipped UR5e URDF."""
    import pinocchio as pin

    urdf = pathlib.Path(rbot_kinematics.__file__).parent / "data" / "ur5e.urdf"
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    q = pin.neutral(model)
    for name, v in zip(names, positions):
        q[model.joints[model.getJointId(name)].idx_q] = v
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("tool0")].homogeneous


class TestArmBag(unittest.TestCase):
    def test_every_ee_pose_equals_pinocchio(self):
        arm = truth("arm")["arm"]
        complete = {m["stamp_ns"]: m["position"] for m in arm["messages"] if m["missing"] is None}
        got = play_and_collect(FIXTURES / "arm", {EE: PoseStamped}, topics=["/joint_states"],
                               wait_for_publishers=30.0, timeout=120, settle=1.0)
        poses = {stamp_ns(m): m for _, m in got[EE]}
        self.assertGreaterEqual(len(poses), 0.97 * len(arm["messages"]), got.player_output)
        checked = 0
        for stamp, msg in poses.items():
            if stamp in complete:
                self.assertEqual(msg.header.frame_id, "base_link")
                np.testing.assert_allclose(pose_matrix(msg.pose), pinocchio_tool0(arm["names"], complete[stamp]),
                                           atol=1e-9)
                checked += 1
        self.assertGreaterEqual(checked, 0.97 * len(complete))


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
