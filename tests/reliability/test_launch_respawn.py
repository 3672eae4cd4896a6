"""A crash under the shipped launch files (issue 22 §2): each node is started by its own launch file with the DDS
setup a user gets (none of the test session's settings: no RMW_IMPLEMENTATION, no LOCALHOST range, so the shipped
profile applies), killed with SIGKILL in the middle of its input stream, and respawned by ``ros2 launch``
(``respawn=True``). The new process must take its latched input again (still held by the publisher from before the
kill, never re-sent) and answer the stream, correctly, within 2 s of the time a bare rclpy process started beside
it (latched_floor.py, with the same environment) takes to receive the same latched sample and answer it: both
times run from the process's ``ready`` to its answer's arrival here, so both cost discovery in both directions (a
floor that only receives, without being discovered by the test's node, was 2.7-3 s short of the node at load 12-14).

The test's own node (the publisher of the inputs, the subscriber of the answers) keeps Fast DDS's default
transports, as a user's robot_state_publisher or camera driver would. The answers are checked against pinocchio's
FK (fk_node) and against the motion drawn here (the two registrations).
"""
from __future__ import annotations

import math
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from _ros_tools import Launch, missing_tools
from geometry_msgs.msg import PoseArray, PoseStamped, TransformStamped
from harness import make_scene
from node_probe import Probe, pose_matrix, stamp_ns, tf_matrix
from restart_bounds import answer_bound
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from strategies import _xyz_cloud

from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_msgs_py.pointcloud2 import create_cloud_xyz

pytestmark = [pytest.mark.live, pytest.mark.full,
              pytest.mark.skipif(missing_tools() is not None, reason=missing_tools() or "")]

HERE = pathlib.Path(__file__).resolve().parent
#: node -> (package, launch file, launch arguments, latched topic, its type, model-received log pattern)
LAUNCHED = {
    # fk_node.launch.py always passes model_path (default ur5e), and launch takes no empty value from a command
    # line ("model_path:=" is malformed): the composed bringup with a params file leaves it empty instead
    "fk_node": ("rbot_bringup", "bringup.launch.py", ["nodes:=fk_node", "params_file:={tmp}/fk.yaml"],
                "/robot_description", "std_msgs.msg/String", r"chain base_link -> tool0"),
    "paired_registration_node": ("rbot_registration", "paired_registration_node.launch.py", [],
                                 "/tracker/model_fiducials", "geometry_msgs.msg/PoseArray", r"model: 6 fiducials"),
    "icp_node": ("rbot_registration", "icp_node.launch.py", ["model_topic:=/icp_node/model"], "/icp_node/model",
                 "sensor_msgs.msg/PointCloud2", r"model prepared"),
}


@pytest.fixture(scope="module")
def scene(data_dir):
    return make_scene(data_dir)


def _motion() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.02, -0.03, 0.04]).as_matrix()
    T[:3, 3] = [0.01, -0.02, 0.015]
    return T


def _inputs(probe: Probe, scene_urdf, node: str):
    """(latched message, stream publisher, make(stamp), answer topic and type, expected (4, 4), rate Hz)."""
    scene, urdf = scene_urdf
    T = _motion()
    if node == "fk_node":
        q = np.array([0.1, -1.2, 1.0, -0.5, 0.3, 0.2])
        names = list(scene.joint_names)
        return (String(data=urdf), probe.publisher(JointState, "/joint_states", 1000),
                lambda: JointState(name=names, position=[float(v) for v in q]),
                ("/fk_node/ee_pose", PoseStamped), scene.fk_reference(names, q), 100.0)
    if node == "paired_registration_node":
        measured = (scene.fiducials - T[:3, 3]) @ T[:3, :3]
        return (numpy_to_pose_array(scene.fiducials, frame_id="model"),
                probe.publisher(PoseArray, "/tracker/fiducials", 100),
                lambda: numpy_to_pose_array(measured, frame_id="sensor"),
                ("/paired_registration_node/transform", TransformStamped), T, 50.0)
    scan = (scene.icp_model[::3] - T[:3, 3]) @ T[:3, :3]
    return (create_cloud_xyz(scene.icp_model, "model"), probe.publisher(PointCloud2, "/camera/depth/points", 10),
            lambda: _xyz_cloud(scan), ("/icp_node/transform", TransformStamped), T, 10.0)


class _Stream(threading.Thread):
    """The input stream at its rate, stamps increasing; remembers when each stamp went out (monotonic)."""

    def __init__(self, pub, make, rate: float) -> None:
        super().__init__(daemon=True)
        self.pub, self.make, self.period = pub, make, 1.0 / rate
        self.sent: dict[int, float] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        k, stamp0 = 0, 1_970_000_000 * 10**9
        deadline = time.monotonic() + 180.0  # bounded, whatever the test does
        while not self.stop.is_set() and time.monotonic() < deadline:
            s = stamp0 + k * 10**6
            msg = self.make()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(s, 10**9)
            msg.header.frame_id = "sensor"
            self.sent[s] = time.monotonic()
            self.pub.publish(msg)
            k += 1
            time.sleep(self.period)


