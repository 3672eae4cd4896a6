"""rbot-bag over real DDS: record → play → record round trips, kill -9, SIGTERM, unknown types, play options.

Every child process runs under ``running``/``NodeProcess`` (SIGINT then SIGKILL on exit, stderr in failures);
every wait is bounded.
"""

from __future__ import annotations

import os
import pathlib
import re
import signal
import sys
import time

import pytest
from geometry_msgs.msg import PoseArray
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rbot_bag.storage import StreamingWriter, open_bag
from rbot_testing.playback import bag_cli, play_and_collect, play_args
from rbot_testing.processes import NodeProcess, running

pytestmark = pytest.mark.live

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
PUBLISHER = pathlib.Path(__file__).with_name("numbered_publisher.py")


def _raw_by_topic(bag: pathlib.Path) -> dict[str, list[bytes]]:
    with open_bag(bag) as contents:
        out: dict[str, list[bytes]] = {t: [] for t in contents.topics}
        for m in contents.messages():
            out[m.topic].append(m.data)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["arm", "tracker", "depth"])
def test_record_play_record_keeps_every_byte(name: str, tmp_path: pathlib.Path) -> None:
    src = FIXTURES / name
    original = _raw_by_topic(src)
    out = tmp_path / "again"
    with running(bag_cli("record", "-o", out, "--topics", *original)) as recorder:
        player = NodeProcess(play_args(src, wait_for_subscribers=1, wait_timeout=60), name="player").start()
        try:
            assert player.wait(timeout=90) == 0, player.describe()
        finally:
            player.stop()
        recorder.wait_for_output(r"recording", timeout=5)
        # No wait for the tail: the player exits once its reliable samples are acknowledged, i.e. held by the
        # recorder's readers, and the recorder takes what they hold when it stops.
    assert recorder.poll() == 0, recorder.describe()
    again = _raw_by_topic(out)
    assert {t: len(v) for t, v in again.items()} == {t: len(v) for t, v in original.items()}
    for topic in original:
        assert again[topic] == original[topic], topic
    assert "timing error vs schedule: p50" in player.stdout_text()


