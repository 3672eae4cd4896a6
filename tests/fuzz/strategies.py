"""Hypothesis strategies for the fuzz harness: PointCloud2, PoseArray, JointState, TFMessage and URDF strings.

Each strategy draws a :class:`Case`: a message, the node and topic it goes to, and its *kind*:

- ``good``: a well-formed message whose answer is known here, from a construction we did not compute with our
  code (a rigid motion we drew, pinocchio's forward kinematics); ``expect`` holds it;
- ``bad``: hostile or malformed; the node must not publish anything for its stamp as good;
- ``any``: legal but with no one right answer here (a partial JointState merged with earlier ones, TF traffic,
  hostile URDFs); only crashes and memory are judged.

Stamps are given by the harness (one unique stamp per case), so that an output can be traced to its input.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

__all__ = ["Case", "Scene", "joint_states", "pose_arrays", "fiducial_clouds", "scans", "tf_messages", "urdfs",
           "raw_cloud"]


@dataclass
class Case:
    node: str  # fk_node, paired_registration_node, icp_node
    topic: str
    msg: Any
    kind: str  # good | bad | any
    label: str
    expect: np.ndarray | None = None  # (4, 4) T the good answer must match
    stamp_ns: int = 0  # set by the harness
    extra: dict = field(default_factory=dict)


@dataclass
class Scene:
    """What the nodes were given: the URDF (with pinocchio's reference FK), the paired model, the ICP model."""

    joint_names: list[str]
    fk_reference: Any  # callable(names, positions) -> (4, 4) T_base_tip
    fiducials: np.ndarray  # (K, 3) paired model, row i = marker i
    icp_model: np.ndarray  # (M, 3) the model cloud icp_node was given


# ------------------------------------------------------------------------------------------------ helpers
_F = st.floats(allow_nan=True, allow_infinity=True, width=64)
_FINITE_SMALL = st.floats(-math.pi, math.pi, allow_nan=False)


def _rigid(draw, max_angle: float, max_shift: float) -> np.ndarray:
    axis = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 3)))
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    angle = draw(st.floats(0, max_angle))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    T[:3, 3] = draw(st.tuples(*[st.floats(-max_shift, max_shift)] * 3))
    return T


def raw_cloud(fields: list[tuple[str, int, int, int]], data: bytes, width: int, height: int = 1,
              point_step: int = 12, row_step: int | None = None, big: bool = False):
    """A PointCloud2 exactly as given (no checks): fields are (name, offset, datatype, count)."""
    from sensor_msgs.msg import PointCloud2, PointField

    msg = PointCloud2()
    msg.height, msg.width = height, width
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.is_bigendian = big
    msg.point_step = point_step
    msg.row_step = width * point_step if row_step is None else row_step
    msg.data = data
    msg.is_dense = False
    return msg


_XYZ = [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)]  # FLOAT32 x, y, z


def _xyz_cloud(points: np.ndarray, extra: tuple[str, np.ndarray] | None = None, big: bool = False):
    """FLOAT32 x, y, z (+ one FLOAT64 field) written by numpy's own packing, in the order asked."""
    order = ">" if big else "<"
    names, formats = ["x", "y", "z"], [order + "f4"] * 3
    fields = list(_XYZ)
    if extra is not None:
        names.append(extra[0])
        formats.append(order + "f8")
        fields.append((extra[0], 12, 8, 1))
    arr = np.empty(points.shape[0], dtype=np.dtype({"names": names, "formats": formats}))
    for i, n in enumerate("xyz"):
        arr[n] = points[:, i]
    if extra is not None:
        arr[extra[0]] = extra[1]
    return raw_cloud(fields, arr.tobytes(), points.shape[0], point_step=arr.dtype.itemsize, big=big)


