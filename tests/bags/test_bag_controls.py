"""rbot-bag play over real DDS, player and subscriber in different processes: lossless as-fast-as-possible replay,
the rosbag2_interfaces services, the keyboard through a pseudo terminal, and the option errors."""

from __future__ import annotations

import os
import pathlib
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import String

from rbot_bag.storage import StreamingWriter, qos_to_rosbags
from rbot_testing.playback import bag_cli
from rbot_testing.processes import NodeProcess

pytestmark = pytest.mark.live
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RELIABLE = [qos_to_rosbags(QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))]
T0 = 1_700_000_000_000_000_000


def _cloud(i: int) -> bytes:
    pts = np.random.default_rng(i).random((120 * 160, 4), dtype=np.float32)
    fields = [PointField(name=n, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, n in enumerate("xyzw")]
    msg = PointCloud2(
        height=120, width=160, fields=fields, point_step=16, row_step=16 * 160, is_dense=True, data=pts.tobytes()
    )
    msg.header.frame_id = f"cam{i}"
    return serialize_message(msg)


def write_bag(path: pathlib.Path, topics: dict[str, tuple[str, list[bytes], float]]) -> None:
    """``{topic: (type, payloads, rate_hz)}`` into a closed bag, offered as reliable."""
    writer = StreamingWriter(path, chunk_bytes=1 << 20, flush_interval=3600)
    writer.open()
    rows = []
    for topic, (msgtype, datas, hz) in topics.items():
        conn = writer.add_connection(topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=RELIABLE)
        rows += [(T0 + int(i * 1e9 / hz), conn, d) for i, d in enumerate(datas)]
    for t, conn, d in sorted(rows, key=lambda r: r[0]):
        writer.write_message(conn, t, t, d)
    writer.close()


class RawCollector:
    """Raw (bytes) subscriptions in this process, reliable KEEP_ALL, with their own context."""

    def __init__(self, topics: dict[str, type]) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("raw_collector", context=self.context)
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in topics.items():
            self.node.create_subscription(cls, topic, lambda d, t=topic: self.got[t].append(bytes(d)), qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, done, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.mark.slow
def test_as_fast_as_possible_is_lossless_across_processes(tmp_path) -> None:
    joints = [
        serialize_message(JointState(name=["a", "b", "c"], position=[i * 1e-3, -i * 1e-3, float(i)]))
        for i in range(10_000)
    ]
    clouds = [_cloud(i) for i in range(40)]
    bag = tmp_path / "fixture"
    write_bag(
        bag,
        {
            "/joint_states": ("sensor_msgs/msg/JointState", joints, 1000.0),
            "/cloud": ("sensor_msgs/msg/PointCloud2", clouds, 4.0),
        },
    )
    collector = RawCollector({"/joint_states": JointState, "/cloud": PointCloud2})
    player = NodeProcess(bag_cli("play", bag, "--as-fast-as-possible", "--wait-for-subscribers", "1"), name="player")
    try:
        player.start()
        collector.spin_until(lambda: player.poll() is not None, timeout=240)
        collector.spin_until(
            lambda: len(collector.got["/joint_states"]) >= len(joints) and len(collector.got["/cloud"]) >= len(clouds),
            timeout=20,
        )
    finally:
        player.stop()
        collector.close()
    assert player.poll() == 0, player.describe()
    assert len(collector.got["/joint_states"]) == 10_000, player.stdout_text()
    assert collector.got["/joint_states"] == joints  # every message, byte-identical, in order
    assert collector.got["/cloud"] == clouds


class _Services:
    """The player's services: every client made at once, so that they are discovered together, and reused."""

    def __init__(self, node, executor, types: dict) -> None:
        self.executor = executor
        self.clients = {name: node.create_client(t, f"/rbot_bag_player/{name}") for name, t in types.items()}

    def call(self, name: str, request, idempotent: bool = False, timeout: float = 15.0):
        """The response to ``request``. Discovery is asymmetric: until the player has matched our response reader,
        an answer can be lost. A query that changes nothing is asked again after 2 s; a command is sent once."""
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=timeout), name
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            attempt_end = min(deadline, time.monotonic() + (2.0 if idempotent else timeout))
            while not future.done() and time.monotonic() < attempt_end:
                self.executor.spin_once(timeout_sec=0.02)
            if future.done() or not idempotent or time.monotonic() >= deadline:
                break
            client.remove_pending_request(future)
        assert future.done(), f"{name} did not answer"
        return future.result()


def test_services_pause_play_next_burst_seek_rate_over_dds(tmp_path) -> None:
    from rosbag2_interfaces.srv import Burst, GetRate, IsPaused, PlayNext, Resume, Seek, SetRate

    bag = tmp_path / "numbers"
    texts = [f"n {i}" for i in range(60)]
    write_bag(bag, {"/numbers": ("std_msgs/msg/String", [serialize_message(String(data=t)) for t in texts], 20.0)})
    collector = RawCollector({"/numbers": String})
    node, ex = collector.node, collector.executor
    player = NodeProcess(bag_cli("play", bag, "--start-paused", "--wait-for-subscribers", "1"), name="player")
    try:
        player.start()
        srv = _Services(node, ex, {"is_paused": IsPaused, "play_next": PlayNext, "burst": Burst, "set_rate": SetRate,
                                   "get_rate": GetRate, "seek": Seek, "resume": Resume})
        assert srv.call("is_paused", IsPaused.Request(), idempotent=True).paused
        time.sleep(0.5)
        collector.spin_until(lambda: False, 0.3)
        assert collector.got["/numbers"] == []  # paused: nothing yet
        assert srv.call("play_next", PlayNext.Request()).success
        assert srv.call("burst", Burst.Request(num_messages=3)).actually_burst == 3
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 4, 10)
        assert not srv.call("set_rate", SetRate.Request(rate=-1.0)).success
        assert srv.call("set_rate", SetRate.Request(rate=4.0)).success
        assert srv.call("get_rate", GetRate.Request(), idempotent=True).rate == 4.0
        seek = Seek.Request()
        seek.time.sec, seek.time.nanosec = divmod(T0 + 40 * 50_000_000, 10**9)  # message 40
        assert srv.call("seek", seek).success
        srv.call("resume", Resume.Request())
        collector.spin_until(lambda: player.poll() is not None, 30)
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 24, 5)
    finally:
        player.stop()
        collector.close()
    from rclpy.serialization import deserialize_message

    got = [deserialize_message(d, String).data for d in collector.got["/numbers"]]
    assert got == texts[:4] + texts[40:], player.describe()
    assert player.poll() == 0


