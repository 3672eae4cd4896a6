"""fk_node's joint sources over real DDS (issue 23; robot_state_publisher #195, #57, #216), on example-robot-data's
Panda: the arm on one topic (sensor QoS) and the gripper on another (reliable), a locked wrist joint given by
``constant_positions``, a moving and a fixed joint in ``exclude_joints``.

Expected poses come from pinocchio on the same URDF (tests/nodes/test_fk_node_tf.py's helpers); which frames
each message should carry comes from the URDF text read with ElementTree.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from node_probe import node_argv, node_running, pose_matrix, stamp_ns, tf_matrix
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from test_fk_chainless import panda_path
from test_fk_node_tf import pinocchio_poses
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.node_utils import TF_QOS, TF_STATIC_QOS

pytestmark = pytest.mark.live

ARM = [f"panda_joint{i}" for i in range(1, 7)]
FINGER, MIMIC = "panda_finger_joint1", "panda_finger_joint2"
LOCKED = "panda_joint7"
RELIABLE = {"reliability": ReliabilityPolicy.RELIABLE, "depth": 10}


@pytest.fixture(scope="module")
def panda(probe, tmp_path_factory):
    path = panda_path()
    params = tmp_path_factory.mktemp("fk") / "fk.yaml"
    params.write_text(yaml.safe_dump({"fk_node": {"ros__parameters": {
        "model_path": str(path), "base_frame": "panda_link0", "tip_frame": "panda_hand", "ignore_timestamp": True,
        "source_list": ["arm/joint_states", "gripper/joint_states"], "source_qos": ["sensor_data", "reliable"],
        "constant_positions": [f"{LOCKED}=0.5"], "exclude_joints": ["panda_joint1", "panda_hand_joint"]}}}))
    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    static = probe.collect(TFMessage, "/tf_static", TF_STATIC_QOS)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    with node_running(node_argv("rbot_kinematics.nodes.fk_node", "--params-file", str(params))) as proc:
        arm = probe.publisher(JointState, "/arm/joint_states", 10)
        gripper = probe.publisher(JointState, "/gripper/joint_states", QoSProfile(**RELIABLE))
        probe.wait_matched(arm)
        probe.wait_matched(gripper)
        yield {"proc": proc, "urdf": path.read_text(), "tf": tf, "static": static, "poses": poses, "arm": arm,
               "gripper": gripper}


def _msg(values: dict[str, float], sec: int) -> JointState:
    m = JointState(name=list(values), position=list(values.values()))
    m.header.stamp.sec = sec
    return m


def _tf_at(panda, sec: int) -> dict[str, tuple[str, np.ndarray]]:
    """{child: (parent, T)} of the /tf message stamped ``sec``."""
    for _, m in panda["tf"]:
        if m.transforms and stamp_ns(m.transforms[0]) == sec * 10**9:
            return {t.child_frame_id: (t.header.frame_id, tf_matrix(t)) for t in m.transforms}
    return {}


def _send(probe, panda, topic: str, values: dict[str, float], sec: int) -> dict[str, tuple[str, np.ndarray]]:
    probe.publish_until(panda[topic], _msg(values, sec), lambda: _tf_at(panda, sec), 20, f"/tf stamped {sec}")
    return _tf_at(panda, sec)


def _local(urdf: str, values: dict[str, float], parent: str, child: str) -> np.ndarray:
    T = pinocchio_poses(urdf, values)
    return np.linalg.inv(T[parent]) @ T[child]


def test_each_source_has_its_qos(panda, probe):
    for topic, want in (("/arm/joint_states", ReliabilityPolicy.BEST_EFFORT),
                        ("/gripper/joint_states", ReliabilityPolicy.RELIABLE)):
        infos = probe.wait_for(lambda t=topic: [i for i in probe.node.get_subscriptions_info_by_topic(t)
                                                if i.node_name == "fk_node"], 10, f"fk_node's reader on {topic}")
        assert [i.qos_profile.reliability for i in infos] == [want], (topic, infos)


def test_constant_joint_is_on_tf_without_any_joint_state(panda, probe):
    got = probe.wait_for(lambda: [m for _, m in panda["tf"] if [t.child_frame_id for t in m.transforms]
                                  == ["panda_link7"]], 10, "the locked joint alone on /tf at 1 Hz")
    expected = _local(panda["urdf"], {LOCKED: 0.5}, "panda_link6", "panda_link7")
    np.testing.assert_allclose(tf_matrix(got[0].transforms[0]), expected, atol=1e-9)


def test_sources_merge_constants_ride_along_excluded_joints_are_not_published(panda, probe):
    urdf, rng = panda["urdf"], np.random.default_rng(5)
    q = dict(zip(ARM, rng.uniform(-1.0, 1.0, 6)))
    arm_tf = _send(probe, panda, "arm", q, 100)
    assert set(arm_tf) == {f"panda_link{i}" for i in range(2, 8)}, sorted(arm_tf)  # link1: excluded; link7: locked
    gripper_tf = _send(probe, panda, "gripper", {FINGER: 0.02}, 101)
    assert set(gripper_tf) == {"panda_leftfinger", "panda_rightfinger", "panda_link7"}, sorted(gripper_tf)
    values = {**q, LOCKED: 0.5, FINGER: 0.02, MIMIC: 0.02}
    for child, (parent, T) in {**arm_tf, **gripper_tf}.items():
        np.testing.assert_allclose(T, _local(urdf, values, parent, child), atol=1e-9, err_msg=child)
    pose = probe.wait_for(lambda: [m for _, m in panda["poses"] if stamp_ns(m) == 101 * 10**9], 10, "~/ee_pose")
    expected = pinocchio_poses(urdf, values)
    np.testing.assert_allclose(pose_matrix(pose[0].pose),
                               np.linalg.inv(expected["panda_link0"]) @ expected["panda_hand"], atol=1e-9)
    static = probe.wait_for(lambda: [m for _, m in panda["static"] if m.transforms], 10, "/tf_static")
    assert {t.child_frame_id for t in static[-1].transforms} == {"panda_link8", "panda_hand_tcp"}


def test_runtime_changes_and_a_publishing_topic_wins(panda, probe):
    urdf = panda["urdf"]
    (bad,) = probe.set_parameters("/fk_node", {"constant_positions": ["no_such_joint=1.0"]})
    assert not bad.successful and "no_such_joint" in bad.reason, bad.reason
    (bad,) = probe.set_parameters("/fk_node", {"constant_positions": [f"{LOCKED}=abc"]})
    assert not bad.successful and "abc" in bad.reason, bad.reason
    (bad,) = probe.set_parameters("/fk_node", {"source_list": ["other"]})
    assert not bad.successful, "source_list is read-only"
    (ok,) = probe.set_parameters("/fk_node", {"constant_positions": [f"{LOCKED}=-0.4"]})
    assert ok.successful, ok.reason
    moved = _send(probe, panda, "gripper", {FINGER: 0.01}, 200)
    np.testing.assert_allclose(moved["panda_link7"][1], _local(urdf, {LOCKED: -0.4}, "panda_link6", "panda_link7"),
                               atol=1e-9)
    (ok,) = probe.set_parameters("/fk_node", {"exclude_joints": ["panda_joint2"]})
    assert ok.successful, ok.reason
    (bad,) = probe.set_parameters("/fk_node", {"exclude_joints": ["panda_jiont3"]})
    assert not bad.successful and "panda_jiont3" in bad.reason, bad.reason
    q = {**dict.fromkeys(ARM, 0.1), LOCKED: 0.2}  # now a topic publishes the locked joint: it wins
    arm_tf = _send(probe, panda, "arm", q, 201)
    assert "panda_link2" not in arm_tf and "panda_link1" in arm_tf, sorted(arm_tf)
    np.testing.assert_allclose(arm_tf["panda_link7"][1], _local(urdf, {LOCKED: 0.2}, "panda_link6", "panda_link7"),
                               atol=1e-9)
    gripper_tf = _send(probe, panda, "gripper", {FINGER: 0.03}, 202)
    assert "panda_link7" not in gripper_tf, sorted(gripper_tf)  # no longer constant: only the topic sends it
    assert panda["proc"].poll() is None, panda["proc"].describe()


@pytest.mark.parametrize("args,why", [
    (["-p", "source_list:=[a, b]", "-p", "source_qos:=[reliable, reliable, reliable]"], "3 entries for 2 topics"),
    (["-p", "source_list:=[a, a]"], "lists a topic twice"),
    (["-p", "source_qos:=[fast]"], "entries must be one of sensor_data, reliable, transient_local"),
    (["-p", "source_list:=['bad topic!']"], "source_list"),
    (["-p", "constant_positions:=['wheel=abc']"], "not 'joint=position'"),
])
def test_bad_source_parameters_stop_the_node_with_one_line(args, why):
    from rbot_testing.processes import NodeProcess

    proc = NodeProcess(node_argv("rbot_kinematics.nodes.fk_node", "-p", "model_path:=ur5e", *args)).start()
    try:
        code = proc.wait(30.0)
    finally:
        proc.stop(5.0)
    err = proc.stderr_text()
    line = next((ln for ln in err.splitlines() if ln.startswith("error: ")), "")
    assert code == 1 and why in line and "Traceback" not in err, err
