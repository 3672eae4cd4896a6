"""Restarts (issue 13 §6): each node is killed with SIGKILL in the middle of a stream and started again; it must
take its latched input again (robot_description, the fiducial model, the ICP model: still held by their
transient-local publisher) and answer the stream within 2 s of printing ``ready``, with the right answer.

The answers are checked against what was drawn here (pinocchio's FK for the arm, a known motion for the two
registrations), as the fuzz harness does.
"""
from __future__ import annotations

import math
import os
import pathlib
import sys
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TransformStamped
from harness import LiveNodes, make_scene
from node_probe import pose_matrix, stamp_ns, tf_matrix
from restart_bounds import answer_bound
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2
from strategies import _xyz_cloud

from rbot_testing.processes import NodeProcess

pytestmark = [pytest.mark.live, pytest.mark.full]

LATCHED = {"fk_node": ("/robot_description", "std_msgs.msg/String"),
           "paired_registration_node": ("/paired_registration_node/model", "geometry_msgs.msg/PoseArray"),
           "icp_node": ("/icp_node/model", "sensor_msgs.msg/PointCloud2")}


def _start_floor(nodes: LiveNodes, node: str) -> NodeProcess:
    """A bare process that takes ``node``'s latched input, started beside the restarted node (same moment, same
    discovery conditions)."""
    topic, type_name = LATCHED[node]
    return NodeProcess([sys.executable, str(pathlib.Path(__file__).with_name("latched_floor.py")),
                        nodes.topic(topic), type_name]).start()


def _floor_seconds(proc: NodeProcess) -> float:
    """Seconds from the bare process's ``ready`` to its receipt of the latched sample."""
    try:
        got = float(proc.wait_for_output(r"\bgot ([0-9.]+)", 60.0).group(1))
        return got - float(proc.wait_for_output(r"\bready ([0-9.]+)", 1.0).group(1))
    finally:
        proc.stop(5.0)


@pytest.fixture(scope="module")
def nodes(probe, data_dir):
    scene, urdf = make_scene(data_dir)
    live = LiveNodes(probe, scene, urdf)
    try:
        yield live
    finally:
        live.stop_all()


def _motion() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.02, -0.03, 0.04]).as_matrix()
    T[:3, 3] = [0.01, -0.02, 0.015]
    return T


def _stream(nodes: LiveNodes, node: str):
    """(publisher, make_message(stamp), result topic and type, expected (4, 4), rate Hz) for a node's stream."""
    scene, T = nodes.scene, _motion()
    if node == "fk_node":
        q = np.array([0.1, -1.2, 1.0, -0.5, 0.3, 0.2])
        names = scene.joint_names

        def make(s):
            return JointState(name=list(names), position=[float(v) for v in q])

        return (nodes.probe.publisher(JointState, nodes.topic("/joint_states"), 1000), make,
                (nodes.topic("/fk_node/ee_pose"), PoseStamped), scene.fk_reference(names, q), 200.0)
    if node == "paired_registration_node":
        measured = (scene.fiducials - T[:3, 3]) @ T[:3, :3]

        def make(s):
            m = PoseArray()
            poses = []
            for p in measured:
                pose = Pose()
                pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
                poses.append(pose)
            m.poses = poses
            return m

        return (nodes.probe.publisher(PoseArray, nodes.topic("/paired_registration_node/measured"), 100), make,
                (nodes.topic("/paired_registration_node/transform"), TransformStamped), T, 50.0)
    scan = (scene.icp_model[::3] - T[:3, 3]) @ T[:3, :3]
    return (nodes.probe.publisher(PointCloud2, nodes.topic("/icp_node/scan"), 10), lambda s: _xyz_cloud(scan),
            (nodes.topic("/icp_node/transform"), TransformStamped), T, 10.0)