def test_keyboard_through_a_pseudo_terminal(tmp_path) -> None:
    import subprocess

    bag = tmp_path / "numbers"
    texts = [f"k {i}" for i in range(30)]
    write_bag(bag, {"/numbers": ("std_msgs/msg/String", [serialize_message(String(data=t)) for t in texts], 50.0)})
    collector = RawCollector({"/numbers": String})
    master, slave = os.openpty()
    out = tmp_path / "player.out"
    with open(out, "wb") as fh:
        proc = subprocess.Popen(
            bag_cli("play", bag, "--start-paused", "--wait-for-subscribers", "1"),
            stdin=slave,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    os.close(slave)
    try:
        collector.spin_until(
            lambda: b"keyboard controls" in out.read_bytes() and collector.node.count_publishers("/numbers") > 0, 30
        )
        time.sleep(1.0)  # the player waits for our subscription, then its settle time
        collector.spin_until(lambda: False, 0.5)
        assert collector.got["/numbers"] == []
        os.write(master, b"\x1b[C")  # right arrow: play next
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 1, 10)
        os.write(master, b"\x1b[A")  # up arrow: rate x1.1
        collector.spin_until(lambda: b"rate 1.100" in out.read_bytes(), 10)
        assert len(collector.got["/numbers"]) == 1
        os.write(master, b" ")  # space: resume
        collector.spin_until(lambda: proc.poll() is not None, 30)
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 30, 5)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        os.close(master)
        collector.close()
    text = out.read_bytes().decode(errors="replace")
    assert proc.returncode == 0, text
    assert "play next" in text and "rate 1.100" in text and "resumed" in text
    from rclpy.serialization import deserialize_message

    assert [deserialize_message(d, String).data for d in collector.got["/numbers"]] == texts


@pytest.mark.parametrize(
    "args,message",
    [
        (["--topics", "/nope"], "the bag has no topic /nope"),
        (["--start-offset", "1000"], "nothing to play"),
        (["--exclude-regex", ".*"], "is selected"),
    ],
)
def test_unknown_topic_or_empty_selection_is_an_error(args, message) -> None:
    import subprocess
    import sys

    fixture = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags" / "tracker"
    proc = subprocess.run(
        [sys.executable, "-m", "rbot_bag.cli", "play", str(fixture), *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_playback_duration_read_ahead_and_loop(tmp_path) -> None:
    import signal

    from rclpy.serialization import deserialize_message

    bag = tmp_path / "numbers"
    texts = [f"d {i}" for i in range(40)]
    write_bag(bag, {"/numbers": ("std_msgs/msg/String", [serialize_message(String(data=t)) for t in texts], 20.0)})
    collector = RawCollector({"/numbers": String})
    player = looper = None
    try:
        argv = bag_cli("play", bag, "--playback-duration", "1.0", "--read-ahead-queue-size", "3",
                       "--start-offset", "0.5", "--rate", "4", "--wait-for-subscribers", "1")
        player = NodeProcess(argv, name="player").start()
        collector.spin_until(lambda: player.poll() is not None, 60)
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 21, 3)
        assert player.poll() == 0, player.describe()
        # bag time 0.5 s .. 1.5 s at 20 Hz: messages 10..30 inclusive
        assert [deserialize_message(d, String).data for d in collector.got["/numbers"]] == texts[10:31]
        collector.got["/numbers"].clear()
        looper = NodeProcess(bag_cli("play", bag, "--loop", "--rate", "20", "--wait-for-subscribers", "1"),
                             name="looper").start()
        collector.spin_until(lambda: len(collector.got["/numbers"]) >= 100, 60)
        looper.send_signal(signal.SIGINT)
        assert looper.wait(timeout=30) == 0, looper.describe()
    finally:
        for proc in (player, looper):
            if proc is not None:
                proc.stop()
        collector.close()
    import re

    got = [deserialize_message(d, String).data for d in collector.got["/numbers"]]
    assert got[:100] == (texts * 3)[:100]
    passes = re.search(r"(\d+) pass\(es\)", looper.stdout_text())
    assert passes and int(passes.group(1)) >= 2, looper.stdout_text()
