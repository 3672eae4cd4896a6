"""Bag files on disk (no DDS): the recorded fixtures read the same with rosbags' AnyReader and the mcap
library as with our reader; info counts; recovery of truncated and killed bags; the fixtures' ground truth."""

from __future__ import annotations

import json
import pathlib
import shutil

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from rbot_bag.convert import reindex
from rbot_bag.info import bag_info, format_info
from rbot_bag.storage import open_bag
from rbot_bag.typesupport import message_class

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
CLOSED = ["tracker", "depth", "arm"]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _anyreader_raw(bag: pathlib.Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn, timestamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((timestamp, bytes(raw)))
    return out


def _ours_raw(bag: pathlib.Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open_bag(bag) as contents:
        for m in contents.messages():
            out.setdefault(m.topic, []).append((m.log_time, m.data))
    return out


@pytest.mark.parametrize("name", CLOSED)
def test_recorded_bag_reads_identically_with_anyreader(name: str) -> None:
    bag = FIXTURES / name
    theirs, ours = _anyreader_raw(bag), _ours_raw(bag)
    assert set(theirs) == set(ours)
    for topic in theirs:
        assert len(theirs[topic]) == len(ours[topic]), topic
        assert theirs[topic] == ours[topic], topic  # same log times, same bytes, same order


@pytest.mark.parametrize("name", CLOSED)
def test_recorded_bag_reads_with_mcap_library_and_decodes(name: str) -> None:
    bag = FIXTURES / name
    ours = _ours_raw(bag)
    seen: dict[str, list[bytes]] = {}
    with open(next(bag.glob("*.mcap")), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None  # a closed, indexed file
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            seen.setdefault(channel.topic, []).append(message.data)
            if len(seen[channel.topic]) <= 3:  # mcap_ros2's decoder and rclpy agree on the content
                ours_msg = deserialize_message(message.data, message_class(schema.name))
                if schema.name == "sensor_msgs/msg/JointState":
                    assert list(decoded.name) == list(ours_msg.name)
                    np.testing.assert_array_equal(decoded.position, ours_msg.position)
                elif schema.name == "geometry_msgs/msg/PoseArray":
                    assert [p.position.x for p in decoded.poses] == [p.position.x for p in ours_msg.poses]
                elif schema.name == "sensor_msgs/msg/PointCloud2":
                    assert (decoded.height, decoded.width) == (ours_msg.height, ours_msg.width)
                    assert bytes(decoded.data) == bytes(ours_msg.data)
                elif schema.name == "std_msgs/msg/String":
                    assert decoded.data == ours_msg.data
    assert {t: len(v) for t, v in seen.items()} == {t: len(v) for t, v in ours.items()}
    for topic, datas in seen.items():
        assert datas == [d for _, d in ours[topic]], topic
    assert sum(summary.statistics.channel_message_counts.values()) == sum(len(v) for v in ours.values())


@pytest.mark.parametrize("name", CLOSED + ["killed"])
def test_info_counts_match_independent_readers(name: str) -> None:
    bag = FIXTURES / name
    info = bag_info(bag)
    if name == "killed":
        # AnyReader cannot open a killed bag; count its messages with the mcap library's stream reader.
        counts: dict[str, int] = {}
        channels: dict[int, str] = {}
        with open(next(bag.glob("*.mcap")), "rb") as fh:
            try:
                for record in StreamReader(fh, skip_magic=False).records:
                    if type(record).__name__ == "Channel":
                        channels[record.id] = record.topic
                    elif type(record).__name__ == "Message":
                        counts[channels[record.channel_id]] = counts.get(channels[record.channel_id], 0) + 1
            except (McapError, EOFError, ValueError):
                pass  # the end of a killed file
        expected = counts
        assert "not closed" in info.recovery_note and "metadata.yaml: missing" in info.recovery_note
    else:
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            expected = {c.topic: c.msgcount for c in reader.connections}
            assert info.start_ns == reader.start_time
            assert info.end_ns == reader.end_time - 1  # rosbags' end_time is exclusive
        assert info.recovery_note == ""
    assert info.counts() == expected
    text = format_info(info)
    for topic, n in expected.items():
        assert topic in text and f"count: {n}" in text


def _stream_messages(path: pathlib.Path) -> list[bytes]:
    """Messages of a (possibly cut) mcap as the mcap library's StreamReader yields them before failing."""
    out = []
    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh).records:
                if type(record).__name__ == "Message":
                    out.append(record.data)
        except Exception:  # noqa: BLE001 - whatever the library raises at the cut
            pass
    return out


def test_truncated_at_any_byte_recovers_every_complete_chunk(tmp_path: pathlib.Path) -> None:
    src = FIXTURES / "arm"
    mcap = next(src.glob("*.mcap"))
    data = mcap.read_bytes()
    with open_bag(src) as full:
        all_msgs = [m.data for m in full.messages()]
    rng = np.random.default_rng(0)
    cuts = sorted(set(rng.integers(9, len(data), 25).tolist()) | {len(data) - 1, len(data) // 2})
    for cut in cuts:
        bag = tmp_path / f"cut{cut}"
        bag.mkdir()
        (bag / mcap.name).write_bytes(data[:cut])
        with open_bag(bag) as recovered:
            got = [m.data for m in recovered.messages()]
            assert recovered.recovery.truncated
            assert "metadata.yaml: missing" in recovered.recovery.report()
        # exactly what the mcap library can read before the cut, and a prefix of the full recording
        assert got == _stream_messages(bag / mcap.name)[: len(got)]
        assert len(got) == len(_stream_messages(bag / mcap.name)), cut
        assert got == all_msgs[: len(got)]


def test_killed_fixture_is_a_contiguous_run_of_the_ground_truth() -> None:
    truth = json.loads((FIXTURES / "killed.truth.json").read_text())
    with open_bag(FIXTURES / "killed") as bag:
        assert bag.recovery.truncated
        stamps = []
        for m in bag.messages(["/joint_states"]):
            msg = deserialize_message(m.data, message_class("sensor_msgs/msg/JointState"))
            stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    published = [m["stamp_ns"] for m in truth["arm"]["messages"]]
    assert len(stamps) > 500 and len(stamps) < len(published)  # killed mid-run
    first = published.index(stamps[0])
    assert stamps == published[first : first + len(stamps)]  # nothing lost before the kill, nothing corrupted


def test_reindex_makes_a_killed_bag_readable_by_anyreader(tmp_path: pathlib.Path) -> None:
    bag = tmp_path / "killed"
    shutil.copytree(FIXTURES / "killed", bag)
    before = _ours_raw(bag)
    reindex(bag)
    assert _anyreader_raw(bag) == before
    assert bag_info(bag).recovery_note == ""


def test_partial_metadata_is_reported_and_mcap_used(tmp_path: pathlib.Path) -> None:
    bag = tmp_path / "tracker"
    shutil.copytree(FIXTURES / "tracker", bag)
    text = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(text[: len(text) // 2])
    info = bag_info(bag)
    assert "metadata.yaml: unreadable or partial" in info.recovery_note
    assert info.counts() == bag_info(FIXTURES / "tracker").counts()


# ------------------------------------------------------------------------------------------ fixture truth
def _decode(bag: pathlib.Path, topic: str) -> list:
    with open_bag(bag, topics=[topic]) as contents:
        cls = message_class(contents.topics[topic].msgtype)
        return [deserialize_message(m.data, cls) for m in contents.messages()]


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_tracker_fixture_matches_truth_with_quarter_mm_noise() -> None:
    truth = json.loads((FIXTURES / "tracker.truth.json").read_text())["tracker"]
    model = np.array(truth["model_fiducials"])
    frames = {f["stamp_ns"]: f for f in truth["frames"]}
    msgs = _decode(FIXTURES / "tracker", "/tracker/fiducials")
    published = [f for f in truth["frames"] if not f["dropped"]]
    assert len(msgs) == len(published) and any(f["dropped"] for f in truth["frames"])
    assert 6 <= len(model) <= 8
    residuals = []
    for msg in msgs:
        T = np.array(frames[_stamp(msg)]["T_tracker_model"])
        measured = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
        residuals.append(measured - (model @ T[:3, :3].T + T[:3, 3]))
    sigma = np.std(np.concatenate(residuals))
    assert 0.00022 < sigma < 0.00028
    (latched,) = _decode(FIXTURES / "tracker", "/tracker/model_fiducials")
    np.testing.assert_allclose([[p.position.x, p.position.y, p.position.z] for p in latched.poses], model)


def test_arm_fixture_order_and_missing_joints_follow_truth() -> None:
    truth = json.loads((FIXTURES / "arm.truth.json").read_text())["arm"]
    msgs = _decode(FIXTURES / "arm", "/joint_states")
    assert len(msgs) == len(truth["messages"])
    names = truth["names"]
    assert names != sorted(names) and len(names) == 6
    for k, (msg, want) in enumerate(zip(msgs, truth["messages"])):
        assert _stamp(msg) == want["stamp_ns"]
        expected_names = [n for n in names if n != want["missing"]]
        assert list(msg.name) == expected_names
        assert (want["missing"] is not None) == ((k + 1) % 50 == 0)
        np.testing.assert_array_equal(msg.position, want["position"])
    (desc,) = _decode(FIXTURES / "arm", "/robot_description")
    assert "shoulder_pan_joint" in desc.data and "<robot" in desc.data


def test_depth_fixture_is_the_decimated_scan_moved_by_the_truth(data_dir: pathlib.Path) -> None:
    from pypcd4 import PointCloud  # an independent PCD reader

    truth = json.loads((FIXTURES / "depth.truth.json").read_text())["camera"]
    msgs = _decode(FIXTURES / "depth", "/camera/depth/points")
    assert len(msgs) == len(truth["frames"]) >= 10
    d = truth["decimation"]
    scans = {}
    for frame, msg in zip(truth["frames"], msgs):
        assert (msg.height, msg.width) == tuple(truth["organized_shape"]) == (480 // d, 640 // d)
        if frame["scan"] not in scans:
            pc = PointCloud.from_path(data_dir / frame["scan"]).numpy(("x", "y", "z"))
            scans[frame["scan"]] = pc.reshape(480, 640, 3)[::d, ::d].reshape(-1, 3)
        scan = scans[frame["scan"]]
        T = np.array(frame["T_camera_scan"])
        expected = scan @ T[:3, :3].T + T[:3, 3]
        arr = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, msg.point_step // 4)[:, :3]
        nan = np.isnan(expected).any(axis=1)
        assert nan.any() and np.array_equal(np.isnan(arr).any(axis=1), nan)
        np.testing.assert_allclose(arr[~nan], expected[~nan], atol=2e-6)
