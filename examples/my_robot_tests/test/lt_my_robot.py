"""The same check written for launch_testing, with rbot_testing's PlayBag action in the launch description.

    launch_test test/lt_my_robot.py     # in this package's folder, in a shell that has sourced your workspace

PlayBag waits until every topic of the bag has 2 subscribers, the node and this test, so the bag starts only
once the test has seen the node's output and listens on the inputs as well: no output is missed.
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

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from my_robot_data import ANSWERED, BAG, DEG, LAUNCH, MM, TRANSFORM, truth  # noqa: E402

from rbot_testing.collect import TopicCollector  # noqa: E402
from rbot_testing.compare import compare_to_truth  # noqa: E402
from rbot_testing.launch import PlayBag  # noqa: E402


def generate_test_description():
    play = PlayBag(BAG, expect=2, wait_timeout=90.0)  # the node and this test, on every topic of the bag
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(str(LAUNCH))), play,
                              launch_testing.actions.ReadyToTest()]), {"play": play}


class TestBagThroughTheStack(unittest.TestCase):
    def test_registration_follows_the_truth(self, proc_info, play):
        expected = truth()
        with TopicCollector({TRANSFORM: TransformStamped}) as got:
            got.wait_for_publishers(60.0)   # the node is up and its output reaches us
            got.add_recorded(BAG)           # now listen on the bag's topics: PlayBag's second subscriber
            got.wait_for(TRANSFORM, int(ANSWERED * len(expected)), timeout=120.0)
            proc_info.assertWaitForShutdown(process=play, timeout=60.0)
            got.spin_for(1.0)
            report = compare_to_truth(got.out[TRANSFORM], expected, deg=DEG, mm=MM, min_fraction=ANSWERED,
                                      invert=True)
        self.assertTrue(report.ok, str(report))


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    def test_the_bag_was_played(self, proc_info, play):
        launch_testing.asserts.assertExitCodes(proc_info, process=play)
