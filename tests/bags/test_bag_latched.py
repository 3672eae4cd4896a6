"""Latched topics survive start offsets, seeks, loops and splits (rosbag2 #1482, #1159).

The requirement: when play starts at ``--start-offset`` (or seeks, or loops), the last message of each
transient-local topic before that point is published first, once, so a subscriber that starts later still gets
it; and every file of a split bag starts with those messages again, so it plays alone. Shown with the nodes a
user would start late: fk_node (needs the latched ``/robot_description``) and icp_node (needs the latched
``~/model`` cloud), each started after playback began at an offset past the latched message, and the second file
of a bag split by ``rbot-bag record -d`` played alone into fk_node.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2

from rbot_bag.storage import StreamingWriter, open_bag
from rbot_testing.collect import TopicCollector
from rbot_testing.playback import bag_cli, play_args
from rbot_testing.processes import NodeProcess, running

pytestmark = pytest.mark.live

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
ARM = FIXTURES / "arm"


def _node(module: str, *ros_args: str) -> NodeProcess:
    return NodeProcess([sys.executable, "-m", module, "--ros-args", *ros_args]).start()


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _ee_poses_after_late_start(player_argv: list[str], first_stamp: int) -> list[PoseStamped]:
    """Start the player, then (the latched message already behind it) fk_node; its ee_pose outputs."""
    with running(player_argv) as player, TopicCollector({"/fk_node/ee_pose": PoseStamped}) as probe:
        time.sleep(2.0)  # playback is under way: the latched message is behind it
        assert player.poll() is None, player.describe()
        fk = _node("rbot_kinematics.nodes.fk_node")
        try:
            fk.wait_for_output(r"chain base_link -> tool0", 40)  # the latched URDF reached the late node
            got = probe.wait_for("/fk_node/ee_pose", 3, timeout=40)
        finally:
            fk.stop(10.0)
        assert "Traceback" not in fk.output_text(), fk.describe()
    poses = [m for _, m in got]
    assert all(_stamp(m) >= first_stamp for m in poses), "an ee_pose from before the offset"
    return poses


def test_fk_node_started_after_the_start_offset_gets_the_robot_description() -> None:
    with open_bag(ARM) as bag:
        (t_desc,) = [e[0] for e in bag.entries if bag.channel_topics[e[1]] == "/robot_description"]
        start = bag.start_ns
    offset = 1.5
    assert t_desc < start + int(offset * 1e9)  # the description lies before the offset: only a republish sends it
    argv = play_args(ARM, rate=0.1, wait_for_subscribers=0, start_offset=offset)  # 25 s: time for a slow start
    _ee_poses_after_late_start(argv, start + int(offset * 1e9))


def _split_record(tmp_path: pathlib.Path, bag: pathlib.Path = ARM, topics: tuple[str, ...] = (
        "/joint_states", "/robot_description"), seconds: float = 1.0) -> pathlib.Path:
    """``bag`` replayed into ``rbot-bag record -d SECONDS`` (a real recorder, over DDS): a bag of several files."""
    out = tmp_path / "split"
    rec_argv = bag_cli("record", "-o", out, "-d", seconds, "--topics", *topics)
    with running(rec_argv) as rec:
        with running(play_args(bag, rate=1.0, wait_for_subscribers=1)) as player:
            assert player.wait(60) == 0, player.describe()
        time.sleep(1.0)
        rec.send_signal(2)
        assert rec.wait(30) == 0, rec.describe()
    return out


def test_each_file_of_a_split_recording_plays_alone_into_fk_node(tmp_path: pathlib.Path) -> None:
    bag = _split_record(tmp_path)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 3, files
    for f in files:  # every file holds the description once: the recorder wrote it again at its start
        with open_bag(f) as one:
            assert one.topics["/robot_description"].count == 1, f
    with open_bag(bag) as whole, AnyReader([bag]) as reader:  # the whole bag: the copies are not messages twice
        assert whole.topics["/robot_description"].count == 1
        assert whole.recovery.clean, whole.recovery.report()
        n_desc = sum(1 for c, _, _ in reader.messages() if c.topic == "/robot_description")
        assert n_desc == len(files)  # rosbags, which does not know the copies, sees one per file
    # The second file alone, into an fk_node that has never seen the description: the copy is all it gets.
    with TopicCollector({"/fk_node/ee_pose": PoseStamped}) as probe:
        fk = _node("rbot_kinematics.nodes.fk_node")
        try:
            fk.wait_for_output(r"\bready\b", 60)
            probe.wait_for_publishers(30)
            with running(bag_cli("play", files[1], "--rate", "0.25", "--wait-for-subscribers", "1")) as player:
                fk.wait_for_output(r"chain base_link -> tool0", 40)
                probe.wait_for("/fk_node/ee_pose", 3, timeout=40)
                player.wait(60)
        finally:
            fk.stop(10.0)
        assert "Traceback" not in fk.output_text(), fk.describe()


def _model_and_scans_bag(tmp_path: pathlib.Path) -> tuple[pathlib.Path, int]:
    """The depth bag's scans with its first scan as icp_node's latched ``~/model``, 2 s before the scans."""
    out = tmp_path / "icp_model"
    with open_bag(FIXTURES / "depth") as depth:
        scans = list(depth.messages())
        info = depth.topics["/camera/depth/points"]
    writer = StreamingWriter(out)
    writer.open()
    latched = [{**dict(info.qos[0]), "durability": "transient_local", "history": "keep_last", "depth": 1}]
    from rosbags.rosbag2.metadata import parse_qos

    model = writer.add_connection("/icp_node/model", info.msgtype, msgdef=info.msgdef, rihs01=info.type_hash,
                                  offered_qos_profiles=parse_qos(latched))
    scan_conn = writer.add_connection("/camera/depth/points", info.msgtype, msgdef=info.msgdef,
                                      rihs01=info.type_hash, offered_qos_profiles=parse_qos(list(info.qos)))
    t_model = scans[0].log_time - 2 * 10**9
    writer.write_message(model, t_model, t_model, scans[0].data)
    for m in scans:
        writer.write_message(scan_conn, m.log_time, m.publish_time, m.data)
    writer.close()
    return out, _stamp(deserialize_message(scans[0].data, PointCloud2))


def test_icp_node_started_after_the_start_offset_gets_its_model(tmp_path: pathlib.Path) -> None:
    bag, first_scan_stamp = _model_and_scans_bag(tmp_path)
    argv = play_args(bag, rate=0.05, wait_for_subscribers=0, start_offset=2.1)  # past the model and the 1st scan
    with running(argv) as player, TopicCollector({"/icp_node/transform": TransformStamped}) as probe:
        time.sleep(2.0)
        assert player.poll() is None, player.describe()
        icp = _node("rbot_registration.nodes.icp_node", "-r", "~/scan:=/camera/depth/points",
                    "-p", "method:=point_to_plane", "-p", "max_correspondence_distance:=0.05")
        try:
            icp.wait_for_output(r"model prepared", 60)  # the latched model reached the late node
            probe.wait_for("/icp_node/transform", 2, timeout=60)
        finally:
            icp.stop(10.0)
        assert "Traceback" not in icp.output_text(), icp.describe()
    # The model is scan 0 (T_camera_scan(0) @ X) and a later scan of the same file is T_camera_scan(k) @ X, on the
    # same pixel grid: the truth is T_model_scan = T_camera_scan(0) @ inv(T_camera_scan(k)).
    frames = {f["stamp_ns"]: f for f in json.loads((FIXTURES / "depth.truth.json").read_text())["camera"]["frames"]}
    outputs = probe.messages("/icp_node/transform")
    assert all(_stamp(m) > first_scan_stamp for m in outputs)  # nothing from before the offset
    same_scan = [m for m in outputs if frames[_stamp(m)]["scan"] == frames[first_scan_stamp]["scan"]]
    for msg in same_scan:
        frame = frames[_stamp(msg)]
        truth = np.array(frames[first_scan_stamp]["T_camera_scan"]) @ np.linalg.inv(np.array(frame["T_camera_scan"]))
        q = msg.transform.rotation
        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        t = msg.transform.translation
        assert np.linalg.norm(np.array([t.x, t.y, t.z]) - truth[:3, 3]) < 1e-2  # a decimated model: no exact pairs
        assert np.degrees(Rotation.from_matrix(R @ truth[:3, :3].T).magnitude()) < 1.0


def test_a_later_file_of_a_split_recording_plays_alone_into_icp_node(tmp_path: pathlib.Path) -> None:
    source, _first = _model_and_scans_bag(tmp_path / "src")
    bag = _split_record(tmp_path, source, ("/icp_node/model", "/camera/depth/points"), 0.5)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 3, files
    last = files[-1]  # scans only, but it starts with the model again
    with open_bag(last) as one:
        assert one.topics["/icp_node/model"].count == 1 and one.topics["/camera/depth/points"].count >= 1
    with TopicCollector({"/icp_node/transform": TransformStamped}) as probe:
        icp = _node("rbot_registration.nodes.icp_node", "-r", "~/scan:=/camera/depth/points",
                    "-p", "method:=point_to_plane", "-p", "max_correspondence_distance:=0.05")
        try:
            icp.wait_for_output(r"\bready\b", 60)
            probe.wait_for_publishers(30)
            with running(bag_cli("play", last, "--rate", "0.2", "--wait-for-subscribers", "1")) as player:
                icp.wait_for_output(r"model prepared", 60)  # from the copy at the start of this file
                probe.wait_for("/icp_node/transform", 1, timeout=60)
                player.wait(120)
        finally:
            icp.stop(10.0)
        assert "Traceback" not in icp.output_text(), icp.describe()
