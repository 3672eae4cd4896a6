"""URDF importer: one safe parser (:func:`parse_urdf`) and the serial-chain model built from it.

The URDF is parsed with ``defusedxml`` (entity declarations, external entities and DTD tricks such as
"billion laughs" are refused) into a :class:`UrdfRobot`: its links and joints, checked to form a tree
(every joint names defined links, no link has two parents).  Two importers read that description:

- :func:`model_from_urdf_string` / :func:`model_from_urdf_file`: the serial chain ``base_frame -> tip_frame``
  as a :class:`rbot_kinematics.model.RobotModel` (this module);
- :func:`rbot_kinematics.tree.tree_from_urdf`: every link of the tree, for tree FK and /tf.

For the chain, ``base_frame`` defaults to the tree's root link and ``tip_frame`` to the single leaf reachable
from the base (if the tree branches below the base a tip must be given); a ``floating`` or ``planar`` joint or
a ``mimic`` joint on the chain, a missing frame, or a tip that is not below the base raise
:class:`rbot_kinematics.errors.UrdfError` with a clear message.

Joint kinematics follow the URDF spec: the joint frame is ``T_parent_joint = [[matrix_from_rpy(rpy), xyz], [0, 1]]``
(``R = Rz(yaw) Ry(pitch) Rx(roll)``) and the child link frame coincides with the joint frame at q = 0; the
motion is a rotation about (revolute, continuous) or translation along (prismatic) ``<axis xyz>`` (default
``1 0 0``, normalised) expressed in the joint frame.  At the home pose the space screw axis of a joint whose
frame is ``T_base_joint = (R, p)`` is ``[R a; -(R a) × p]`` (revolute) or ``[0; R a]`` (prismatic)
(RBOT101 eq. 5.3.6).  Continuous joints are revolute joints without position limits.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from xml.etree.ElementTree import ParseError

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml import ElementTree as SafeET

from rbot_geometry import rotations, se3

from .errors import ModelError, UrdfError
from .model import RobotModel

__all__ = ["UrdfJoint", "UrdfRobot", "parse_urdf", "model_from_urdf_string", "model_from_urdf_file", "JOINT_KINDS"]

#: URDF joint type -> the motion it has: "revolute", "prismatic" or "fixed" (floating/planar: kept as typed).
JOINT_KINDS = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic", "fixed": "fixed",
               "floating": "floating", "planar": "planar"}


@dataclass(frozen=True, eq=False)
class UrdfJoint:
    """One ``<joint>``: ``origin`` (4, 4) is ``T_parent_joint``; ``axis`` (3,) is unit for moving joints.

    ``mimic`` is ``(source joint, multiplier, offset)`` (q = multiplier * q_source + offset) or None; limits
    are ±inf / inf where the URDF gives none (continuous joints have no position limits).
    """

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True, eq=False)
class UrdfRobot:
    """A parsed URDF: ``links`` and ``joints`` in document order, ``parent_joint`` (child link -> joint)."""

    name: str
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]
    parent_joint: dict[str, UrdfJoint]

    def roots(self) -> list[str]:
        """Links without a parent joint (a valid robot has exactly one)."""
        return [ln for ln in self.links if ln not in self.parent_joint]

    def children(self) -> dict[str, list[str]]:
        """link -> its child links, in joint document order."""
        out: dict[str, list[str]] = {ln: [] for ln in self.links}
        for j in self.joints:
            out[j.parent].append(j.child)
        return out


# ---------------------------------------------------------------------------------------------- parsing
def _floats(text: str | None, count: int, default: tuple[float, ...], where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        vals = [float(t) for t in text.split()]
    except ValueError:
        raise UrdfError(f"{where}: expected {count} numbers, got {text!r}") from None
    if len(vals) != count or not np.all(np.isfinite(vals)):
        raise UrdfError(f"{where}: expected {count} finite numbers, got {text!r}")
    return np.array(vals)


def _number(el, attr: str, default: float, where: str) -> float:
    text = None if el is None else el.get(attr)
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise UrdfError(f"{where}: {attr}={text!r} is not a number") from None


def _xml_root(xml: str):
    if not isinstance(xml, (str, bytes)):
        raise UrdfError(f"URDF: expected the XML text as str, got {type(xml).__name__}")
    try:
        root = SafeET.fromstring(xml)
    except DefusedXmlException as exc:
        raise UrdfError(f"URDF refused: unsafe XML ({type(exc).__name__}: entity declarations and external "
                        f"references are not allowed)") from None
    except ParseError as exc:
        raise UrdfError(f"URDF is not well-formed XML: {exc}") from None
    if root.tag != "robot":
        raise UrdfError(f"URDF: root element must be <robot>, got <{root.tag}>")
    return root


def _joint(el, link_set: set[str]) -> UrdfJoint:
    """One ``<joint>`` element as a :class:`UrdfJoint` (origin, unit axis, limits, mimic)."""
    name, jtype = el.get("name"), el.get("type")
    where = f"URDF joint {name!r}"
    par, chi = el.find("parent"), el.find("child")
    if par is None or chi is None or par.get("link") is None or chi.get("link") is None:
        raise UrdfError(f"{where}: needs <parent link=...> and <child link=...>")
    for ln in (par.get("link"), chi.get("link")):
        if ln not in link_set:
            raise UrdfError(f"{where} refers to link {ln!r}, which is not defined")
    if jtype not in JOINT_KINDS:
        raise UrdfError(f"{where}: unknown joint type {jtype!r}; URDF knows {sorted(JOINT_KINDS)}")
    org = el.find("origin")
    xyz = _floats(None if org is None else org.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} origin xyz")
    rpy = _floats(None if org is None else org.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} origin rpy")
    ax = el.find("axis")
    axis = _floats(None if ax is None else ax.get("xyz"), 3, (1.0, 0.0, 0.0), f"{where} axis xyz")
    norm = np.linalg.norm(axis)
    if JOINT_KINDS[jtype] in ("revolute", "prismatic"):
        if norm < 1e-12:
            raise UrdfError(f"{where}: axis is the zero vector")
        axis = axis / norm
    lim = el.find("limit")
    bounded = jtype in ("revolute", "prismatic")
    mim = el.find("mimic")
    mimic = None
    if mim is not None:
        mimic = (mim.get("joint"), _number(mim, "multiplier", 1.0, f"{where} mimic"),
                 _number(mim, "offset", 0.0, f"{where} mimic"))
    return UrdfJoint(
        name=name, type=jtype, parent=par.get("link"), child=chi.get("link"),
        origin=se3.from_rotation_translation(rotations.matrix_from_rpy(rpy), xyz), axis=axis,
        lower=_number(lim, "lower", -np.inf, f"{where} <limit>") if bounded else -np.inf,
        upper=_number(lim, "upper", np.inf, f"{where} <limit>") if bounded else np.inf,
        velocity=_number(lim, "velocity", np.inf, f"{where} <limit>"), mimic=mimic,
    )


def parse_urdf(xml: str) -> UrdfRobot:
    """Parse URDF text safely into links and joints, checking names and that no link has two parents.

    Raises :class:`UrdfError` for unsafe or malformed XML, a ``<robot>``-less document, no links, duplicate
    link or joint names, a joint naming an undefined link, an unknown joint type, bad numbers, a zero axis,
    or a link with two parent joints.  (Roots, cycles and mimic sources are checked by the importers.)
    """
    root = _xml_root(xml)
    robot_name = root.get("name", "robot")
    links = tuple(el.get("name") for el in root.findall("link"))
    if not links:
        raise UrdfError(f"URDF {robot_name!r}: no <link> elements")
    if len(set(links)) != len(links):
        dup = sorted({n for n in links if links.count(n) > 1})
        raise UrdfError(f"URDF {robot_name!r}: duplicate link names {dup}")
    link_set = set(links)
    joints = tuple(_joint(el, link_set) for el in root.findall("joint"))
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise UrdfError(f"URDF {robot_name!r}: duplicate joint names {dup}")
    parent_joint: dict[str, UrdfJoint] = {}
    for j in joints:
        if j.child in parent_joint:
            raise UrdfError(f"URDF: link {j.child!r} has two parent joints ({parent_joint[j.child].name!r} and "
                            f"{j.name!r}); not a tree")
        parent_joint[j.child] = j
    return UrdfRobot(name=robot_name, links=links, joints=joints, parent_joint=parent_joint)


# ---------------------------------------------------------------------------------------------- the chain
def _chain_ends(robot: UrdfRobot, base_frame: str | None, tip_frame: str | None) -> tuple[str, str]:
    """``(base, tip)`` link names, with the defaults of :func:`model_from_urdf_string`."""
    links = list(robot.links)
    if base_frame is None:
        roots = robot.roots()
        if len(roots) != 1:
            raise UrdfError(f"URDF {robot.name!r}: expected one root link, found {roots}; give base_frame")
        base_frame = roots[0]
    elif base_frame not in links:
        raise UrdfError(f"URDF {robot.name!r}: base frame {base_frame!r} is not a link; links: {links}")
    if tip_frame is None:
        children = robot.children()
        node = base_frame
        while children[node]:
            if len(children[node]) > 1:
                raise UrdfError(f"URDF {robot.name!r}: the tree branches at link {node!r} (children "
                                f"{children[node]}); give tip_frame to pick the chain")
            node = children[node][0]
        tip_frame = node
    elif tip_frame not in links:
        raise UrdfError(f"URDF {robot.name!r}: tip frame {tip_frame!r} is not a link; links: {links}")
    return base_frame, tip_frame


def _path_joints(robot: UrdfRobot, base_frame: str, tip_frame: str) -> list[UrdfJoint]:
    """The joints from ``base_frame`` down to ``tip_frame``, base first (walked up from the tip)."""
    path: list[UrdfJoint] = []
    node = tip_frame
    while node != base_frame:
        j = robot.parent_joint.get(node)
        if j is None or len(path) > len(robot.joints):
            raise UrdfError(f"URDF {robot.name!r}: tip frame {tip_frame!r} is not below base frame {base_frame!r}")
        path.append(j)
        node = j.parent
    path.reverse()
    for j in path:
        if j.type in ("floating", "planar"):
            raise UrdfError(f"URDF joint {j.name!r} is {j.type}: only revolute, continuous, prismatic and fixed "
                            f"joints form a serial POE chain")
        if j.mimic is not None:
            raise UrdfError(f"URDF joint {j.name!r} is a mimic joint; mimic joints are not supported in a chain "
                            f"model (rbot_kinematics.tree handles them)")
    return path


def _chain_model(robot: UrdfRobot, path: list[UrdfJoint], base_frame: str, tip_frame: str) -> RobotModel:
    """Compose the joint frames along ``path`` into space screw axes and home poses (RBOT101 eq. 5.3.6)."""
    T = np.eye(4)
    frame_names, homes, counts = [base_frame], [np.eye(4)], [0]
    names, types, screws, lower, upper, velocity = [], [], [], [], [], []
    for j in path:
        T = T @ j.origin
        kind = JOINT_KINDS[j.type]
        if kind != "fixed":
            w = T[:3, :3] @ j.axis
            screws.append(np.concatenate([w, -np.cross(w, T[:3, 3])]) if kind == "revolute"
                          else np.concatenate([np.zeros(3), w]))
            names.append(j.name)
            types.append(kind)
            lower.append(j.lower)
            upper.append(j.upper)
            velocity.append(j.velocity)
        frame_names.append(j.child)
        homes.append(T.copy())
        counts.append(len(names))
    try:
        return RobotModel(
            name=robot.name, joint_names=tuple(names), joint_types=tuple(types),
            screw_axes=np.array(screws).reshape(len(names), 6).T, M=homes[-1], frame_names=tuple(frame_names),
            link_frames_home=np.array(homes), frame_joint_count=tuple(counts), base_frame=base_frame,
            tip_frame=tip_frame, lower=np.array(lower), upper=np.array(upper), velocity=np.array(velocity),
        )
    except UrdfError:
        raise
    except ModelError as exc:
        raise UrdfError(f"URDF {robot.name!r}: {exc}") from None


def model_from_urdf_string(xml: str, base_frame: str | None = None, tip_frame: str | None = None) -> RobotModel:
    """Import the serial chain ``base_frame`` -> ``tip_frame`` of a URDF as a :class:`RobotModel`.

    Frames in the model: every link on the path, base first, tip last (links after fixed joints included).
    """
    robot = parse_urdf(xml)
    base_frame, tip_frame = _chain_ends(robot, base_frame, tip_frame)
    return _chain_model(robot, _path_joints(robot, base_frame, tip_frame), base_frame, tip_frame)


def read_urdf_text(path) -> str:
    """The text of a URDF file; ModelError naming the path if it cannot be read."""
    p = pathlib.Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelError(f"cannot read URDF {str(p)!r}: {exc.strerror or exc}") from None


def model_from_urdf_file(path, base_frame: str | None = None, tip_frame: str | None = None) -> RobotModel:
    """As :func:`model_from_urdf_string`, reading ``path``."""
    return model_from_urdf_string(read_urdf_text(path), base_frame=base_frame, tip_frame=tip_frame)