def test_sigterm_closes_the_bag_cleanly(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "bag"
    with running([sys.executable, str(PUBLISHER), "200", "500"]) as pub:
        recorder = NodeProcess(
            bag_cli("record", "-o", out, "--topics", "/numbers", "/latched"), name="recorder"
        ).start()
        try:
            pub.wait_for_output("done", timeout=60)
            time.sleep(0.5)
            recorder.send_signal(signal.SIGTERM)
            assert recorder.wait(timeout=20) == 0, recorder.describe()
        finally:
            recorder.stop()
    assert (out / "metadata.yaml").is_file()
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {"/numbers": 200, "/latched": 1}


def test_kill_9_keeps_every_flushed_message_and_it_plays(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "killed"
    recorder = NodeProcess(
        bag_cli("record", "-o", out, "--topics", "/numbers", "/latched", "--progress"), name="recorder"
    ).start()
    try:
        with running([sys.executable, str(PUBLISHER), "0", "500"]):
            deadline = time.monotonic() + 60
            flushed = 0
            while flushed < 400:
                if time.monotonic() > deadline or recorder.poll() is not None:
                    pytest.fail(f"recorder made no progress:\n{recorder.describe()}")
                found = re.findall(r"flushed (\d+)", recorder.stderr_text())
                flushed = int(found[-1]) if found else 0
                time.sleep(0.05)
            os.kill(recorder.pid, signal.SIGKILL)
            recorder.popen.wait(timeout=10)
    finally:
        recorder.stop()
    assert recorder.poll() == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()
    with open_bag(out) as bag:
        assert bag.recovery.truncated
        numbers = [m.data for m in bag.messages(["/numbers"])]
    from rclpy.serialization import deserialize_message

    texts = [deserialize_message(d, String).data for d in numbers]
    # everything the recorder reported as written is there, in order, with nothing corrupted or missing
    assert len(texts) >= flushed - 1  # the "/latched" message is in the flushed count too
    assert texts == [f"n {i}" for i in range(len(texts))]

    got = play_and_collect(out, {"/numbers": String, "/latched": String}, rate=4.0, timeout=60, wait_for_publishers=0.5)
    assert [m.data for _, m in got["/numbers"]] == texts, got.player_output
    assert [m.data for _, m in got["/latched"]] == ["latched hello"]
    assert "not closed" in got.player_output


def test_killed_fixture_plays_everything_it_holds() -> None:
    bag = FIXTURES / "killed"
    with open_bag(bag) as contents:
        want = {t: i.count for t, i in contents.topics.items()}
    got = play_and_collect(
        bag,
        {
            "/joint_states": JointState,
            "/tracker/fiducials": PoseArray,
            "/tracker/model_fiducials": PoseArray,
            "/robot_description": String,
        },
        rate=2.0,
        timeout=90,
        wait_for_publishers=0.5,
    )
    assert {t: len(v) for t, v in got.items()} == want, got.player_output


def test_unimportable_type_is_skipped_with_one_warning(tmp_path: pathlib.Path) -> None:
    shadow = tmp_path / "shadow" / "shape_msgs"  # hides the real shape_msgs from the recorder only
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("")
    env = {"PYTHONPATH": os.pathsep.join([str(shadow.parent), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "bag"
    with running([sys.executable, str(PUBLISHER), "300", "200", "--unknown"]) as pub:
        recorder = NodeProcess(
            bag_cli("record", "-o", out, "--all", "--stop-after", "4"), env=env, name="recorder"
        ).start()
        try:
            assert recorder.wait(timeout=60) == 0, recorder.describe()
        finally:
            recorder.stop()
        pub.wait_for_output("done", timeout=30)
    log = recorder.stderr_text()
    assert log.count("skipping /unknown_type") == 1, log
    assert "shape_msgs/msg/Mesh" in log
    with open_bag(out) as bag:
        assert "/unknown_type" not in bag.topics
        assert bag.topics["/numbers"].count > 0


def test_player_skips_a_type_it_cannot_import(tmp_path: pathlib.Path) -> None:
    bag = tmp_path / "bag"
    writer = StreamingWriter(bag)
    writer.open()
    fake = writer.add_connection("/fake", "nowhere_msgs/msg/Nope", msgdef="int32 x\n", rihs01="RIHS01_" + "1" * 64)
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from rbot_bag.storage import qos_to_rosbags

    # offered reliable: five best-effort samples sent the moment the reader matched can be lost on a loaded host
    reliable = [qos_to_rosbags(QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))]
    real = writer.add_connection(
        "/real", "std_msgs/msg/String", typestore=get_typestore(Stores.ROS2_JAZZY), offered_qos_profiles=reliable
    )
    from rclpy.serialization import serialize_message

    for i in range(5):
        writer.write_message(fake, 1_000_000 * i + 1, 0, b"\x00\x01\x00\x00\x07\x00\x00\x00")
        writer.write_message(real, 1_000_000 * i + 2, 0, serialize_message(String(data=str(i))))
    writer.close()
    got = play_and_collect(bag, {"/real": String}, timeout=60, wait_for_publishers=0.5)
    assert [m.data for _, m in got["/real"]] == ["0", "1", "2", "3", "4"]
    assert "skipped /fake (nowhere_msgs/msg/Nope" in got.player_output


def test_remap_topics_clock_and_latched_model(tmp_path: pathlib.Path) -> None:
    bag = FIXTURES / "tracker"
    with open_bag(bag) as contents:
        n, start, end = contents.topics["/tracker/fiducials"].count, contents.start_ns, contents.end_ns
    got = play_and_collect(
        bag,
        {"/remapped": PoseArray, "/clock": Clock, "/tracker/model_fiducials": PoseArray},
        remap={"/tracker/fiducials": "/remapped"},
        clock_hz=50.0,
        rate=2.0,
        timeout=60,
        wait_for_publishers=0.5,
    )
    assert len(got["/remapped"]) == n, got.player_output
    assert len(got["/tracker/model_fiducials"]) == 1
    clocks = [c.clock.sec * 10**9 + c.clock.nanosec for _, c in got["/clock"]]
    assert len(clocks) >= 10
    assert all(start <= c <= end + 200_000_000 for c in clocks)
    assert clocks == sorted(clocks)

    only = play_and_collect(
        bag,
        {"/tracker/fiducials": PoseArray, "/tracker/model_fiducials": PoseArray},
        topics=["/tracker/model_fiducials"],
        timeout=60,
        wait_for_publishers=0.5,
    )
    assert len(only["/tracker/fiducials"]) == 0 and len(only["/tracker/model_fiducials"]) == 1


def test_latched_topic_reaches_a_late_subscriber() -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    argv = play_args(FIXTURES / "tracker", rate=0.5, wait_for_subscribers=0)
    with running(argv) as player:
        time.sleep(3.0)  # the model was published at the start of playback, before we subscribe
        assert player.poll() is None
        context = Context()
        rclpy.init(context=context)
        try:
            node = rclpy.create_node("late_joiner", context=context)
            got = []
            qos = QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            )
            node.create_subscription(PoseArray, "/tracker/model_fiducials", got.append, qos)
            executor = rclpy.executors.SingleThreadedExecutor(context=context)
            executor.add_node(node)
            deadline = time.monotonic() + 15
            while not got and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            executor.shutdown()
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
    assert len(got) == 1 and len(got[0].poses) >= 6


def test_qos_override_file_changes_the_offered_profile(tmp_path: pathlib.Path) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from rbot_bag.player import Player, load_qos_overrides

    path = tmp_path / "qos.yaml"
    path.write_text("/tracker/fiducials:\n  reliability: best_effort\n  depth: 7\n")
    context = Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("qos_probe", context=context)
        with open_bag(FIXTURES / "tracker") as bag:
            player = Player(node, bag, qos_overrides=load_qos_overrides(path))
            fid = player.publishers["/tracker/fiducials"].qos_profile
            model = player.publishers["/tracker/model_fiducials"].qos_profile
        assert fid.reliability == ReliabilityPolicy.BEST_EFFORT and fid.depth == 7
        assert model.durability == DurabilityPolicy.TRANSIENT_LOCAL and model.depth == 1  # recorded, latched
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
