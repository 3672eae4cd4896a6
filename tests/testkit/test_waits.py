"""The kit's waits over real DDS: a planted missing subscriber fails naming the topic (and only it) with how many it
had, a timeout fires when it should, a bag plays losslessly into subscribers collected with the QoS it recorded
(message counts from rosbags' reader, not ours), and ``isolated_domain`` moves a test to a domain of its own."""
from __future__ import annotations

import os
import pathlib
import time

import pytest
from geometry_msgs.msg import PoseArray
from rosbags.highlevel import AnyReader

from rbot_testing.collect import TopicCollector, recorded_qos
from rbot_testing.graph import GraphWaitError

pytestmark = pytest.mark.live

TRACKER = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags" / "tracker"
FIDUCIALS, MODEL = "/tracker/fiducials", "/tracker/model_fiducials"


def _counts(bag: pathlib.Path) -> dict[str, int]:
    with AnyReader([bag]) as reader:
        out: dict[str, int] = {}
        for conn, _, _ in reader.messages():
            out[conn.topic] = out.get(conn.topic, 0) + 1
    return out


def test_a_missing_subscriber_is_named(bag_player):
    with TopicCollector({MODEL: PoseArray}, qos=recorded_qos(TRACKER, MODEL)):  # the model topic is listened to
        start = time.monotonic()
        with pytest.raises(GraphWaitError) as err:
            bag_player.play(TRACKER, expect=1, wait_timeout=6.0, timeout=30)
        took = time.monotonic() - start
    assert err.value.missing == {FIDUCIALS: (0, 1)}, err.value
    assert f"{FIDUCIALS} has 0 of 1" in str(err.value) and MODEL not in str(err.value).split(";")[0]
    assert took < 20, f"a 6 s wait took {took:.1f} s"


def test_a_per_topic_count_is_waited_for_and_named(bag_player):
    with TopicCollector({FIDUCIALS: PoseArray, MODEL: PoseArray},
                        qos={FIDUCIALS: recorded_qos(TRACKER, FIDUCIALS), MODEL: recorded_qos(TRACKER, MODEL)}):
        with pytest.raises(GraphWaitError, match=f"{FIDUCIALS} has 1 of 2") as err:
            bag_player.play(TRACKER, expect={FIDUCIALS: 2}, wait_timeout=1.5, timeout=30)
    assert err.value.missing == {FIDUCIALS: (1, 2)}
    with pytest.raises(ValueError, match="/not/played"):
        bag_player.play(TRACKER, expect={"/not/played": 1}, timeout=5)


def test_a_collector_wait_times_out_naming_the_topic(topic_collector):
    topic_collector.add("/rbot_testing/silent", PoseArray)
    start = time.monotonic()
    with pytest.raises(GraphWaitError, match="/rbot_testing/silent has 0 of 1"):
        topic_collector.wait_for_publishers(0.5)
    with pytest.raises(GraphWaitError, match="too few messages received: /rbot_testing/silent has 0 of 3"):
        topic_collector.wait_for("/rbot_testing/silent", 3, timeout=0.5)
    assert time.monotonic() - start < 5


def test_playback_outlasting_its_timeout_is_stopped(bag_player, topic_collector):
    for topic in (FIDUCIALS, MODEL):
        topic_collector.add(topic, PoseArray, qos=recorded_qos(TRACKER, topic))
    start = time.monotonic()
    with pytest.raises(TimeoutError, match="took longer than 3.0 s"):  # the bag lasts 5 s
        bag_player.play(TRACKER, timeout=3.0, spin=topic_collector.spin)
    assert time.monotonic() - start < 12
    assert bag_player.process.poll() is not None, "the player was left running"


def test_a_bag_plays_losslessly_with_the_recorded_qos(bag_player, topic_collector):
    want = _counts(TRACKER)
    for topic in want:
        topic_collector.add(topic, PoseArray, qos=recorded_qos(TRACKER, topic))
    summary = bag_player.play(TRACKER, rate=4.0, timeout=60, spin=topic_collector.spin)
    topic_collector.spin_for(0.5)
    assert {t: len(topic_collector.out[t]) for t in want} == want, summary


def test_isolated_domain_is_the_tests_own(isolated_domain, ros_domain):
    assert isolated_domain != ros_domain
    assert os.environ["ROS_DOMAIN_ID"] == str(isolated_domain)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    with TopicCollector({"/x": PoseArray}) as c:  # a context made now uses it
        assert c.node.get_fully_qualified_name() and c.context.get_domain_id() == isolated_domain
