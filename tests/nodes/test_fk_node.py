"""fk_node over real DDS: the arm bag replayed into it, every output checked against the kinematics core for
the same (merged) joint values; bad JointStates; unknown names; parameters validated on set.

The node runs as its own process, once for the module, taking its URDF from the latched /robot_description
topic (as from a robot_state_publisher). The expected joint values come from the bag itself, read with
rosbags' AnyReader (not our bag code), merged here with a plain dict.
"""
from __future__ import annotations

import math
import pathlib
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from node_probe import FIXTURES, diag_status, node_argv, node_running, pose_matrix, stamp_ns, tf_matrix
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from tf2_msgs.msg import TFMessage

from rbot_kinematics.poe import ee_twists, fk_all, jacobian_body
from rbot_kinematics.urdf import model_from_urdf_string
from rbot_msgs_py.node_utils import LATCHED_QOS, TF_QOS, TF_STATIC_QOS
from rbot_testing.playback import play_and_collect

pytestmark = pytest.mark.live

NODE = "fk_node"
OUT = {"/fk_node/ee_pose": PoseStamped, "/fk_node/link_poses": TFMessage, "/fk_node/ee_twist": TwistStamped,
       "/fk_node/jacobian": Float64MultiArray}


def _read_arm_bag(bag: pathlib.Path) -> tuple[str, list]:
    urdf, states = None, []
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/robot_description":
                urdf = msg.data
            elif conn.topic == "/joint_states":
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                states.append((stamp, list(msg.name), np.array(msg.position), np.array(msg.velocity)))
    assert urdf is not None and states
    return urdf, states


@pytest.fixture(scope="module")
def arm():
    urdf, states = _read_arm_bag(FIXTURES / "arm")
    return {"urdf": urdf, "states": states, "model": model_from_urdf_string(urdf)}


@pytest.fixture(scope="module")
def fk(probe, arm):
    with node_running(node_argv("rbot_kinematics.nodes.fk_node")) as proc:
        desc = probe.publisher(String, "/robot_description", LATCHED_QOS)
        desc.publish(String(data=arm["urdf"]))
        proc.wait_for_output(r"chain base_link -> tool0", 30)
        yield proc


def _expected_states(arm) -> dict[int, tuple[np.ndarray, np.ndarray | None]]:
    """stamp -> (q, qdot or None) in chain order after merging every bag message up to that stamp."""
    names = arm["model"].joint_names
    pos: dict[str, float] = {}
    vel: dict[str, float] = {}
    out = {}
    for stamp, msg_names, p, v in arm["states"]:
        pos.update(zip(msg_names, p))
        if v.size:
            vel.update(zip(msg_names, v))
        if all(n in pos for n in names):
            qd = np.array([vel[n] for n in names]) if v.size and all(n in vel for n in names) else None
            out[stamp] = (np.array([pos[n] for n in names]), qd)
    return out


def test_arm_bag_outputs_equal_the_core(fk, arm) -> None:
    # Half speed: the collector here is one Python process taking 4 outputs x 250 Hz.
    got = play_and_collect(FIXTURES / "arm", OUT, rate=0.5, timeout=90, settle=1.5)
    model = arm["model"]
    expected = _expected_states(arm)
    poses = got["/fk_node/ee_pose"]
    n_in = len(arm["states"])
    # Every JointState is answered (sensor QoS: allow a handful lost under a loaded machine).
    assert len(poses) >= 0.97 * n_in, (len(poses), n_in, got.player_output)
    for name in ("/fk_node/link_poses", "/fk_node/ee_twist", "/fk_node/jacobian"):
        assert len(got[name]) >= 0.97 * n_in, (name, len(got[name]), n_in)

    checked = 0
    for _, msg in poses:
        q, _ = expected[stamp_ns(msg)]
        assert msg.header.frame_id == "base_link"
        np.testing.assert_allclose(pose_matrix(msg.pose), fk_all(model, q)[-1], atol=1e-9, rtol=0)
        checked += 1
    assert checked == len(poses)

    for _, msg in got["/fk_node/link_poses"]:  # each transform names its frame: base_link <- frame
        q, _ = expected[stamp_ns(msg.transforms[0])]
        T_all = fk_all(model, q)
        assert [t.child_frame_id for t in msg.transforms] == list(model.frame_names)
        assert {t.header.frame_id for t in msg.transforms} == {"base_link"}
        for t, T in zip(msg.transforms, T_all):
            np.testing.assert_allclose(tf_matrix(t), T, atol=1e-9, rtol=0)

    for _, msg in got["/fk_node/ee_twist"]:
        q, qd = expected[stamp_ns(msg)]
        assert qd is not None and msg.header.frame_id == "tool0"
        _, V_b = ee_twists(model, q, qd)
        t = msg.twist
        np.testing.assert_allclose([t.angular.x, t.angular.y, t.angular.z, t.linear.x, t.linear.y, t.linear.z],
                                   V_b, atol=1e-9, rtol=0)

    # The Jacobian has no header: each one must equal J_b at one of the replayed configurations.
    candidates = np.stack([jacobian_body(model, q) for q, _ in expected.values()])  # (K, 6, n)
    for _, msg in got["/fk_node/jacobian"]:
        dims = msg.layout.dim
        assert [d.size for d in dims] == [6, model.n_joints] and dims[0].stride == 6 * model.n_joints
        J = np.array(msg.data).reshape(6, model.n_joints)
        assert np.abs(candidates - J).max(axis=(1, 2)).min() <= 1e-9


