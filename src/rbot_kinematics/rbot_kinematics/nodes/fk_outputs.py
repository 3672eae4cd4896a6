"""What fk_node publishes, filled into messages built once per model: the /tf and /tf_static transforms of a
:class:`~rbot_kinematics.tree.TreeModel` (robot_state_publisher's output), the chain's ``~/link_poses`` and
``~/jacobian``, and the guard that refuses an oversized or deeply nested robot_description before it is parsed.

Each moving frame has one ``TransformStamped`` (parent link <- child link, names with ``frame_prefix``), made
when the model is set; a JointState only writes stamps, translations and rotations into them. The /tf poses come
from the core as translation + quaternion (:func:`rbot_kinematics.tree.local_poses`), and so do the chain's
(:func:`rbot_kinematics.poe.poses_all`). The cores
build rotations from unit axes, so they are rigid by construction and no per-message rigidity check is made.
"""
from __future__ import annotations

import struct
from xml.parsers import expat

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from tf2_msgs.msg import TFMessage

from rbot_geometry import rotations
from rbot_kinematics.errors import UrdfError
from rbot_kinematics.tree import TreeModel, local_poses

__all__ = ["DescriptionRefused", "check_description", "SerializedPoses", "TreeBroadcast", "fill_transforms",
           "chain_links", "ee_pose", "jacobian_msg", "MAX_DEPTH", "MAX_ELEMENTS"]

#: A URDF nests robot > joint > origin (4 levels, a few more with xacro leftovers); a document nesting deeper
#: than this is not a robot description.
MAX_DEPTH = 32
#: Elements in one robot_description (a 100-link humanoid with meshes, collisions and inertias has ~5,000).
MAX_ELEMENTS = 200_000


class DescriptionRefused(UrdfError):
    """A robot_description was refused before parsing: too large, too deeply nested, too many elements."""


def check_description(xml: str, max_bytes: int) -> None:
    """Refuse ``xml`` longer than ``max_bytes`` characters, nesting deeper than :data:`MAX_DEPTH` or with more
    than :data:`MAX_ELEMENTS` elements, in time linear in its length and memory bounded by the depth limit.

    The structure is streamed through expat without building a tree; it stops at the first limit crossed, and at
    an entity declaration (the parser proper refuses those too, with the reason).
    """
    if not isinstance(xml, str):
        raise DescriptionRefused(f"robot_description must be a string, got {type(xml).__name__}")
    if len(xml) > max_bytes:
        raise DescriptionRefused(f"robot_description has {len(xml)} characters, more than max_description_bytes "
                                 f"= {max_bytes}; refused before parsing")
    depth, count = 0, 0

    def start(_name, _attrs):
        nonlocal depth, count
        depth += 1
        count += 1
        if depth > MAX_DEPTH:
            raise DescriptionRefused(f"robot_description nests elements deeper than {MAX_DEPTH}; refused")
        if count > MAX_ELEMENTS:
            raise DescriptionRefused(f"robot_description has more than {MAX_ELEMENTS} elements; refused")

    def end(_name):
        nonlocal depth
        depth -= 1

    def entity(*_args):
        raise DescriptionRefused("robot_description declares entities; refused (URDF needs none)")

    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    parser.StartElementHandler, parser.EndElementHandler, parser.EntityDeclHandler = start, end, entity
    try:
        parser.Parse(xml, True)
    except expat.ExpatError:
        return  # not well-formed: the URDF parser reports it with its position


def _sentinel(pose: int, k: int) -> float:
    """A distinct value for number k of pose ``pose`` in a template (no real pose holds one)."""
    return (8 * pose + k + 1) * 1.0e297