@st.composite
def _hostile_cloud(draw) -> tuple[Any, str]:
    """A PointCloud2 that no reader should take as a good measurement."""
    choice = draw(st.sampled_from(["random_bytes", "lying_endian", "overlap", "collinear3", "nan", "huge",
                                   "short_data", "bad_steps", "bad_type", "empty"]))
    n = draw(st.integers(0, 400))
    if choice == "random_bytes":
        data = draw(st.binary(min_size=n * 12, max_size=n * 12))
        return raw_cloud(_XYZ, data, n), choice
    if choice == "lying_endian":  # little-endian bytes flagged big-endian (or the reverse)
        pts = np.asarray(draw(st.lists(st.tuples(*[st.floats(-2, 2)] * 3), min_size=12, max_size=60)))
        msg = _xyz_cloud(pts)
        msg.is_bigendian = not msg.is_bigendian
        return msg, choice
    if choice == "overlap":  # x, y, z sharing bytes
        offs = draw(st.sampled_from([(0, 0, 0), (0, 0, 8), (0, 2, 8), (0, 4, 4)]))
        data = np.random.default_rng(n).uniform(-1, 1, (max(n, 12), 3)).astype("<f4").tobytes()
        f = [("x", offs[0], 7, 1), ("y", offs[1], 7, 1), ("z", offs[2], 7, 1)]
        return raw_cloud(f, data, max(n, 12)), choice
    if choice == "collinear3":
        d = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 3))) + [0, 0, 1e-3]
        k = draw(st.integers(3, 40))
        return _xyz_cloud(np.outer(np.linspace(0.5, 1.5, k), d) + [0.1, 0.0, 1.0]), choice
    if choice == "nan":
        return _xyz_cloud(np.full((max(n, 1), 3), np.nan)), choice
    if choice == "huge":
        v = draw(st.sampled_from([1e30, 3.0e38, -1e20, 1e6]))
        pts = np.random.default_rng(n).uniform(-1, 1, (max(n, 20), 3)) * v
        return _xyz_cloud(pts), choice
    if choice == "short_data":
        return raw_cloud(_XYZ, bytes(draw(st.integers(0, 11))), draw(st.integers(1, 2**32 - 1))), choice
    if choice == "bad_steps":
        return raw_cloud(_XYZ, bytes(1200), 100, point_step=draw(st.integers(0, 11)),
                         row_step=draw(st.integers(0, 2000))), choice
    if choice == "bad_type":
        return raw_cloud([("x", 0, draw(st.integers(9, 255)), 1), ("y", 4, 7, 1), ("z", 8, 7, 1)], bytes(120),
                         10), choice
    return raw_cloud([], b"", 0), choice


# ------------------------------------------------------------------------------------------------ fk_node
@st.composite
def joint_states(draw, scene: Scene) -> Case:
    """JointStates for fk_node: complete ones (good, answer from pinocchio), partial ones (any), hostile ones."""
    from sensor_msgs.msg import JointState

    names = list(scene.joint_names)
    kind = draw(st.sampled_from(["good", "good", "good", "partial", "nan", "mismatch", "duplicate",
                                 "names_only", "empty", "unknown_only", "huge_values"]))
    msg = JointState()
    if kind in ("good", "huge_values", "nan", "mismatch", "duplicate", "names_only"):
        order = draw(st.permutations(names))
        q = np.array(draw(st.lists(_FINITE_SMALL, min_size=len(names), max_size=len(names))))
        extra = draw(st.lists(st.text("abcdefghij_", min_size=1, max_size=12), max_size=3, unique=True))
        extra = [e for e in extra if e not in names]
        msg.name = list(order) + extra
        pos = {n: float(v) for n, v in zip(names, q)}
        msg.position = [pos[n] for n in order] + [0.0] * len(extra)
        if draw(st.booleans()):
            msg.velocity = [0.1] * len(msg.name)
        if kind == "good":
            return Case("fk_node", "/joint_states", msg, "good", "complete",
                        scene.fk_reference(list(pos), np.array(list(pos.values()))))
        if kind == "huge_values":
            msg.position = [draw(st.sampled_from([1e300, -1e200, 5e15]))] * len(msg.name)
            return Case("fk_node", "/joint_states", msg, "any", kind)
        if kind == "nan":
            i = draw(st.integers(0, len(order) - 1))
            p = list(msg.position)
            p[i] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
            msg.position = p
        elif kind == "mismatch":
            msg.position = list(msg.position)[: draw(st.integers(1, len(msg.name) - 1))]
        elif kind == "duplicate":
            msg.name = list(msg.name) + [order[0]]
            msg.position = list(msg.position) + [0.0]
        elif kind == "names_only":
            msg.position = []
            msg.velocity = []
        return Case("fk_node", "/joint_states", msg, "bad", kind)
    if kind == "partial":
        sub = draw(st.lists(st.sampled_from(names), min_size=1, max_size=len(names) - 1, unique=True))
        msg.name = sub
        msg.position = draw(st.lists(_FINITE_SMALL, min_size=len(sub), max_size=len(sub)))
        return Case("fk_node", "/joint_states", msg, "any", kind)
    if kind == "unknown_only":
        msg.name = draw(st.lists(st.text("xyz0123456789", min_size=1, max_size=20), min_size=1, max_size=20,
                                 unique=True))
        msg.position = [0.0] * len(msg.name)
        return Case("fk_node", "/joint_states", msg, "any", kind)
    return Case("fk_node", "/joint_states", msg, "bad", "empty")


