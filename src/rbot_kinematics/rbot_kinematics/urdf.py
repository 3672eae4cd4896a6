"""URDF -> product-of-exponentials importer for serial chains.

The URDF is parsed with ``defusedxml`` (entity declarations, external entities and DTD tricks such as
"billion laughs" are refused).  The link tree is built from the ``<joint>`` elements; the chain is the path from
``base_frame`` to ``tip_frame`` (link names):

- ``base_frame`` defaults to the tree's root link;
- ``tip_frame`` defaults to the single leaf reachable from the base; if the tree branches below the base
  there is no single leaf and a tip must be given;
- a ``floating`` or ``planar`` joint on the chain, a ``mimic`` joint, an unknown joint type, a missing frame,
  or a tip that is not below the base raise :class:`rbot_kinematics.errors.UrdfError` with a clear message.

Joint kinematics follow the URDF spec: the joint frame is ``T_parent_joint = [[matrix_from_rpy(rpy), xyz], [0, 1]]``
(``R = Rz(yaw) Ry(pitch) Rx(roll)``) and the child link frame coincides with the joint frame at q = 0; the
motion is a rotation about (revolute, continuous) or translation along (prismatic) ``<axis xyz>`` (default
``1 0 0``, normalised) expressed in the joint frame.  At the home pose the space screw axis of a joint whose
frame is ``T_base_joint = (R, p)`` is ``[R a; -(R a) × p]`` (revolute) or ``[0; R a]`` (prismatic)
(RBOT101 eq. 5.3.6).  Continuous joints are revolute joints without position limits.
"""
from __future__ import annotations

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml import ElementTree as SafeET
from xml.etree.ElementTree import ParseError

from . import rotations, se3
from .errors import ModelError, UrdfError
from .model import RobotModel

__all__ = ["model_from_urdf_string"]

_MOVABLE = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}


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


def _parse(xml: str):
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


def model_from_urdf_string(xml: str, base_frame: str | None = None, tip_frame: str | None = None) -> RobotModel:
    """Import the serial chain ``base_frame`` -> ``tip_frame`` of a URDF as a :class:`RobotModel`.

    Frames in the model: every link on the path, base first, tip last (links after fixed joints included).
    """
    root = _parse(xml)
    robot_name = root.get("name", "robot")
    links = [el.get("name") for el in root.findall("link")]
    if not links:
        raise UrdfError(f"URDF {robot_name!r}: no <link> elements")
    link_set = set(links)
    parent_joint: dict[str, object] = {}
    children: dict[str, list[str]] = {name: [] for name in links}
    for j in root.findall("joint"):
        jname = j.get("name")
        par, chi = j.find("parent"), j.find("child")
        if par is None or chi is None or par.get("link") is None or chi.get("link") is None:
            raise UrdfError(f"URDF joint {jname!r}: needs <parent link=...> and <child link=...>")
        p, c = par.get("link"), chi.get("link")
        for ln in (p, c):
            if ln not in link_set:
                raise UrdfError(f"URDF joint {jname!r} refers to link {ln!r}, which is not defined")
        if c in parent_joint:
            raise UrdfError(f"URDF: link {c!r} has two parent joints; not a tree")
        parent_joint[c] = j
        children[p].append(c)

    roots = [ln for ln in links if ln not in parent_joint]
    if base_frame is None:
        if len(roots) != 1:
            raise UrdfError(f"URDF {robot_name!r}: expected one root link, found {roots}; give base_frame")
        base_frame = roots[0]
    elif base_frame not in link_set:
        raise UrdfError(f"URDF {robot_name!r}: base frame {base_frame!r} is not a link; links: {links}")
    if tip_frame is None:
        node = base_frame
        while children[node]:
            if len(children[node]) > 1:
                raise UrdfError(f"URDF {robot_name!r}: the tree branches at link {node!r} (children "
                                f"{children[node]}); give tip_frame to pick the chain")
            node = children[node][0]
        tip_frame = node
    elif tip_frame not in link_set:
        raise UrdfError(f"URDF {robot_name!r}: tip frame {tip_frame!r} is not a link; links: {links}")

    # Walk up from the tip to the base.
    path_joints = []
    node = tip_frame
    while node != base_frame:
        if node not in parent_joint:
            raise UrdfError(f"URDF {robot_name!r}: tip frame {tip_frame!r} is not below base frame {base_frame!r}")
        j = parent_joint[node]
        path_joints.append(j)
        node = j.find("parent").get("link")
    path_joints.reverse()

    T = np.eye(4)
    frame_names, homes, counts = [base_frame], [np.eye(4)], [0]
    names, types, screws, lower, upper, velocity = [], [], [], [], [], []
    for j in path_joints:
        jname, jtype = j.get("name"), j.get("type")
        where = f"URDF joint {jname!r}"
        if jtype in ("floating", "planar"):
            raise UrdfError(f"{where} is {jtype}: only revolute, continuous, prismatic and fixed joints form a "
                            f"serial POE chain")
        if jtype not in _MOVABLE and jtype != "fixed":
            raise UrdfError(f"{where}: unknown joint type {jtype!r}")
        if j.find("mimic") is not None:
            raise UrdfError(f"{where} is a mimic joint; mimic joints are not supported")
        org = j.find("origin")
        xyz = _floats(None if org is None else org.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} origin xyz")
        rpy = _floats(None if org is None else org.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} origin rpy")
        T = T @ se3.from_rotation_translation(rotations.matrix_from_rpy(rpy), xyz)
        if jtype in _MOVABLE:
            ax = j.find("axis")
            a = _floats(None if ax is None else ax.get("xyz"), 3, (1.0, 0.0, 0.0), f"{where} axis xyz")
            na = np.linalg.norm(a)
            if na < 1e-12:
                raise UrdfError(f"{where}: axis is the zero vector")
            w = T[:3, :3] @ (a / na)
            kind = _MOVABLE[jtype]
            screws.append(np.concatenate([w, -np.cross(w, T[:3, 3])]) if kind == "revolute"
                          else np.concatenate([np.zeros(3), w]))
            names.append(jname)
            types.append(kind)
            lim = j.find("limit")
            lo, hi, vel = -np.inf, np.inf, np.inf
            if lim is not None:
                try:
                    if jtype != "continuous":
                        lo = float(lim.get("lower", "-inf")) if lim.get("lower") is not None else -np.inf
                        hi = float(lim.get("upper", "inf")) if lim.get("upper") is not None else np.inf
                    vel = float(lim.get("velocity")) if lim.get("velocity") is not None else np.inf
                except ValueError:
                    raise UrdfError(f"{where}: <limit> attributes must be numbers") from None
            lower.append(lo)
            upper.append(hi)
            velocity.append(vel)
        frame_names.append(j.find("child").get("link"))
        homes.append(T.copy())
        counts.append(len(names))
    n = len(names)
    try:
        return RobotModel(
            name=robot_name,
            joint_names=tuple(names),
            joint_types=tuple(types),
            screw_axes=np.array(screws).reshape(n, 6).T,
            M=homes[-1],
            frame_names=tuple(frame_names),
            link_frames_home=np.array(homes),
            frame_joint_count=tuple(counts),
            base_frame=base_frame,
            tip_frame=tip_frame,
            lower=np.array(lower),
            upper=np.array(upper),
            velocity=np.array(velocity),
        )
    except UrdfError:
        raise
    except ModelError as exc:
        raise UrdfError(f"URDF {robot_name!r}: {exc}") from None
