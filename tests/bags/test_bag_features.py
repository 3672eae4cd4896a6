"""What ros2 bag's users asked for (issue 23), checked in-process against brute force and rosbags:

- drop counts (rosbag2 #1467): the sequence-gap counter against the gaps that were made;
- several bags at once (#1604, #1511): the merged index is a stable sort of both bags by log time;
- ``--order header`` (#1876): the schedule is the messages sorted by their deserialized ``header.stamp``;
- cropping and topic selection in ``convert`` (#1455, #1970): the output holds exactly the input's messages in
  the window and the topics, read back by ``rbot-bag info`` and by rosbags;
- a split writes the latched topics again at the start of each file (#1482), and the whole bag counts them once.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader

from rbot_bag.cli import main as bag_main
from rbot_bag.convert import OutputBag, convert
from rbot_bag.drops import TopicStats
from rbot_bag.info import bag_info
from rbot_bag.merge import open_bags
from rbot_bag.player import Player
from rbot_bag.selection import TopicFilter
from rbot_bag.storage import StreamingWriter, open_bag, qos_to_rosbags
from rbot_bag.typesupport import message_definition
from rbot_testing.context import own_node

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
RELIABLE = [qos_to_rosbags(QoSProfile(depth=10))]  # reliable, volatile


def test_lost_is_the_number_of_sequence_numbers_skipped_by_one_publisher() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        first, n = int(rng.integers(1, 1000)), int(rng.integers(2, 300))
        keep = rng.random(n) > rng.random() * 0.5
        keep[0] = keep[-1] = True  # gaps are seen between received samples only
        stats = TopicStats(late_ns=10**9)
        for seq in np.arange(first, first + n)[keep]:
            stats.seen({"publication_sequence_number": int(seq), "received_timestamp": 5, "source_timestamp": 1})
        assert stats.lost == int((~keep).sum()) and stats.received == int(keep.sum()) and stats.late == 0


def test_lost_is_unknown_once_a_second_publisher_numbers_its_samples() -> None:
    stats = TopicStats(late_ns=10)
    for seq in (1, 2, 4, 1, 5):  # 1 again: another writer
        stats.seen({"publication_sequence_number": seq, "received_timestamp": 100, "source_timestamp": 1})
    assert stats.lost is None and stats.late == 5 and stats.received == 5


def test_two_bags_merge_into_a_stable_sort_by_log_time() -> None:
    paths = [FIXTURES / "tracker", FIXTURES / "arm"]
    expected = []
    for k, path in enumerate(paths):
        with open_bag(path) as bag:
            expected += [(m.log_time, k, m.topic, m.data) for m in bag.messages()]
    expected.sort(key=lambda x: (x[0], x[1]))  # Python's sort is stable: each bag keeps its own order
    with open_bags(paths) as merged:
        got = [(e[0], merged.channel_topics[e[1]], merged.data(e)) for e in merged.entries]
        assert set(merged.topics) == {"/tracker/fiducials", "/tracker/model_fiducials", "/joint_states",
                                      "/robot_description"}
    assert got == [(t, topic, data) for t, _k, topic, data in expected]


def _shuffled_stamps_bag(path: pathlib.Path, n: int = 60) -> list[int]:
    """PoseArrays whose receive order is not their stamp order (sent over a network); returns the stamps."""
    rng = np.random.default_rng(5)
    t0 = 1_700_000_000 * 10**9
    stamps = [t0 + i * 10_000_000 + int(rng.integers(-40_000_000, 40_000_000)) for i in range(n)]
    writer = StreamingWriter(path)
    writer.open()
    msgdef, rihs01 = message_definition("geometry_msgs/msg/PoseArray")
    conn = writer.add_connection("/poses", "geometry_msgs/msg/PoseArray", msgdef=msgdef, rihs01=rihs01,
                                 offered_qos_profiles=RELIABLE)
    for i, stamp in enumerate(stamps):
        msg = PoseArray(poses=[Pose()])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
        msg.header.frame_id = f"m{i}"
        writer.write_message(conn, t0 + i * 10_000_000 + 50_000_000, stamp, serialize_message(msg))
    writer.close()
    return stamps


def test_order_header_schedules_by_the_deserialized_stamps(tmp_path: pathlib.Path) -> None:
    bag_path = tmp_path / "shuffled"
    stamps = _shuffled_stamps_bag(bag_path)
    assert stamps != sorted(stamps)
    with own_node("order_probe") as probe, open_bag(bag_path) as bag:
        by_receive = Player(probe.node, bag).schedule()
        by_header = Player(probe.node, bag, order="header").schedule()
        msgs = [deserialize_message(bag.data(e), PoseArray) for e in by_header]
        received_names = [deserialize_message(bag.data(e), PoseArray).header.frame_id for e in by_receive]
    assert received_names == [f"m{i}" for i in range(len(stamps))]
    got = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
    assert got == sorted(stamps) and [e[0] for e in by_header] == got


def _reader_messages(path: pathlib.Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


@pytest.mark.parametrize("how", ["offsets", "times"])
def test_convert_crops_and_selects_and_rosbags_reads_the_result(tmp_path: pathlib.Path, how: str) -> None:
    src = FIXTURES / "arm"
    full = _reader_messages(src)
    first = min(t for _, t, _ in full)
    lo, hi = first + 1_000_000_000, first + 2_500_000_000
    window = (["--start-offset", "1.0", "--end-offset", "2.5"] if how == "offsets" else
              ["--start-time", f"{lo // 10**9}.{lo % 10**9:09d}", "--end-time", f"{hi // 10**9}.{hi % 10**9:09d}"])
    (tmp_path / "out.yaml").write_text(f"output_bags:\n- uri: {tmp_path / 'cropped'}\n  all_topics: true\n")
    argv = ["convert", "-i", str(src), "-o", str(tmp_path / "out.yaml"), *window, "--topics", "/joint_states"]
    assert bag_main(argv) == 0
    want = [m for m in full if m[0] == "/joint_states" and lo <= m[1] <= hi]
    got = _reader_messages(tmp_path / "cropped")
    assert got == want and len(want) > 500
    info = bag_info(tmp_path / "cropped")
    assert info.counts() == {"/joint_states": len(want)} and info.recovery_note == ""
    assert info.start_ns == want[0][1] and info.end_ns == want[-1][1]


def test_a_split_writes_the_latched_topics_again_and_the_whole_bag_counts_them_once(tmp_path: pathlib.Path) -> None:
    out = OutputBag(tmp_path / "split", 0, 1.0, "none", "", TopicFilter.build([], all_topics=True), ())
    convert([FIXTURES / "arm"], [out])
    files = sorted((tmp_path / "split").glob("*.mcap"))
    assert len(files) >= 4
    with open_bag(FIXTURES / "arm") as src:
        (desc,) = [m.data for m in src.messages(["/robot_description"])]
        n_joints = src.topics["/joint_states"].count
    for f in files:  # each file alone: the description, first (a late subscriber of that file gets it)
        with AnyReader([f]) as reader:
            msgs = [(c.topic, bytes(raw)) for c, _t, raw in reader.messages()]
        assert [d for t, d in msgs if t == "/robot_description"] == [desc], f
    with open_bag(tmp_path / "split") as whole:
        assert whole.topics["/robot_description"].count == 1 and whole.topics["/joint_states"].count == n_joints
        assert whole.recovery.clean, whole.recovery.report()  # metadata.yaml's counts agree with the files
    meta = json.loads(json.dumps(bag_info(tmp_path / "split").counts()))
    assert meta == {"/joint_states": n_joints, "/robot_description": 1}