# ------------------------------------------------------------------------------------------------ paired
def _measured_from(model: np.ndarray, T_model_measured: np.ndarray) -> np.ndarray:
    """Markers in the tracker frame: model = R measured + t, so measured = R^T (model - t)."""
    R, t = T_model_measured[:3, :3], T_model_measured[:3, 3]
    return (model - t) @ R


@st.composite
def pose_arrays(draw, scene: Scene) -> Case:
    """PoseArrays for paired_registration_node's ~/measured: one entry per marker (NaN for unseen) or hostile."""
    from geometry_msgs.msg import Pose, PoseArray

    model = scene.fiducials
    k = model.shape[0]
    kind = draw(st.sampled_from(["good", "good", "good", "wrong_length", "all_nan", "garbage", "huge"]))
    T = _rigid(draw, math.pi, 2.0)
    xyz = _measured_from(model, T)
    if kind == "good":
        unseen = draw(st.lists(st.integers(0, k - 1), max_size=k - 3, unique=True))
        xyz[unseen] = np.nan
    elif kind == "wrong_length":
        xyz = xyz[: draw(st.sampled_from([0, 1, 2, k - 1]))] if draw(st.booleans()) else np.vstack([xyz, xyz[:1]])
    elif kind == "all_nan":
        xyz[:] = np.nan
    elif kind == "garbage":
        xyz = np.array(draw(st.lists(st.tuples(_F, _F, _F), min_size=k, max_size=k)))
    elif kind == "huge":
        xyz = xyz * draw(st.sampled_from([1e12, 1e200]))
    msg = PoseArray()
    poses = []
    for p in xyz:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        poses.append(pose)
    msg.poses = poses
    return Case("paired_registration_node", "/paired_registration_node/measured", msg,
                "good" if kind == "good" else "bad", f"poses_{kind}", T if kind == "good" else None)


@st.composite
def fiducial_clouds(draw, scene: Scene) -> Case:
    """PointCloud2s for ~/measured_cloud: with an ``id`` field (shuffled, partial) or hostile (huge ids ...)."""
    model = scene.fiducials
    k = model.shape[0]
    kind = draw(st.sampled_from(["good", "good", "id_2_63", "id_negative", "id_out_of_range", "id_repeat",
                                 "id_fraction", "hostile"]))
    if kind == "hostile":
        msg, label = draw(_hostile_cloud())
        return Case("paired_registration_node", "/paired_registration_node/measured_cloud", msg, "bad",
                    f"cloud_{label}")
    T = _rigid(draw, math.pi, 2.0)
    ids = np.array(draw(st.lists(st.integers(0, k - 1), min_size=3, max_size=k, unique=True)), dtype=np.float64)
    xyz = _measured_from(model[ids.astype(int)], T)
    if kind == "id_2_63":
        ids[draw(st.integers(0, ids.size - 1))] = draw(st.sampled_from([2.0**63, 2.0**64, 1e19, 2.0**63 + 2**11]))
    elif kind == "id_negative":
        ids[0] = draw(st.sampled_from([-1.0, -(2.0**63), -5.0]))
    elif kind == "id_out_of_range":
        ids[0] = float(k + draw(st.integers(0, 10**6)))
    elif kind == "id_repeat":
        ids[1] = ids[0]
    elif kind == "id_fraction":
        ids[0] += 0.5
    msg = _xyz_cloud(xyz, ("id", ids))
    return Case("paired_registration_node", "/paired_registration_node/measured_cloud", msg,
                "good" if kind == "good" else "bad", f"cloud_{kind}", T if kind == "good" else None)


