"""The stack of launch/my_robot.launch.py, tested at the topic level with plain pytest and rbot_testing's fixtures.

    python -m pytest            # in this package's folder, in a shell that has sourced your workspace

The kit's plugin gives the session a ROS_DOMAIN_ID of its own, so this run never meets another one on the host.
"""
from __future__ import annotations

import pytest
from geometry_msgs.msg import TransformStamped
from my_robot_data import ANSWERED, BAG, DEG, FIDUCIALS, LAUNCH, MM, MODEL, TRANSFORM, truth

from rbot_testing.compare import compare_to_truth

pytestmark = pytest.mark.live


def test_registration_follows_the_truth(ros_process, topic_collector, bag_player):
    ros_process(["ros2", "launch", str(LAUNCH)])          # stopped (Ctrl-C, then kill) after the test
    topic_collector.add(TRANSFORM, TransformStamped)
    topic_collector.wait_for_publishers(60.0)             # the node is up and its output reaches us
    bag_player.play(BAG, expect={FIDUCIALS: 1, MODEL: 1},  # starts once the node listens on both inputs
                    timeout=120.0, spin=topic_collector.spin)
    topic_collector.spin_for(1.0)                         # the last outputs
    report = compare_to_truth(topic_collector.out[TRANSFORM], truth(), deg=DEG, mm=MM, min_fraction=ANSWERED,
                              invert=True)
    assert report.ok, report