def _nth(launch: Launch, pattern: str, n: int, timeout: float) -> tuple[re.Match, float]:
    """The ``n``-th match (1-based) of ``pattern`` in the launch output and the monotonic time it was seen."""
    regex = re.compile(pattern)
    deadline = time.monotonic() + timeout
    while True:
        found = list(regex.finditer(launch.output()))
        if len(found) >= n:
            return found[n - 1], time.monotonic()
        if launch.proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"no match {n} of {pattern!r} in {timeout} s\n{launch.describe()}")
        time.sleep(0.02)


def _floor(topic: str, type_name: str, echo: str, log: pathlib.Path) -> subprocess.Popen:
    """A bare process taking the same latched sample and answering on ``echo``, with the environment the launched
    node has (latched_floor.py)."""
    from rbot_msgs_py.dds_defaults import shipped_dds_env

    env = {**os.environ, **shipped_dds_env(os.environ), "PYTHONUNBUFFERED": "1"}
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, str(HERE / "latched_floor.py"), topic, type_name, echo], env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def _floor_seconds(probe: Probe, proc: subprocess.Popen, echoes: list, log: pathlib.Path, offset: float) -> float:
    """Seconds from the bare process's ``ready`` to its answer's arrival here."""
    try:
        received_ns = probe.wait_for(lambda: list(echoes), 60.0, "the bare process's answer")[0][0]
        ready = [line.split()[1] for line in log.read_text().splitlines() if line.startswith("ready ")]
        return received_ns / 1e9 - offset - float(ready[0])
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


@pytest.mark.parametrize("node", list(LAUNCHED))
def test_kill_9_under_the_launch_file_respawns_and_answers(user_probe, scene, tmp_path, node: str) -> None:
    pkg, launch_file, args, latched_topic, type_name, model_seen = LAUNCHED[node]
    probe = user_probe  # a user's environment for this module's processes (conftest)
    latched, pub, make, (topic, cls), expect, rate = _inputs(probe, scene, node)
    probe.publisher(type(latched), latched_topic, LATCHED_QOS).publish(latched)  # once, before everything
    got = probe.collect(cls, topic, 2000)
    echoes = probe.collect(String, f"/respawn_floor/{node}", LATCHED_QOS)
    offset = time.time() - time.monotonic()  # the probe stamps receipts with time.time_ns()
    stream = _Stream(pub, make, rate)
    (tmp_path / "fk.yaml").write_text('fk_node:\n  ros__parameters:\n    model_path: ""\n    robot_description: ""\n')
    args = [a.format(tmp=tmp_path) for a in args]
    with Launch(pkg, launch_file, *args, log=tmp_path / "launch.log") as launch:
        stream.start()
        try:
            first_pid = int(_nth(launch, r"process started with pid \[(\d+)\]", 1, 60.0)[0].group(1))
            _nth(launch, model_seen, 1, 90.0)
            probe.wait_for(lambda: len(got) >= 3, 30.0, f"{node} answering before the kill")
            os.kill(first_pid, signal.SIGKILL)
            killed_at = time.monotonic()
            _nth(launch, r"process started with pid \[(\d+)\]", 2, 30.0)  # launch's respawn
            floor_log = tmp_path / "floor.log"
            floor_proc = _floor(latched_topic, type_name, f"/respawn_floor/{node}", floor_log)
            _, ready_at = _nth(launch, r"\]: ready\b", 2, 90.0)
            received_ns, first = probe.wait_for(
                lambda: [(t, m) for t, m in list(got) if stream.sent.get(stamp_ns(m), 0) > ready_at], 30.0,
                f"{node}'s first answer after the respawn")[0]
            answered_in = received_ns / 1e9 - offset - ready_at
            _nth(launch, model_seen, 2, 5.0)
            floor = _floor_seconds(probe, floor_proc, echoes, floor_log, offset)
        finally:
            stream.stop.set()
            stream.join(timeout=5.0)
        assert stream.sent[stamp_ns(first)] > killed_at
        assert launch.proc.poll() is None, launch.describe()
    T = pose_matrix(first.pose) if node == "fk_node" else tf_matrix(first)
    E = np.linalg.inv(expect) @ T
    assert np.linalg.norm(E[:3, 3]) < 2e-3 and math.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()) < 0.2
    print(f"{node} (launch file, shipped DDS profile): respawned after kill -9, answered {answered_in:.2f} s after "
          f"printing ready; a bare process answered on taking the same latched sample {floor:.2f} s after its ready")
    bound = answer_bound()
    assert answered_in <= bound + floor, f"{node}: {answered_in:.2f} s after ready, floor {floor:.2f} s, " \
                                         f"bound {bound:.0f} s past it at load {os.getloadavg()[0]:.1f}"
