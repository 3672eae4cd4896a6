"""Tree FK on whole URDFs against pinocchio (example-robot-data robots) and a brute-force composition (mimic)."""
from __future__ import annotations

import xml.etree.ElementTree as StdET

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from rbot_kinematics import _kernels, tree
from rbot_kinematics.errors import JointError, UrdfError

# (URDF under example-robot-data's robots/, what it exercises)
ROBOTS = {
    "panda": "panda_description/urdf/panda.urdf",  # arm + hand: two fingers, one a mimic
    "solo12": "solo_description/robots/solo12.urdf",  # quadruped: four branches at the base
    "anymal": "anymal_b_simple_description/robots/anymal.urdf",  # quadruped with fixed sensor frames
    "ur5": "ur_description/urdf/ur5_robot.urdf",  # base_link has two children (base, shoulder_link)
    "talos": "talos_data/robots/talos_full_v2.urdf",  # humanoid, 60 links, grippers with mimic joints
}


def _pin_q(model: pin.Model, t: tree.TreeModel, q: np.ndarray) -> np.ndarray:
    """Pinocchio's configuration for our ``q``: mimic joints (independent in pinocchio) set by hand."""
    values = dict(zip(t.variables, q))
    for joint, (src, mult, off) in t.mimic.items():
        values[joint] = mult * values[src] + off
    qp = pin.neutral(model)
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        theta = values[model.names[jid]]
        if jm.nq == 2:  # continuous joints are (cos θ, sin θ) in pinocchio
            qp[jm.idx_q : jm.idx_q + 2] = [np.cos(theta), np.sin(theta)]
        else:
            qp[jm.idx_q] = theta
    return qp


def _pin_frames(model: pin.Model, data: pin.Data, t: tree.TreeModel, q: np.ndarray) -> np.ndarray:
    pin.forwardKinematics(model, data, _pin_q(model, t, q))
    pin.updateFramePlacements(model, data)
    return np.array([data.oMf[model.getFrameId(f, pin.FrameType.BODY)].homogeneous for f in t.frames])


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def robot(request, erd_robots):
    path = erd_robots / ROBOTS[request.param]
    t = tree.tree_from_urdf(path.read_text())
    model = pin.buildModelFromUrdf(str(path))
    return request.param, t, model, model.createData()


def test_every_link_is_a_frame_parents_first(robot):
    name, t, model, _ = robot
    assert t.parent[0] == -1 and t.frames[0] == t.root and t.joint_types[0] == "root"
    assert all(0 <= t.parent[i] < i for i in range(1, t.n_frames))
    assert len(t.variables) + len(t.mimic) == model.njoints - 1  # pinocchio makes every moving joint a joint
    assert t.fixed_frames.sum() == sum(jt == "fixed" for jt in t.joint_types)
    if name == "ur5":
        base_link = t.frame_index("base_link")
        kids = {t.frames[i] for i in range(t.n_frames) if t.parent[i] == base_link}
        assert kids == {"base", "shoulder_link"}
    if name == "panda":
        assert dict(t.mimic) == {"panda_finger_joint2": ("panda_finger_joint1", 1.0, 0.0)}
        assert "panda_finger_joint2" not in t.variables


def test_fk_tree_matches_pinocchio_every_frame(robot):
    _, t, model, data = robot
    rng = np.random.default_rng(7)
    qs = rng.uniform(-2.0, 2.0, size=(6, len(t.variables)))
    batch = tree.fk_tree(t, qs)
    assert batch.shape == (6, t.n_frames, 4, 4)
    for q, ours in zip(qs, batch):
        ref = _pin_frames(model, data, t, q)
        np.testing.assert_allclose(ours, ref, atol=1e-9, rtol=0)
        np.testing.assert_allclose(tree.fk_tree(t, q), ref, atol=1e-9, rtol=0)  # single configuration


def test_local_transforms_are_pinocchios_parent_to_child(robot):
    _, t, model, data = robot
    q = np.random.default_rng(8).uniform(-2.0, 2.0, size=len(t.variables))
    ref = _pin_frames(model, data, t, q)
    local = tree.local_transforms(t, q)
    np.testing.assert_array_equal(local[0], np.eye(4))
    for i in range(1, t.n_frames):
        np.testing.assert_allclose(local[i], np.linalg.inv(ref[t.parent[i]]) @ ref[i], atol=1e-9, rtol=0)