def _good(stamp: int, q: float = 0.2) -> JointState:
    m = JointState(name=["wrist_3_joint", "shoulder_pan_joint", "elbow_joint", "wrist_1_joint",
                         "shoulder_lift_joint", "wrist_2_joint"], position=[q] * 6, velocity=[0.1] * 6)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
    return m


def _bad_messages() -> dict[str, JointState]:
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    return {
        "nan_position": JointState(name=names, position=[0.1, math.nan, 0.1, 0.1, 0.1, 0.1]),
        "inf_position": JointState(name=names, position=[0.1, 0.1, math.inf, 0.1, 0.1, 0.1]),
        "short_position": JointState(name=names, position=[0.1, 0.2, 0.3]),
        "long_position": JointState(name=names[:3], position=[0.1] * 6),
        "velocity_length": JointState(name=names, position=[0.1] * 6, velocity=[0.1] * 2),
        "nan_velocity": JointState(name=names, position=[0.1] * 6, velocity=[math.nan] * 6),
        "duplicate_names": JointState(name=names[:5] + names[:1], position=[0.1] * 6),
        "no_names": JointState(),
    }


@pytest.mark.parametrize("kind", list(_bad_messages()))
def test_bad_joint_state_is_rejected_and_the_node_answers_the_next(fk, probe, kind) -> None:
    pub = probe.publisher(JointState, "/joint_states", 10)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    probe.wait_matched(pub)
    probe.wait_publisher("/fk_node/ee_pose")
    base = 4_000_000_000_000 + 10**9 * list(_bad_messages()).index(kind) * 10
    # A complete state first (so a bad message could otherwise be "answered" from it).
    probe.publish_until(pub, _good(base), lambda: any(stamp_ns(m) == base for _, m in poses), 15,
                        "the first good JointState's ee_pose")
    bad = _bad_messages()[kind]
    bad.header.stamp.sec = (base + 10**9) // 10**9
    pub.publish(bad)
    errors = probe.wait_for(lambda: [s for s in diag_status(diags, NODE, base + 10**9)
                                     if s.level == DiagnosticStatus.ERROR], 10, f"an ERROR diagnostic for {kind}")
    assert "rejected" in errors[0].message
    pub.publish(_good(base + 2 * 10**9, q=0.3))
    probe.wait_for(lambda: any(stamp_ns(m) == base + 2 * 10**9 for _, m in poses), 10, "the next good ee_pose")
    assert not any(stamp_ns(m) == base + 10**9 for _, m in poses), "a rejected JointState was answered"
    assert fk.poll() is None, fk.describe()


def test_partial_messages_merge_and_unknown_names_are_warned_once(fk, probe, arm) -> None:
    pub = probe.publisher(JointState, "/joint_states", 10)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    probe.wait_matched(pub)
    model = arm["model"]
    names = list(model.joint_names)
    t0 = 5_000_000_000_000
    a = JointState(name=names[:3] + ["gripper_finger_joint"], position=[0.1, -0.5, 0.7, 0.01])
    a.header.stamp.sec = t0 // 10**9
    b = JointState(name=["gripper_finger_joint"] + names[3:][::-1], position=[0.02, 0.3, -0.2, 0.4])
    b.header.stamp.sec = t0 // 10**9 + 1
    pub.publish(a)
    got = probe.publish_until(pub, b, lambda: [m for _, m in poses if stamp_ns(m) == t0 + 10**9], 10,
                              "the merged ee_pose")
    q = np.array([0.1, -0.5, 0.7, 0.4, -0.2, 0.3])  # names[3:] were sent reversed
    np.testing.assert_allclose(pose_matrix(got[0].pose), fk_all(model, q)[-1], atol=1e-9, rtol=0)
    probe.wait_for(lambda: "gripper_finger_joint" in fk.output_text(), 5, "the unknown-name warning")
    assert fk.output_text().count("'gripper_finger_joint'") == 1, fk.output_text()[-3000:]


