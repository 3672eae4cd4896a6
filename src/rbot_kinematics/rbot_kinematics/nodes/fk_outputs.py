"""What fk_node publishes, filled into messages built once per model: the /tf and /tf_static transforms of a
:class:`~rbot_kinematics.tree.TreeModel` (robot_state_publisher's output), the chain's ``~/link_poses`` and
``~/jacobian``, and the guard that refuses an oversized or deeply nested robot_description before it is parsed.

Each moving frame has one ``TransformStamped`` (parent link <- child link, names with ``frame_prefix``), made
when the model is set; a JointState only writes stamps, translations and rotations into them. The transforms come
from the core (:func:`rbot_kinematics.tree.local_transforms`), the quaternions from
:func:`rbot_kinematics.rotations.quaternion_from_matrix`; the core builds rotations from unit axes, so they are
rigid by construction and no per-message rigidity check is made.
"""
from __future__ import annotations

from xml.parsers import expat

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from tf2_msgs.msg import TFMessage

from rbot_kinematics import rotations
from rbot_kinematics.errors import UrdfError
from rbot_kinematics.tree import TreeModel, local_transforms

__all__ = ["DescriptionRefused", "check_description", "TreeBroadcast", "fill_transforms", "ChainLinks",
           "jacobian_msg", "MAX_DEPTH", "MAX_ELEMENTS"]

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
    /tf_static; floating and planar joints (``tree.skipped``) are on neither, as in robot_state_publisher.
    """

    _CACHE = 64  # distinct sets of joints per JointState kept as ready messages (a robot has a few publishers)

    def __init__(self, tree: TreeModel, prefix: str) -> None:
        self.tree = tree
        frames, parent = tree.frames, tree.parent
        self._moving = np.flatnonzero(tree.variable_of >= 0)
        self._fixed = np.flatnonzero(tree.fixed_frames)
        self._tf = {int(i): _transform(prefix + frames[parent[i]], prefix + frames[i]) for i in self._moving}
        self._static = [_transform(prefix + frames[parent[i]], prefix + frames[i]) for i in self._fixed]
        self._by_variable = [self._moving[tree.variable_of[self._moving] == v] for v in range(len(tree.variables))]
        self._messages: dict[tuple[int, ...], tuple[np.ndarray, TFMessage]] = {}

    @property
    def n_moving(self) -> int:
        return len(self._moving)

    def static_message(self, stamp: Time) -> TFMessage:
        """Every fixed joint's transform (its origin), stamped ``stamp``."""
        if len(self._fixed):
            fill_transforms(self._static, self.tree.origins[self._fixed], stamp)
        return TFMessage(transforms=self._static)

    def moving_message(self, q: np.ndarray, variables: tuple[int, ...], stamp: Time) -> TFMessage | None:
        """The transforms of the frames that ``variables`` (indices into ``tree.variables``) drive, mimic joints
        included, at joint values ``q`` (len(tree.variables),); None if they drive no frame."""
        hit = self._messages.get(variables)
        if hit is None:
            sel = np.unique(np.concatenate([self._by_variable[v] for v in variables])) if variables else []
            if len(sel) == 0:
                return None
            if len(self._messages) >= self._CACHE:
                self._messages.clear()
            hit = self._messages[variables] = (sel, TFMessage(transforms=[self._tf[int(i)] for i in sel]))
        sel, msg = hit
        fill_transforms(msg.transforms, local_transforms(self.tree, q)[sel], stamp)
        return msg


class ChainLinks:
    """``~/link_poses``: a TFMessage with ``T_base_frame`` of every chain frame (base first, tip last), each
    named by ``header.frame_id`` = base and ``child_frame_id`` = the frame, so every pose says which frame it is."""

    def __init__(self, base: str, frames: tuple[str, ...], prefix: str) -> None:
        self.msg = TFMessage(transforms=[_transform(prefix + base, prefix + f) for f in frames])

    def fill(self, T: np.ndarray, stamp: Time) -> TFMessage:
        fill_transforms(self.msg.transforms, T, stamp)
        return self.msg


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
