"""fk_node as robot_state_publisher over real DDS: for tree URDFs of example-robot-data (a Panda with its hand and
mimic finger, and the Unitree A1 quadruped), every link frame composed from the /tf and /tf_static messages alone
equals pinocchio's pose of that link, to 1e-9.

The node runs as its own process with the URDF as its ``robot_description`` parameter (from a params file, as a
launch file passes it). The joint names, the mimic rule and the expected poses come from the URDF text, read
here with ElementTree, and from pinocchio, not from rbot_kinematics.
"""
from __future__ import annotations

import importlib.metadata
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from node_probe import node_argv, node_running, stamp_ns, tf_matrix
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.node_utils import LATCHED_QOS, TF_QOS, TF_STATIC_QOS

pytestmark = pytest.mark.live

ROBOTS = {"panda": "panda_description/urdf/panda.urdf", "a1": "a1_description/urdf/a1.urdf"}


def erd_urdf(name: str) -> str:
    """URDF text of an example-robot-data robot, found through the installed distribution's file list."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).endswith(ROBOTS[name]):
            return pathlib.Path(dist.locate_file(f)).read_text()
    raise FileNotFoundError(f"example-robot-data has no {ROBOTS[name]}")


def urdf_joints(urdf: str) -> tuple[list[str], dict[str, tuple[str, float, float]], str, set[str]]:
    """(independent moving joints, {mimic joint: (source, multiplier, offset)}, root link, children of fixed
    joints) from the URDF text."""
    root = ET.fromstring(urdf)
    moving, mimic = [], {}
    for j in root.findall("joint"):
        if j.get("type") not in ("revolute", "continuous", "prismatic"):
            continue
        m = j.find("mimic")
        if m is None:
            moving.append(j.get("name"))
        else:
            mimic[j.get("name")] = (m.get("joint"), float(m.get("multiplier", 1)), float(m.get("offset", 0)))
    children = {j.find("child").get("link") for j in root.findall("joint")}
    (base,) = [ln.get("name") for ln in root.findall("link") if ln.get("name") not in children]
    fixed = {j.find("child").get("link") for j in root.findall("joint") if j.get("type") == "fixed"}
    return moving, mimic, base, fixed


def pinocchio_poses(urdf: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    """T_root_link of every link by pinocchio (fixed base), with every joint (mimic ones too) set from values."""
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    q = pin.neutral(model)
    for name, v in values.items():
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 1:
            q[joint.idx_q] = v
        else:  # continuous joints: (cos, sin)
            q[joint.idx_q:joint.idx_q + 2] = np.cos(v), np.sin(v)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return {f.name: data.oMf[i].homogeneous.copy() for i, f in enumerate(model.frames) if f.type == pin.BODY}


def compose(transforms: dict[str, tuple[str, np.ndarray]], root: str) -> dict[str, np.ndarray]:
    """T_root_frame of every frame reachable from ``root`` through child -> (parent, T_parent_child)."""
    out = {root: np.eye(4)}

    def pose(frame: str, depth: int = 0) -> np.ndarray:
        if frame not in out:
            assert depth < 1000, f"/tf has a cycle through {frame}"
            parent, T = transforms[frame]
            out[frame] = pose(parent, depth + 1) @ T
        return out[frame]

    for child in transforms:
        pose(child)
    return out


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_every_frame_from_tf_equals_pinocchio(robot, probe, tmp_path):
    urdf = erd_urdf(robot)
    moving, mimic, root, fixed_children = urdf_joints(urdf)
    params = tmp_path / "fk.yaml"
    params.write_text(yaml.safe_dump({"fk_node": {"ros__parameters": {"robot_description": urdf,
                                                                      "ignore_timestamp": True}}}))
    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    static = probe.collect(TFMessage, "/tf_static", TF_STATIC_QOS)
    described = probe.collect(String, "/robot_description", LATCHED_QOS)
    with node_running(node_argv("rbot_kinematics.nodes.fk_node", "--params-file", str(params)),
                      ready=r"\bready\b") as node:
        probe.wait_for(lambda: any(m.data == urdf for _, m in described), 20, "the latched robot_description")
        ours = probe.wait_for(lambda: [m for _, m in static if {t.child_frame_id for t in m.transforms}
                                       == fixed_children], 20, f"/tf_static with {sorted(fixed_children)}")
        fixed = {t.child_frame_id: (t.header.frame_id, tf_matrix(t)) for t in ours[-1].transforms}
        pub = probe.publisher(JointState, "/joint_states", 10)
        probe.wait_matched(pub)
        rng = np.random.default_rng(11)
        for k in range(3):
            q = dict(zip(moving, rng.uniform(-1.2, 1.2, len(moving))))
            msg = JointState(name=list(q), position=list(q.values()))
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + 10 * sorted(ROBOTS).index(robot) + k, 5
            got = probe.publish_until(pub, msg, lambda s=stamp_ns(msg): [m for _, m in tf if m.transforms and
                                                                          stamp_ns(m.transforms[0]) == s],
                                      20, f"/tf for configuration {k}")
            moved = {t.child_frame_id: (t.header.frame_id, tf_matrix(t)) for t in got[0].transforms}
            assert not set(moved) & set(fixed)
            from_tf = compose({**fixed, **moved}, root)
            values = {**q, **{m: mult * q[src] + off for m, (src, mult, off) in mimic.items()}}
            expected = pinocchio_poses(urdf, values)
            assert set(from_tf) == set(expected), set(from_tf) ^ set(expected)
            for frame, T in expected.items():
                np.testing.assert_allclose(from_tf[frame], T, atol=1e-9, rtol=0, err_msg=frame)
        assert node.poll() is None, node.describe()
