"""fk_node's serialized outputs are the messages rclpy would make: the bytes SerializedPoses publishes have the
length of rclpy's serialization of the same message built field by field here, and rosbags reads every field
back: the names, the stamps, the translations exactly and scipy's quaternions (sign w >= 0) to 1e-15."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation
from tf2_msgs.msg import TFMessage

from rbot_kinematics.nodes.fk_outputs import SerializedPoses, TreeBroadcast
from rbot_kinematics.tree import tree_from_urdf


def _poses(k: int, seed: int) -> np.ndarray:
    T = np.tile(np.eye(4), (k, 1, 1))
    T[:, :3, :3] = Rotation.random(k, random_state=seed).as_matrix()
    T[:, :3, 3] = np.random.default_rng(seed).normal(size=(k, 3))
    return T


def _by_hand(parents: list[str], children: list[str], T: np.ndarray, stamp: Time) -> TFMessage:
    msg = TFMessage()
    for parent, child, M in zip(parents, children, T):
        t = TransformStamped()
        t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, parent, child
        x, y, z, w = Rotation.from_matrix(M[:3, :3]).as_quat()
        if w < 0:
            x, y, z, w = -x, -y, -z, -w
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = M[:3, 3]
        t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = x, y, z, w
        msg.transforms.append(t)
    return msg


@pytest.mark.parametrize("k", [1, 2, 7])
def test_serialized_tfmessage_reads_back_as_the_message_built_by_hand(k):
    parents = [f"p{i}" for i in range(k)]
    children = ["c" * (i + 1) for i in range(k)]  # strings of every length mod 4: padding before the doubles
    template = TFMessage(transforms=[TransformStamped() for _ in range(k)])
    for t, p, c in zip(template.transforms, parents, children):
        t.header.frame_id, t.child_frame_id = p, c
    serialized = SerializedPoses(template)
    for seed, stamp in enumerate([Time(sec=12, nanosec=345), Time(sec=-3, nanosec=999_999_999)]):
        T = _poses(k, seed)
        got = serialized.fill(T, stamp)
        expected = _by_hand(parents, children, T, stamp)
        back = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(got, "tf2_msgs/msg/TFMessage")
        assert [t.child_frame_id for t in back.transforms] == children
        assert [t.header.stamp.sec for t in back.transforms] == [stamp.sec] * k
        np.testing.assert_allclose([[t.transform.translation.x, t.transform.translation.y,
                                     t.transform.translation.z] for t in back.transforms], T[:, :3, 3], rtol=0,
                                   atol=0)
        assert len(got) == len(serialize_message(expected))
        q_got = np.array([[t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                           t.transform.rotation.w] for t in back.transforms])
        np.testing.assert_allclose(q_got, [[t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                                            t.transform.rotation.w] for t in expected.transforms], atol=1e-15)


def test_serialized_pose_stamped_round_trips_through_rosbags():
    template = PoseStamped()
    template.header.frame_id = "left_base_link"
    T = _poses(1, 5)
    got = SerializedPoses(template).fill(T, Time(sec=7, nanosec=8))
    back = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(got, "geometry_msgs/msg/PoseStamped")
    assert back.header.frame_id == "left_base_link" and (back.header.stamp.sec, back.header.stamp.nanosec) == (7, 8)
    p, o = back.pose.position, back.pose.orientation
    np.testing.assert_array_equal([p.x, p.y, p.z], T[0, :3, 3])
    R = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    np.testing.assert_allclose(R, T[0, :3, :3], atol=1e-14)


def test_tree_broadcast_sends_a_joints_frame_and_its_mimic():
    urdf = """<robot name="g"><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
      <joint name="j2" type="prismatic"><parent link="a"/><child link="c"/><axis xyz="1 0 0"/>
        <mimic joint="j1" multiplier="2" offset="0.5"/></joint>
      <joint name="f" type="fixed"><parent link="b"/><child link="d"/><origin xyz="0 0 1"/></joint></robot>"""
    broadcast = TreeBroadcast(tree_from_urdf(urdf), "x/")
    serialized, xyz, quat = broadcast.moving(np.array([0.3]), (0,))
    back = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(serialized.fill_poses(xyz, quat, Time(sec=1)),
                                                            "tf2_msgs/msg/TFMessage")
    pairs = {t.child_frame_id: t.header.frame_id for t in back.transforms}
    assert pairs == {"x/b": "x/a", "x/c": "x/a"}
    by_child = {t.child_frame_id: t.transform for t in back.transforms}
    assert by_child["x/c"].translation.x == pytest.approx(2 * 0.3 + 0.5, abs=1e-15)
    assert Rotation.from_quat([by_child["x/b"].rotation.x, by_child["x/b"].rotation.y, by_child["x/b"].rotation.z,
                               by_child["x/b"].rotation.w]).as_rotvec()[2] == pytest.approx(0.3, abs=1e-15)
    static = broadcast.static_message(Time(sec=2))
    assert [(t.header.frame_id, t.child_frame_id, t.transform.translation.z) for t in static.transforms] == \
        [("x/b", "x/d", 1.0)]


def test_floating_and_planar_joints_are_on_neither_tf_topic():
    urdf = """<robot name="m"><link name="world"/><link name="body"/><link name="slider"/><link name="arm"/>
      <link name="cam"/>
      <joint name="free" type="floating"><parent link="world"/><child link="body"/></joint>
      <joint name="plane" type="planar"><parent link="world"/><child link="slider"/></joint>
      <joint name="j" type="revolute"><parent link="body"/><child link="arm"/><axis xyz="0 1 0"/></joint>
      <joint name="mount" type="fixed"><parent link="arm"/><child link="cam"/></joint></robot>"""
    tree = tree_from_urdf(urdf)
    broadcast = TreeBroadcast(tree, "")
    assert tree.variables == ("j",)
    serialized, xyz, quat = broadcast.moving(np.array([0.2]), (0,))
    back = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(serialized.fill_poses(xyz, quat, Time()),
                                                            "tf2_msgs/msg/TFMessage")
    assert [(t.header.frame_id, t.child_frame_id) for t in back.transforms] == [("body", "arm")]
    assert [(t.header.frame_id, t.child_frame_id) for t in broadcast.static_message(Time()).transforms] == \
        [("arm", "cam")]
