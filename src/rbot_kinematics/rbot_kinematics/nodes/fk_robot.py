"""The robot fk_node serves: its URDF tree (for /tf) and its chain (for the pose, twist and Jacobian outputs),
with the output templates made for it (:mod:`rbot_kinematics.nodes.fk_outputs`), built in one place from the
node's parameters or the robot_description topic."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbot_kinematics.errors import UrdfError
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import RobotModel
from rbot_kinematics.nodes.fk_outputs import (
    SerializedPoses,
    TreeBroadcast,
    chain_links,
    check_description,
    ee_pose,
)
from rbot_kinematics.poe import jacobian_body, jacobian_space, poses_all
from rbot_kinematics.tree import TreeModel, local_poses, tree_from_urdf
from rbot_kinematics.urdf import model_from_urdf_string, read_urdf_text

__all__ = ["Robot", "build_robot"]


@dataclass(frozen=True, eq=False)
class Robot:
    """One loaded robot: the tree (for /tf; None for a YAML chain) and the chain (None when it cannot be picked)."""

    tree: TreeModel | None
    chain: RobotModel | None
    names: tuple[str, ...]  # the joints a JointState sets, in merger order
    index: dict[str, int]  # name -> its place in ``names``
    chain_index: np.ndarray | None  # the chain's joints in ``names``
    urdf: str  # republished on robot_description ("" for a YAML chain or a topic description)
    note: str  # why there is no chain, if there is none
    chain_asked: bool  # base_frame or tip_frame was given: a missing chain is then worth a warning
    broadcast: TreeBroadcast | None
    links: SerializedPoses | None  # ~/link_poses, serialized
    ee: SerializedPoses | None  # ~/ee_pose, serialized


def _chain_of(urdf: str, base: str, tip: str) -> tuple[RobotModel | None, str]:
    """The chain of a URDF, or None and why not: like robot_state_publisher, a URDF tree is served on /tf and
    /tf_static whether or not it has the chain asked for (a launch's default UR frames on another robot's URDF)."""
    try:
        chain = model_from_urdf_string(urdf, base_frame=base or None, tip_frame=tip or None)
    except UrdfError as exc:
        return None, f"chain outputs off: {exc}"
    if chain.n_joints == 0:
        return None, f"chain outputs off: the chain {chain.base_frame} -> {chain.tip_frame} has no moving joints"
    return chain, ""


def _warm(tree: TreeModel | None, chain: RobotModel | None) -> None:
    """Run each core path once, so that compiling its loops (numba, the first call in a process, cached on disk
    after) happens while the model loads, not under the first JointStates."""
    if tree is not None and tree.variables:
        local_poses(tree, np.zeros(len(tree.variables)))
    if chain is not None:
        q = np.zeros(chain.n_joints)
        poses_all(chain, q)
        jacobian_body(chain, q)
        jacobian_space(chain, q)


def build_robot(urdf: str, model_path: str, base: str, tip: str, prefix: str, max_bytes: int,
                republish: bool, exclude: frozenset[str] = frozenset()) -> Robot | None:
    """The robot from the first source given (URDF text, then ``model_path``), or None when there is none;
    the transforms of the joints in ``exclude`` are not broadcast."""
    if not urdf and model_path.lower().endswith((".urdf", ".xml")):
        urdf = read_urdf_text(model_path)
    if urdf:
        check_description(urdf, max_bytes)
        tree = tree_from_urdf(urdf)
        if tree.n_frames == 1:
            raise UrdfError(f"URDF {tree.name!r} has no joints (one link, {tree.root!r}): nothing to publish")
        chain, note = _chain_of(urdf, base, tip)
        names = tree.variables
    elif model_path:
        tree, chain, note, urdf = None, load_model(model_path, base or None, tip or None), "", ""
        names = chain.joint_names
    else:
        return None
    _warm(tree, chain)
    index = {n: i for i, n in enumerate(names)}
    return Robot(
        tree=tree, chain=chain, names=names, index=index, urdf=urdf if republish else "", note=note,
        chain_asked=bool(base or tip),
        chain_index=None if chain is None else np.array([index[n] for n in chain.joint_names], dtype=np.intp),
        broadcast=None if tree is None else TreeBroadcast(tree, prefix, exclude),
        links=None if chain is None else chain_links(chain.base_frame, chain.frame_names, prefix),
        ee=None if chain is None else ee_pose(chain.base_frame, prefix),
    )