def test_parameters_are_validated_on_set(fk, probe) -> None:
    bad = [("publish_frequency", -1.0), ("publish_frequency", 1001.0), ("twist_frame", "world"),
           ("tip_frame", "no_such_link")]
    for name, value in bad:
        (result,) = probe.set_parameters(NODE, {name: value})
        assert not result.successful and result.reason, (name, result)
    assert "no_such_link" in probe.set_parameters(NODE, {"tip_frame": "no_such_link"})[0].reason

    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    static = probe.collect(TFMessage, "/tf_static", TF_STATIC_QOS)
    (ok,) = probe.set_parameters(NODE, {"frame_prefix": "left_"})
    assert ok.successful
    pub = probe.publisher(JointState, "/joint_states", 10)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    probe.wait_matched(pub)
    s = 6_000_000_000_000
    got = probe.publish_until(pub, _good(s), lambda: [m for _, m in poses if stamp_ns(m) == s], 10,
                              "an ee_pose after frame_prefix")
    assert got[0].header.frame_id == "left_base_link"
    # robot_state_publisher's frame_prefix: on both ends of every /tf and /tf_static transform
    moved = probe.wait_for(lambda: [m for _, m in tf if m.transforms and stamp_ns(m.transforms[0]) == s], 10,
                           "/tf after frame_prefix")
    fixed = probe.wait_for(lambda: [m for _, m in static if m.transforms and
                                    m.transforms[0].child_frame_id.startswith("left_")], 10, "/tf_static again")
    for t in moved[0].transforms + fixed[-1].transforms:
        assert t.header.frame_id.startswith("left_") and t.child_frame_id.startswith("left_"), t
    assert probe.set_parameters(NODE, {"frame_prefix": ""})[0].successful


def test_publish_frequency_caps_tf_by_stamps_and_ignore_timestamp_sends_every_one(fk, probe) -> None:
    """robot_state_publisher's rule: /tf for a joint at most publish_frequency times per second of JointState
    stamps; ignore_timestamp sends every JointState; the chain outputs answer every JointState either way."""
    pub = probe.publisher(JointState, "/joint_states", 10)
    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    probe.wait_matched(pub)
    probe.wait_for(lambda: probe.node.count_publishers("/tf") > 0, 10, "fk_node's /tf publisher")

    def run(t0: int, n: int) -> tuple[list[int], list[int]]:
        stamps = [t0 + k * 2_000_000 for k in range(n)]  # stamps 2 ms apart, sent 5 ms apart (none dropped)
        for k, s in enumerate(stamps):
            pub.publish(_good(s, q=0.001 * k))
            time.sleep(0.005)
        probe.wait_for(lambda: any(stamp_ns(m) == stamps[-1] for _, m in poses), 10, "the last ee_pose")
        time.sleep(0.3)
        sent = set(stamps)
        return ([stamp_ns(m.transforms[0]) for _, m in tf if m.transforms and stamp_ns(m.transforms[0]) in sent],
                [stamp_ns(m) for _, m in poses if stamp_ns(m) in sent])

    assert probe.set_parameters(NODE, {"publish_frequency": 10.0, "ignore_timestamp": False})[0].successful
    t0 = 7_000_000_000_000
    tf_stamps, pose_stamps = run(t0, 200)  # 0.4 s of stamps
    # 10 Hz by stamp: t0, t0 + 100 ms, ... t0 + 300 ms (a lost sample can only delay the next one).
    assert 3 <= len(tf_stamps) <= 4 and tf_stamps[0] == t0, tf_stamps
    assert np.all(np.diff(tf_stamps) >= 100_000_000), tf_stamps
    assert len(pose_stamps) >= 0.95 * 200
    try:
        assert probe.set_parameters(NODE, {"ignore_timestamp": True})[0].successful
        tf_stamps, _ = run(t0 + 10**10, 100)
        assert len(tf_stamps) >= 95, len(tf_stamps)
    finally:
        assert probe.set_parameters(NODE, {"publish_frequency": 20.0, "ignore_timestamp": False})[0].successful