def _same_rotation(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """max over rows of min(|qa - qb|, |qa + qb|): q and -q are one rotation."""
    return np.minimum(np.abs(qa - qb).max(axis=-1), np.abs(qa + qb).max(axis=-1)).max()


def test_local_poses_are_the_local_transforms_as_quaternions(robot, monkeypatch):
    _, t, _, _ = robot
    qs = np.random.default_rng(13).uniform(-3.0, 3.0, size=(4, len(t.variables)))
    local = tree.local_transforms(t, qs)
    xyz, quat = tree.local_poses(t, qs)
    assert xyz.shape == (4, t.n_frames, 3) and quat.shape == (4, t.n_frames, 4)
    np.testing.assert_allclose(xyz, local[..., :3, 3], atol=1e-12, rtol=0)
    ref = Rotation.from_matrix(local[..., :3, :3].reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(quat.shape)
    assert _same_rotation(quat, ref) < 1e-12 and (quat[..., 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-12)
    single = tree.local_poses(t, qs[2])
    np.testing.assert_allclose(single[1], quat[2], atol=1e-15)
    monkeypatch.setattr(_kernels, "tree_poses", None)
    twin = tree.local_poses(t, qs)
    np.testing.assert_allclose(twin[0], xyz, atol=1e-12, rtol=0)
    assert _same_rotation(twin[1], quat) < 1e-12


def test_batched_shapes_and_the_numpy_twin(robot, monkeypatch):
    _, t, _, _ = robot
    qs = np.random.default_rng(9).uniform(-3.0, 3.0, size=(2, 3, len(t.variables)))
    compiled, local = tree.fk_tree(t, qs), tree.local_transforms(t, qs)
    assert compiled.shape == local.shape == (2, 3, t.n_frames, 4, 4)
    np.testing.assert_allclose(compiled[1, 2], tree.fk_tree(t, qs[1, 2]), atol=1e-15)
    np.testing.assert_allclose(local[0, 1], tree.local_transforms(t, qs[0, 1]), atol=1e-15)
    monkeypatch.setattr(_kernels, "tree_fk", None)
    monkeypatch.setattr(_kernels, "tree_local", None)
    np.testing.assert_allclose(tree.fk_tree(t, qs), compiled, atol=1e-12, rtol=0)
    np.testing.assert_allclose(tree.local_transforms(t, qs), local, atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------------------------- mimic joints
MIMIC = """<robot name="mimic">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/>
  <joint name="ja" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0.1 0 0.2" rpy="0.3 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="jb" type="continuous"><parent link="a"/><child link="b"/><origin xyz="0 0.4 0" rpy="0 0.5 -0.2"/>
    <axis xyz="1 1 0"/></joint>
  <joint name="jm" type="revolute"><parent link="a"/><child link="c"/><origin xyz="0 0 0.3" rpy="0.1 0.2 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="ja" multiplier="-2" offset="0.3"/></joint>
  <joint name="jp" type="prismatic"><parent link="c"/><child link="d"/><origin xyz="0.2 0 0"/>
    <axis xyz="0 0 2"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="jm" multiplier="0.5" offset="-0.1"/></joint>
  <joint name="jf" type="fixed"><parent link="b"/><child link="e"/><origin xyz="0 0 0.05" rpy="3.1 0 0"/></joint>
</robot>"""


def _brute_force(xml: str, theta: dict[str, float]) -> dict[str, np.ndarray]:
    """T_root_link of every link by walking up the joints (stdlib XML + scipy), written without rbot code."""
    root = StdET.fromstring(xml)
    joint_of = {j.find("child").get("link"): j for j in root.findall("joint")}

    def local(j) -> np.ndarray:
        org = j.find("origin")
        T = np.eye(4)
        if org is not None:
            T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in org.get("rpy", "0 0 0").split()]).as_matrix()
            T[:3, 3] = [float(v) for v in org.get("xyz", "0 0 0").split()]
        ax = j.find("axis")
        a = np.array([float(v) for v in (ax.get("xyz") if ax is not None else "1 0 0").split()])
        a /= np.linalg.norm(a)
        M = np.eye(4)
        if j.get("type") in ("revolute", "continuous"):
            M[:3, :3] = Rotation.from_rotvec(a * theta[j.get("name")]).as_matrix()
        elif j.get("type") == "prismatic":
            M[:3, 3] = a * theta[j.get("name")]
        return T @ M

    def pose(link: str) -> np.ndarray:
        j = joint_of.get(link)
        return np.eye(4) if j is None else pose(j.find("parent").get("link")) @ local(j)

    return {ln.get("name"): pose(ln.get("name")) for ln in root.findall("link")}


def test_mimic_joints_against_brute_force():
    t = tree.tree_from_urdf(MIMIC)
    assert t.variables == ("ja", "jb")
    assert dict(t.mimic) == {"jm": ("ja", -2.0, 0.3), "jp": ("ja", -1.0, pytest.approx(0.05))}  # jp via jm
    for q in np.random.default_rng(10).uniform(-2, 2, size=(5, 2)):
        qa, qb = q
        qm = -2.0 * qa + 0.3
        ref = _brute_force(MIMIC, {"ja": qa, "jb": qb, "jm": qm, "jp": 0.5 * qm - 0.1})
        ours = tree.fk_tree(t, q)
        for name, T in zip(t.frames, ours):
            np.testing.assert_allclose(T, ref[name], atol=1e-12, rtol=0)


def test_mimic_against_pinocchio_with_the_mimic_resolved_by_hand():
    t = tree.tree_from_urdf(MIMIC)
    model = pin.buildModelFromXML(MIMIC)
    data = model.createData()
    for q in np.random.default_rng(11).uniform(-2, 2, size=(5, 2)):
        np.testing.assert_allclose(tree.fk_tree(t, q), _pin_frames(model, data, t, q), atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------------------------- refusals
def _robot(links: str, joints: str) -> str:
    return f'<robot name="r">{"".join(f"<link name={chr(34)}{n}{chr(34)}/>" for n in links.split())}{joints}</robot>'


def _j(name: str, parent: str, child: str, jtype: str = "revolute", extra: str = "") -> str:
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<axis xyz="0 0 1"/>{extra}</joint>')


@pytest.mark.parametrize(
    "xml, match",
    [
        (_robot("r a b c", _j("j0", "r", "a") + _j("j1", "b", "c") + _j("j2", "c", "b")), "cycle"),
        (_robot("a b", _j("j1", "a", "b") + _j("j2", "b", "a")), "cycle"),
        (_robot("a b c", _j("j1", "a", "b")), "several root links"),
        (_robot("a b", _j("j1", "a", "ghost")), "refers to link 'ghost'"),
        (_robot("a b c", _j("j1", "a", "b") + _j("j2", "a", "b")), "two parent joints"),
        (_robot("a b", _j("j1", "a", "b", extra='<mimic joint="nope"/>')), "bad mimic.*'nope'"),
        (_robot("a b c", _j("j1", "a", "b", "fixed") + _j("j2", "b", "c", extra='<mimic joint="j1"/>')),
         "bad mimic.*fixed"),
        (_robot("a b c", _j("j1", "a", "b", extra='<mimic joint="j2"/>')
                + _j("j2", "b", "c", extra='<mimic joint="j1"/>')), "bad mimic.*cycle"),
        (_robot("a b", _j("j1", "a", "b", extra='<mimic joint="j1" multiplier="x"/>')), "not a number"),
        (_robot("a b", _j("j1", "a", "b", "ball")), "unknown joint type 'ball'"),
        ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]><robot name="&x;"/>',
         "unsafe XML"),
    ],
)
def test_tree_from_urdf_refuses(xml, match):
    with pytest.raises(UrdfError, match=match):
        tree.tree_from_urdf(xml)


def test_floating_and_planar_joints_are_skipped_and_held_at_their_origin():
    xml = _robot("w b c", _j("free", "w", "b", "floating", '<origin xyz="1 2 3"/>')
                 + _j("slide", "b", "c", "planar", '<origin xyz="0 0 1"/>'))
    t = tree.tree_from_urdf(xml)
    assert t.skipped == (("free", "floating"), ("slide", "planar")) and t.variables == ()
    assert not t.fixed_frames.any()
    T = tree.fk_tree(t, np.zeros(0))
    np.testing.assert_allclose(T[t.frame_index("c"), :3, 3], [1, 2, 4])


def test_bad_joint_values_raise(monkeypatch):
    t = tree.tree_from_urdf(MIMIC)
    for fk, local in ((_kernels.tree_fk, _kernels.tree_local), (None, None)):
        monkeypatch.setattr(_kernels, "tree_fk", fk)
        monkeypatch.setattr(_kernels, "tree_local", local)
        monkeypatch.setattr(_kernels, "tree_poses", _kernels.tree_poses if fk is not None else None)
        for fn in (tree.fk_tree, tree.local_transforms, tree.local_poses):
            with pytest.raises(JointError, match=r"expected shape \(\.\.\., 2\)"):
                fn(t, np.zeros(3))
            with pytest.raises(JointError, match="NaN"):
                fn(t, [0.0, np.nan])
            with pytest.raises(JointError, match="NaN"):
                fn(t, [[0.0, 0.0], [np.inf, 0.0]])