# ------------------------------------------------------------------------------------------------ icp_node
@st.composite
def scans(draw, scene: Scene) -> Case:
    """Scans for icp_node: a drawn part of the model moved by a drawn small motion (good), or hostile."""
    kind = draw(st.sampled_from(["good", "good", "hostile", "hostile", "noise_in_box"]))
    model = scene.icp_model
    if kind == "hostile":
        msg, label = draw(_hostile_cloud())
        return Case("icp_node", "/icp_node/scan", msg, "bad", label)
    if kind == "noise_in_box":
        seed = draw(st.integers(0, 2**31))
        pts = np.random.default_rng(seed).uniform(model.min(0), model.max(0), (draw(st.integers(50, 500)), 3))
        return Case("icp_node", "/icp_node/scan", _xyz_cloud(pts), "bad", kind)
    T_model_scan = _rigid(draw, math.radians(5.0), 0.03)
    seed = draw(st.integers(0, 2**31))
    idx = np.random.default_rng(seed).choice(model.shape[0], size=min(model.shape[0], 3000), replace=False)
    scan = (model[idx] - T_model_scan[:3, 3]) @ T_model_scan[:3, :3]  # x_scan = inv(T_model_scan) x_model
    return Case("icp_node", "/icp_node/scan", _xyz_cloud(scan), "good", "model_part", T_model_scan)


# ------------------------------------------------------------------------------------------------ TF, URDF
_FRAME = st.text("abcdefghijklmnopqrstuvwxyz_/0123456789", min_size=0, max_size=24)


@st.composite
def tf_messages(draw) -> Any:
    """TFMessages with random frames, non-finite and zero quaternions, self-loops (judged: no crash)."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    msg = TFMessage()
    out = []
    for _ in range(draw(st.integers(0, 8))):
        t = TransformStamped()
        t.header.frame_id = draw(_FRAME)
        t.child_frame_id = draw(st.one_of(_FRAME, st.just(t.header.frame_id)))
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = draw(st.tuples(_F, _F, _F))
        q = draw(st.sampled_from([(0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0),
                                  (1e300, 1e300, 0.0, 0.0), (0.3, 0.1, -0.2, 0.9)]))
        t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = q
        out.append(t)
    msg.transforms = out
    return msg


_GOOD_LINK = '<link name="{0}"/>'


@st.composite
def urdfs(draw) -> str:
    """Hostile robot_description strings: no joints, cycles, missing links, bad numbers, XML bombs, noise."""
    kind = draw(st.sampled_from(["no_joints", "cycle", "missing_link", "bad_number", "bomb", "xxe", "noise",
                                 "unclosed", "two_roots", "deep"]))
    if kind == "no_joints":
        return '<robot name="r">' + "".join(_GOOD_LINK.format(f"l{i}") for i in range(draw(st.integers(0, 3)))) \
            + "</robot>"
    if kind == "cycle":
        return ('<robot name="r"><link name="a"/><link name="b"/>'
                '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>'
                '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
                '<joint name="j2" type="revolute"><parent link="b"/><child link="a"/><axis xyz="0 0 1"/>'
                '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>')
    if kind == "missing_link":
        return ('<robot name="r"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>'
                '<child link="nowhere"/><axis xyz="0 0 1"/></joint></robot>')
    if kind == "bad_number":
        v = draw(st.sampled_from(["nan", "inf", "1e999", "x", "", "0 0"]))
        return (f'<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
                f'<origin xyz="{v} 0 0"/><parent link="a"/><child link="b"/><axis xyz="0 0 {v}"/>'
                '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>')
    if kind == "bomb":
        ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(f'<!ENTITY {c} "&{p};&{p};&{p};&{p};&{p};&{p};&{p};&{p};">'
                                                     for p, c in zip("abcdefg", "bcdefgh"))
        return f'<?xml version="1.0"?><!DOCTYPE robot [{ents}]><robot name="&h;"><link name="a"/></robot>'
    if kind == "xxe":
        return ('<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
                '<robot name="&x;"><link name="a"/></robot>')
    if kind == "unclosed":
        return '<robot name="r"><link name="a">'
    if kind == "two_roots":
        return '<robot name="r"><link name="a"/><link name="b"/></robot>'
    if kind == "deep":
        d = draw(st.integers(100, 5000))
        return '<robot name="r">' + "<g>" * d + "</g>" * d + "</robot>"
    return draw(st.text(max_size=200))