class SerializedPoses:
    """A message of k stamped poses (a TFMessage of k transforms, or one PoseStamped), serialized once by rclpy,
    whose stamps and 7 numbers per pose (x, y, z, qx, qy, qz, qw) are rewritten in place for each publish.

    Publishing the bytes (``Publisher.publish(bytes)``) skips rclpy's conversion of the Python message, which is
    most of a 1 kHz node's own time (benchmarks/bench_nodes.py). Where each number sits is found by serializing
    the template with distinct sentinel values and locating them, so the layout is rclpy's, not ours.
    """

    def __init__(self, msg: TFMessage | PoseStamped) -> None:
        poses = [(t.header.stamp, t.transform.translation, t.transform.rotation) for t in msg.transforms] \
            if isinstance(msg, TFMessage) else [(msg.header.stamp, msg.pose.position, msg.pose.orientation)]
        for i, (stamp, p, r) in enumerate(poses):
            stamp.sec, stamp.nanosec = 0x5A5A0000 + i, 0x3C3C0000 + i
            p.x, p.y, p.z, r.x, r.y, r.z, r.w = (_sentinel(i, k) for k in range(7))
        self._buf = bytearray(serialize_message(msg))
        if self._buf[:2] != b"\x00\x01":  # little-endian CDR: the only layout the views below read
            raise ValueError(f"unexpected CDR encapsulation {bytes(self._buf[:4])!r}")
        values, stamps = [], []
        for i in range(len(poses)):
            first = self._buf.find(struct.pack("<d", _sentinel(i, 0)))
            stamp = self._buf.find(struct.pack("<iI", 0x5A5A0000 + i, 0x3C3C0000 + i))
            seven = b"".join(struct.pack("<d", _sentinel(i, k)) for k in range(7))
            if first < 4 or stamp < 0 or (first - 4) % 8 or stamp % 4 or self._buf[first:first + 56] != seven:
                raise ValueError(f"pose {i} not found in the serialized template")
            values.append((first - 4) // 8 + np.arange(7))
            stamps.append(stamp // 4 + np.arange(2))
        self._f64 = np.frombuffer(self._buf, dtype="<f8", offset=4, count=(len(self._buf) - 4) // 8)
        self._u32 = np.frombuffer(self._buf, dtype="<u4", count=len(self._buf) // 4)
        self._values, self._stamps = np.concatenate(values), np.array(stamps)  # (7k,), (k, 2)
        self._k = len(poses)

    def __len__(self) -> int:
        return self._k

    def fill(self, T: np.ndarray, stamp: Time) -> bytes:
        """The serialized message for poses ``T (k, 4, 4)`` (rigid), all stamped ``stamp``."""
        return self.fill_poses(T[:, :3, 3], rotations.quaternion_from_matrix(T[:, :3, :3]), stamp)

    def fill_poses(self, xyz: np.ndarray, q_wxyz: np.ndarray, stamp: Time) -> bytes:
        """The serialized message for translations ``xyz (k, 3)`` and unit quaternions ``q_wxyz (k, 4)``."""
        self._f64[self._values] = np.concatenate([xyz, q_wxyz[:, 1:], q_wxyz[:, :1]], axis=1).ravel()
        self._u32[self._stamps] = (stamp.sec & 0xFFFFFFFF, stamp.nanosec)
        return bytes(self._buf)


def fill_transforms(out: list[TransformStamped], T: np.ndarray, stamp: Time) -> None:
    """Write ``T (k, 4, 4)`` and ``stamp`` into the k preallocated ``out`` transforms (frame names untouched)."""
    quats = rotations.quaternion_from_matrix(T[:, :3, :3]).tolist()  # (w, x, y, z) rows
    positions = T[:, :3, 3].tolist()
    for t, p, q in zip(out, positions, quats):
        t.header.stamp = stamp
        tr, ro = t.transform.translation, t.transform.rotation
        tr.x, tr.y, tr.z = p
        ro.w, ro.x, ro.y, ro.z = q


def _transform(parent: str, child: str) -> TransformStamped:
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = parent, child
    return t


class TreeBroadcast:
    """The /tf and /tf_static messages of one tree, with ``prefix`` on every frame id.

    Moving frames are those a variable drives (revolute, continuous, prismatic, mimic); fixed frames go to
    /tf_static; floating and planar joints (``tree.skipped``) are on neither, as in robot_state_publisher, nor
    are the frames of the joints in ``exclude`` (another node publishes them).
    """

    _CACHE = 64  # distinct sets of joints per JointState kept as ready messages (a robot has a few publishers)

    def __init__(self, tree: TreeModel, prefix: str, exclude: frozenset[str] = frozenset()) -> None:
        self.tree = tree
        frames, parent = tree.frames, tree.parent
        ours = np.array([j not in exclude for j in tree.joint_names], dtype=bool)
        self._moving = np.flatnonzero((tree.variable_of >= 0) & ours)
        self._fixed = np.flatnonzero(tree.fixed_frames & ours)
        self._tf = {int(i): _transform(prefix + frames[parent[i]], prefix + frames[i]) for i in self._moving}
        self._static = [_transform(prefix + frames[parent[i]], prefix + frames[i]) for i in self._fixed]
        self._by_variable = [self._moving[tree.variable_of[self._moving] == v] for v in range(len(tree.variables))]
        self._messages: dict[tuple[int, ...], tuple[np.ndarray, SerializedPoses]] = {}

    @property
    def n_moving(self) -> int:
        return len(self._moving)

    def static_message(self, stamp: Time) -> TFMessage:
        """Every fixed joint's transform (its origin), stamped ``stamp``."""
        if len(self._fixed):
            fill_transforms(self._static, self.tree.origins[self._fixed], stamp)
        return TFMessage(transforms=self._static)

    def moving(self, q: np.ndarray, variables: tuple[int, ...]
               ) -> tuple[SerializedPoses, np.ndarray, np.ndarray] | None:
        """(the serialized TFMessage, translations (k, 3), quaternions (w, x, y, z) (k, 4)) of the frames that
        ``variables`` (indices into ``tree.variables``) drive, mimic joints included, at joint values ``q``
        (len(tree.variables),); None if they drive no frame. ``SerializedPoses.fill_poses`` gives the bytes."""
        hit = self._messages.get(variables)
        if hit is None:
            sel = np.unique(np.concatenate([self._by_variable[v] for v in variables])) if variables else []
            if len(sel) == 0:
                return None
            if len(self._messages) >= self._CACHE:
                self._messages.clear()
            template = TFMessage(transforms=[self._tf[int(i)] for i in sel])
            hit = self._messages[variables] = (sel, SerializedPoses(template))
        sel, serialized = hit
        # Joints outside ``variables`` may never have been heard of (NaN, split sources): no frame sent here
        # depends on them, so any finite value does.
        known = np.zeros(len(q), dtype=bool)
        known[list(variables)] = True
        q = np.where(known, q, 0.0)
        xyz, quat = local_poses(self.tree, q)  # straight from the joints: no matrix -> quaternion step
        return serialized, xyz[sel], quat[sel]


def chain_links(base: str, frames: tuple[str, ...], prefix: str) -> SerializedPoses:
    """``~/link_poses``: a TFMessage with ``T_base_frame`` of every chain frame (base first, tip last), each
    named by ``header.frame_id`` = base and ``child_frame_id`` = the frame, so every pose says which frame it is."""
    return SerializedPoses(TFMessage(transforms=[_transform(prefix + base, prefix + f) for f in frames]))


def ee_pose(base: str, prefix: str) -> SerializedPoses:
    """``~/ee_pose``: one PoseStamped in ``prefix + base``."""
    msg = PoseStamped()
    msg.header.frame_id = prefix + base
    return SerializedPoses(msg)


def jacobian_msg(J: np.ndarray, frame: str, joint_names) -> Float64MultiArray:
    """(6, n) [ω; v] rows -> Float64MultiArray, row-major; labels name the frame and the joints."""
    n = J.shape[1]
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=f"twist [wx wy wz vx vy vz] in {frame}", size=6, stride=6 * n),
        MultiArrayDimension(label="joints " + " ".join(joint_names), size=n, stride=n),
    ]
    msg.data = J.ravel().tolist()
    return msg