class _Publisher(threading.Thread):
    """Publishes the stream at its rate with increasing stamps; remembers when each stamp went out."""

    def __init__(self, pub, make, rate: float) -> None:
        super().__init__(daemon=True)
        self.pub, self.make, self.period = pub, make, 1.0 / rate
        self.sent: dict[int, float] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        k, stamp0 = 0, 1_960_000_000 * 10**9
        deadline = time.monotonic() + 120.0  # bounded, whatever the test does
        while not self.stop.is_set() and time.monotonic() < deadline:
            s = stamp0 + k * 10**6
            msg = self.make(s)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(s, 10**9)
            msg.header.frame_id = "sensor"
            self.sent[s] = time.monotonic()
            self.pub.publish(msg)
            k += 1
            time.sleep(self.period)


def _kill_and_restart(nodes: LiveNodes, probe, node: str, got: list) -> tuple[float, float, float]:
    """kill -9 ``node`` and start it again beside a floor process: (killed at, ready at, floor seconds)."""
    nodes.kill9(node)
    killed_at = time.monotonic()
    with probe.lock:
        got.clear()
    floor_proc = _start_floor(nodes, node)
    nodes.start(node, relatch=False)  # nothing re-published: the latched sample from before the kill
    ready_at = time.monotonic()
    return killed_at, ready_at, _floor_seconds(floor_proc)


@pytest.fixture(scope="module", autouse=True)
def udp_only():
    """This module's DDS (the probe here, the nodes and floor processes it starts) over UDPv4 only. With Fast DDS
    2.14's shared-memory transport, a reader killed with SIGKILL can leave the writer of a large sample unable to
    reach any new reader (eProsima/Fast-DDS#5469): in 2 of 4 full runs the bare floor process, which runs no rbot
    code, got no latched ICP model in 60 s, twice in a row. That failure is DDS's, not the node's restart, and UDPv4
    avoids the shared-memory path that issue describes. The session's LOCALHOST discovery range is cleared here too
    (the session's own domain id stays): under it rmw_fastrtps puts shared memory back whatever this asks
    (docs/dds.md), and so it did in a make stress run, the floor again without its model in 60 s.
    test_launch_respawn.py restarts the nodes under their launch files, with the shipped profile."""
    saved = {k: os.environ.get(k) for k in ("FASTDDS_BUILTIN_TRANSPORTS", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
    yield
    for key, old in saved.items():
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


@pytest.mark.parametrize("node", ["fk_node", "paired_registration_node", "icp_node"])
def test_kill_9_mid_stream_then_restart_answers_within_2_s(nodes, probe, node: str) -> None:
    pub, make, (topic, cls), expect, rate = _stream(nodes, node)
    got = probe.collect(cls, topic, 2000)
    nodes.start(node)
    nodes.wait_model(node)
    stream = _Publisher(pub, make, rate)
    stream.start()
    try:
        probe.wait_for(lambda: len(got) >= 3, 30.0, f"{node} answering before the kill")
        killed_at, ready_at, floor = _kill_and_restart(nodes, probe, node, got)
        first = probe.wait_for(lambda: [m for _, m in got if stream.sent.get(stamp_ns(m), 0) > ready_at], 30.0,
                               f"{node}'s first answer after the restart")[0]
        answered_in = time.monotonic() - ready_at
        nodes.wait_model(node, 5.0)
        model_in = nodes.model_seen_at[node] - ready_at
        assert stream.sent[stamp_ns(first)] > killed_at
    finally:
        stream.stop.set()
        stream.join(timeout=5.0)
    T = pose_matrix(first.pose) if node == "fk_node" else tf_matrix(first)
    E = np.linalg.inv(expect) @ T
    assert np.linalg.norm(E[:3, 3]) < 2e-3 and math.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()) < 0.2
    print(f"{node}: answered {answered_in:.2f} s after printing ready (latched model taken after "
          f"{model_in:.2f} s; a bare process takes that sample after {floor:.2f} s) on the restart after kill -9")
    bound = answer_bound()
    assert answered_in <= bound + floor, (f"{node}: {answered_in:.2f} s after ready, floor {floor:.2f} s, bound "
                                          f"{bound:.0f} s past it at load {os.getloadavg()[0]:.1f}")
    assert nodes.alive(node), nodes.procs[node].describe()
