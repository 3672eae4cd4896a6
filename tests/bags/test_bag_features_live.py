"""What ros2 bag's users asked for (issue 23), over real DDS with the CLI as a user runs it:

- drop tables (rosbag2 #1467, #477, #2007): ``record --json`` and ``play --json`` count what was sent and received
  per topic, and ``info --json`` shows what the recording knew;
- ``play -i BAG1 -i BAG2`` (#1604, #1511): both bags' messages arrive, and the ``~/resume`` service works on the
  merged playback as on one bag;
- ``--loop`` with ``--start-offset`` (#1159): each pass publishes the latched model first, once;
- ``--order header`` (#1876): a subscriber receives the messages in header-stamp order;
- progress (#1762, #1976): a line with position, rate and remaining time on a terminal, nothing without one.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import select
import signal
import subprocess
import threading
import time

import pytest
from geometry_msgs.msg import PoseArray
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rbot_bag.storage import open_bag
from rbot_testing.collect import TopicCollector
from rbot_testing.context import own_node
from rbot_testing.playback import bag_cli
from rbot_testing.processes import running

pytestmark = pytest.mark.live

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
ARM, TRACKER = FIXTURES / "arm", FIXTURES / "tracker"


def _counts(path: pathlib.Path) -> dict[str, int]:
    with open_bag(path) as bag:
        return {t: i.count for t, i in bag.topics.items()}


def _json_tail(text: str) -> dict:
    """The JSON object a ``--json`` run printed last on stdout."""
    return json.loads(text[text.index("{"):])


def test_record_and_play_print_drop_tables_and_info_shows_the_recording_s(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "rec"
    with running(bag_cli("record", "-o", out, "--json", "--topics", "/joint_states", "/robot_description")) as rec:
        time.sleep(1.0)  # the recorder's node is up; the player below waits for its subscriptions
        play = subprocess.run(bag_cli("play", ARM, "--wait-for-subscribers", "1", "--json"), capture_output=True,
                              text=True, timeout=120)
        assert play.returncode == 0, play.stderr
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.describe()
        recorded = _json_tail(rec.stdout_text())
    want = _counts(ARM)
    played = _json_tail(play.stdout)
    assert {t: row["sent"] for t, row in played["topics"].items()} == want
    assert all(row["lost"] == 0 for row in played["topics"].values())  # every reliable reader acknowledged all
    rows = recorded["topics"]
    assert {t: row["written"] for t, row in rows.items()} == want
    assert {t: row["received"] for t, row in rows.items()} == want
    assert all(row["lost"] == 0 for row in rows.values()), rows  # one publisher (the player): lost is exact
    info = json.loads(subprocess.run(bag_cli("info", out, "--json"), capture_output=True, text=True,
                                     timeout=60, check=True).stdout)
    assert {t: (r["received"], r["lost"]) for t, r in info["drops"]["topics"].items()} == {
        t: (row["received"], row["lost"]) for t, row in rows.items()}
    table = subprocess.run(bag_cli("info", out), capture_output=True, text=True, timeout=60, check=True).stdout
    assert "Recorded drops" in table and re.search(r"/joint_states\s+2011\s+0\s", table), table


def _call_resume() -> None:
    from rosbag2_interfaces.srv import Resume

    with own_node("resume_client") as n:
        client = n.node.create_client(Resume, "/rbot_bag_player/resume")
        assert client.wait_for_service(timeout_sec=30), "/rbot_bag_player/resume is not offered"
        future = client.call_async(Resume.Request())
        n.executor.spin_until_future_complete(future, timeout_sec=30)
        assert future.result() is not None


def test_two_bags_play_merged_and_the_services_control_them() -> None:
    topics = {"/tracker/fiducials": PoseArray, "/tracker/model_fiducials": PoseArray, "/joint_states": JointState,
              "/robot_description": String}
    argv = bag_cli("play", "-i", TRACKER, "-i", ARM, "--start-paused", "--rate", "4", "--json")
    with TopicCollector(topics) as probe, running(argv) as player:
        probe.wait_for_publishers(60)
        probe.spin_for(1.0)
        assert probe.out["/joint_states"] == [] and probe.out["/tracker/fiducials"] == []  # paused
        _call_resume()
        assert player.wait(90) == 0, player.describe()
        probe.spin_for(2.0)
        got = {t: len(v) for t, v in probe.out.items()}
    want = {**_counts(TRACKER), **_counts(ARM)}
    assert got == want, player.describe()
    assert {t: r["sent"] for t, r in _json_tail(player.stdout_text())["topics"].items()} == want


def test_each_loop_pass_publishes_the_latched_model_first_once() -> None:
    topics = {"/tracker/fiducials": PoseArray, "/tracker/model_fiducials": PoseArray}
    argv = bag_cli("play", TRACKER, "--loop", "--start-offset", "2.0", "--rate", "4", "--wait-for-subscribers", "1")
    with TopicCollector(topics) as probe, running(argv) as player:
        probe.wait_for_publishers(60)
        probe.wait_for("/tracker/model_fiducials", 3, timeout=60)  # 3 passes at least
        player.send_signal(signal.SIGINT)
        player.wait(30)
        probe.spin_for(1.0)
        passes = int(re.search(r"(\d+) pass\(es\)", player.stdout_text()).group(1))
        order = [t for _r, t in sorted(((r, t) for t in topics for r, _m in probe.out[t]), key=lambda x: x[0])]
    models = order.count("/tracker/model_fiducials")
    assert models in (passes, passes + 1), (models, passes)  # the last pass may be cut before its first message
    assert order[0] == "/tracker/model_fiducials"  # the model is first, before any fiducials of the offset pass
    runs = "".join("m" if t == "/tracker/model_fiducials" else "f" for t in order)
    assert "mm" not in runs, runs  # once per pass: never two models in a row


def _call_seek(stamp_ns: int) -> bool:
    from rosbag2_interfaces.srv import Seek

    with own_node("seek_client") as n:
        client = n.node.create_client(Seek, "/rbot_bag_player/seek")
        assert client.wait_for_service(timeout_sec=30), "/rbot_bag_player/seek is not offered"
        request = Seek.Request()
        request.time.sec, request.time.nanosec = divmod(stamp_ns, 10**9)
        future = client.call_async(request)
        n.executor.spin_until_future_complete(future, timeout_sec=30)
        return bool(future.result() and future.result().success)


def test_a_seek_publishes_the_latched_model_again_first() -> None:
    with open_bag(TRACKER) as bag:
        start = bag.start_ns
        target = start + 3 * 10**9
        first_after = next(m for m in bag.messages(["/tracker/fiducials"]) if m.log_time >= target)
        stamp_after = _stamp_ns(deserialize_message(first_after.data, PoseArray))  # what the seek plays first
    topics = {"/tracker/fiducials": PoseArray, "/tracker/model_fiducials": PoseArray}
    argv = bag_cli("play", TRACKER, "--rate", "0.5", "--wait-for-subscribers", "1")
    with TopicCollector(topics) as probe, running(argv):
        probe.wait_for_publishers(60)
        probe.wait_for("/tracker/fiducials", 5, timeout=60)
        assert len(probe.out["/tracker/model_fiducials"]) == 1
        n_before = len(probe.out["/tracker/fiducials"])
        asked: dict[str, bool] = {}  # ask from a thread: the probe keeps taking (a KEEP_ALL reader that does not
        caller = threading.Thread(target=lambda: asked.setdefault("ok", _call_seek(target)))  # take stalls the
        caller.start()  # player's reliable writer)
        while caller.is_alive():
            probe.spin(0.02)
        assert asked.get("ok")
        probe.wait_for("/tracker/model_fiducials", 2, timeout=30)
        deadline = time.monotonic() + 30
        while not any(_stamp_ns(m) == stamp_after for _, m in probe.out["/tracker/fiducials"]):
            assert time.monotonic() < deadline, "the seek target's first message never came"
            probe.spin(0.02)
        probe.spin_for(0.5)
        models = [r for r, _ in probe.out["/tracker/model_fiducials"]]
        (seek_data,) = [r for r, m in probe.out["/tracker/fiducials"] if _stamp_ns(m) == stamp_after]
    assert n_before < len(probe.out["/tracker/fiducials"])
    assert len(models) == 2 and models[1] <= seek_data  # again, once, before the seek's first message


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_order_header_delivers_by_header_stamp(tmp_path: pathlib.Path) -> None:
    from test_bag_features import _shuffled_stamps_bag

    bag = tmp_path / "shuffled"
    stamps = _shuffled_stamps_bag(bag)
    argv = bag_cli("play", bag, "--order", "header", "--wait-for-subscribers", "1")
    with TopicCollector({"/poses": PoseArray}) as probe, running(argv) as player:
        probe.wait_for_publishers(60)
        probe.wait_for("/poses", len(stamps), timeout=60)
        player.wait(30)
    got = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in probe.messages("/poses")]
    assert got == sorted(stamps)


def test_progress_line_on_a_terminal_and_none_without(tmp_path: pathlib.Path) -> None:
    master, slave = os.openpty()
    try:
        proc = subprocess.Popen(bag_cli("play", ARM, "--rate", "2", "--disable-keyboard-controls"),
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave)
        os.close(slave)
        seen = b""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if not select.select([master], [], [], 0.5)[0]:
                if proc.poll() is not None:
                    break
                continue
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            seen += chunk
        proc.wait(timeout=30)
    finally:
        os.close(master)
    text = seen.decode(errors="replace")
    assert re.search(r"\[rbot-bag play\]\s+[\d.]+ / 4\.0 s  rate 2\.00x  remaining [\d.]+ s", text), text[-500:]
    assert "remaining 0.0 s" in text  # the last line: the end reached
    quiet = subprocess.run(bag_cli("play", ARM, "--rate", "4"), capture_output=True, text=True, timeout=60)
    assert quiet.returncode == 0 and "[rbot-bag play]" not in quiet.stderr + quiet.stdout
