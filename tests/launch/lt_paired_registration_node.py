"""launch_testing: paired_registration_node started by its own launch file (default arguments: the conventional
/tracker/fiducials and /tracker/model_fiducials), the tracker bag replayed into it losslessly, every transform
compared with rbot-sim's truth within the noise bound, and every process's exit code checked after shutdown.

    launch_test tests/launch/lt_paired_registration_node.py
"""
from __future__ import annotations

import math
import pathlib
import sys
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import numpy as np
from geometry_msgs.msg import TransformStamped
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "nodes"))
from node_probe import FIXTURES, stamp_ns, tf_matrix, truth  # noqa: E402

from rbot_testing.playback import play_and_collect  # noqa: E402

TF = "/paired_registration_node/transform"


def generate_test_description():
    launch_file = PathJoinSubstitution([FindPackageShare("rbot_registration"), "launch",
                                        "paired_registration_node.launch.py"])
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file)),
                              launch_testing.actions.ReadyToTest()]), {}


class TestTrackerBag(unittest.TestCase):
    def test_every_frame_within_the_noise_bound(self):
        t = truth("tracker")["tracker"]
        frames = {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in t["frames"] if not f["dropped"]}
        model, sigma = np.array(t["model_fiducials"]), t["noise_sigma_per_axis_m"]
        got = play_and_collect(FIXTURES / "tracker", {TF: TransformStamped}, wait_for_publishers=30.0, timeout=120,
                               settle=1.0)
        tfs = got[TF]
        self.assertGreaterEqual(len(tfs), 0.97 * len(frames), got.player_output)
        # 2.5 x the 3-sigma bound of a least-squares fit at the fiducials' centroid (tests/nodes's derivation)
        c = model.mean(axis=0)
        bound = 2.5 * 3 * sigma / math.sqrt(len(model))
        for _, msg in tfs:
            self.assertEqual((msg.header.frame_id, msg.child_frame_id), ("model", "tracker"))
            E = tf_matrix(msg) @ frames[stamp_ns(msg)]  # estimated T_model_tracker @ true T_tracker_model
            self.assertLess(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c), bound)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
