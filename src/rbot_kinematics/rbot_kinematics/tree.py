"""Kinematic trees from URDF: every link's pose, with branches and mimic joints (robot_state_publisher's maths).

A :class:`TreeModel` holds every link of a URDF as a frame, root first and every parent before its children
(depth first, children in joint document order).  Frame ``i`` hangs off frame ``parent[i]`` through the URDF
joint ``joint_names[i]``:

    ``T_parent_i(θ) = T_parent_joint · e^{[S_i] θ}``,  ``S_i = [a; 0]`` (revolute, continuous) or ``[0; a]``
    (prismatic), ``a`` the unit ``<axis>`` in the joint frame (RBOT101 eq. 5.3.12),

which is what robot_state_publisher puts on /tf for that joint (:func:`local_transforms`).  The pose of every
frame in the root frame is the product of the local transforms down its branch, ``T_root_i = T_root_parent
T_parent_i`` (:func:`fk_tree`): the product of exponentials of each branch from the root.

Joint values: ``q`` (..., len(variables)) in ``variables`` order, the independent joints a JointState sets
(URDF document order, mimic joints excluded).  A mimic joint follows its source,
``θ = multiplier · q_source + offset`` (URDF ``<mimic>``; a mimic of a mimic is resolved to the independent
joint; a ``<mimic>`` on a fixed joint moves nothing and is ignored).  ``mimic`` maps each mimic joint to that
resolved source.  Fixed joints stay at their origin; ``floating`` and ``planar`` joints, which a JointState
cannot set, are kept fixed at their origin and listed in ``skipped`` (robot_state_publisher warns about them
and does not move them either).
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass

import numpy as np

from rbot_geometry import rotations, so3

from . import _kernels
from .errors import JointError, UrdfError
from .urdf import JOINT_KINDS, UrdfJoint, UrdfRobot, parse_urdf

__all__ = ["TreeModel", "tree_from_urdf", "tree_from_robot", "local_transforms", "local_poses", "fk_tree"]


@dataclass(frozen=True, eq=False)
class TreeModel:
    """A URDF link tree ready for FK (immutable; arrays are read-only).

    root:         the root link.
    frames:       (F,) every link, root first, every parent before its children.
    parent:       (F,) int, index of each frame's parent frame, -1 for the root.
    joint_names:  (F,) the URDF joint whose child is frame i ("" for the root).
    joint_types:  (F,) "root", "fixed", "revolute", "continuous", "prismatic", "floating" or "planar".
    variables:    (n,) the independent moving joints, URDF order (what ``q`` holds).
    mimic:        {mimic joint: (source joint, multiplier, offset)}, the source resolved to a variable.
    fixed_frames: (F,) bool, frames whose parent joint is ``fixed`` (for /tf_static).
    skipped:      ((joint, type), ...) floating/planar joints, held at their origin.
    name:         the URDF robot name.
    origins:      (F, 4, 4) ``T_parent_joint`` of each frame's joint (identity for the root).
    axes:         (F, 3) unit joint axis in the joint frame (zero for frames that do not move).
    variable_of:  (F,) int, index into ``variables`` driving frame i (-1 if none).
    multiplier, offset: (F,) ``θ_i = multiplier_i · q[variable_of_i] + offset_i`` (0, 0 if none).
    """

    root: str
    frames: tuple[str, ...]
    parent: np.ndarray
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    variables: tuple[str, ...]
    mimic: types.MappingProxyType
    fixed_frames: np.ndarray
    skipped: tuple[tuple[str, str], ...]
    name: str
    origins: np.ndarray
    axes: np.ndarray
    variable_of: np.ndarray
    multiplier: np.ndarray
    offset: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def frame_index(self, name: str) -> int:
        """Index of frame ``name``; UrdfError listing the frames if it is not one."""
        try:
            return self.frames.index(name)
        except ValueError:
            raise UrdfError(f"frame {name!r} is not in tree {self.name!r}; frames: {list(self.frames)}") from None


# ---------------------------------------------------------------------------------------------- building
def _depth_first(robot: UrdfRobot) -> list[str]:
    """Links root first, parents before children; UrdfError on several roots or a cycle."""
    roots = robot.roots()
    if len(roots) != 1:
        what = "no root link (every link has a parent: the joints form a cycle)" if not roots else \
            f"several root links {roots} (a URDF tree has one)"
        raise UrdfError(f"URDF {robot.name!r}: {what}")
    children = robot.children()
    order, stack = [], [roots[0]]
    while stack:
        link = stack.pop()
        order.append(link)
        stack.extend(reversed(children[link]))
    if len(order) != len(robot.links):
        cut = sorted(set(robot.links) - set(order))
        raise UrdfError(f"URDF {robot.name!r}: links {cut} are not below the root {roots[0]!r}; "
                        f"their joints form a cycle")
    return order


def _resolve_mimic(robot: UrdfRobot, joint: UrdfJoint, variables: set[str]) -> tuple[str, float, float]:
    """``(independent source, multiplier, offset)`` of a mimic joint, following mimics of mimics."""
    by_name = {j.name: j for j in robot.joints}
    mult, off, seen, cur = 1.0, 0.0, {joint.name}, joint
    while cur.mimic is not None:
        src, m, o = cur.mimic
        where = f"URDF joint {joint.name!r}: bad mimic"
        if not (np.isfinite(m) and np.isfinite(o)):
            raise UrdfError(f"{where}: multiplier {m} and offset {o} must be finite")
        if src is None or src not in by_name:
            raise UrdfError(f"{where}: source joint {src!r} is not a joint of this URDF")
        if src in seen:
            raise UrdfError(f"{where}: mimic joints form a cycle through {sorted(seen)}")
        # θ_joint = mult · θ_cur + off and θ_cur = m · θ_src + o
        mult, off = mult * m, off + mult * o
        seen.add(src)
        cur = by_name[src]
    if cur.name not in variables:
        raise UrdfError(f"URDF joint {joint.name!r}: bad mimic: source {cur.name!r} is a {cur.type} joint, "
                        f"not one a JointState sets")
    return cur.name, mult, off


def tree_from_robot(robot: UrdfRobot) -> TreeModel:
    """The :class:`TreeModel` of a parsed URDF (:func:`rbot_kinematics.urdf.parse_urdf`)."""
    order = _depth_first(robot)
    index = {link: i for i, link in enumerate(order)}
    joints = [robot.parent_joint.get(link) for link in order]
    movable = [j for j in robot.joints if JOINT_KINDS[j.type] in ("revolute", "prismatic")]
    variables = tuple(j.name for j in movable if j.mimic is None)
    var_index = {name: k for k, name in enumerate(variables)}
    # A <mimic> on a fixed, floating or planar joint moves nothing (robot_state_publisher ignores it too).
    mimic = {j.name: _resolve_mimic(robot, j, set(variables)) for j in movable if j.mimic is not None}
    F = len(order)
    origins, axes = np.tile(np.eye(4), (F, 1, 1)), np.zeros((F, 3))
    variable_of, multiplier, offset = np.full(F, -1, dtype=np.intp), np.zeros(F), np.zeros(F)
    for i, j in enumerate(joints):
        if j is None:
            continue
        origins[i] = j.origin
        kind = JOINT_KINDS[j.type]
        if kind not in ("revolute", "prismatic"):
            continue
        axes[i] = j.axis
        src, m, o = mimic.get(j.name, (j.name, 1.0, 0.0))
        variable_of[i], multiplier[i], offset[i] = var_index[src], m, o
    arrays = [np.array([index[j.parent] if j else -1 for j in joints], dtype=np.intp),
              np.array([j is not None and j.type == "fixed" for j in joints]), origins, axes, variable_of,
              multiplier, offset]
    for a in arrays:
        a.setflags(write=False)
    parent, fixed, origins, axes, variable_of, multiplier, offset = arrays
    return TreeModel(
        root=order[0], frames=tuple(order), parent=parent,
        joint_names=tuple(j.name if j else "" for j in joints),
        joint_types=tuple(j.type if j else "root" for j in joints), variables=variables,
        mimic=types.MappingProxyType(mimic), fixed_frames=fixed,
        skipped=tuple((j.name, j.type) for j in joints if j is not None and j.type in ("floating", "planar")),
        name=robot.name, origins=origins, axes=axes, variable_of=variable_of, multiplier=multiplier, offset=offset,
    )


def tree_from_urdf(xml: str) -> TreeModel:
    """The :class:`TreeModel` of URDF text (parsed safely, as the chain importer does).

    Raises :class:`UrdfError` for unsafe or malformed XML, missing links, a link with two parents, several
    roots, a cycle, or a bad mimic (unknown, fixed or cyclic source, non-moving mimic joint).
    """
    return tree_from_robot(parse_urdf(xml))


# ---------------------------------------------------------------------------------------------- FK
class _TreePlan:
    """Per-tree arrays for the FK loops: ``T_parent_i = O + sin θ O·A + (1 - cos θ) O·B + θ O·C``.

    With ``K = hat(a)``: revolute ``e^{[S] θ} = I + sin θ [[K, 0]] + (1 - cos θ) [[K², 0]]``; prismatic
    ``I + θ [[0, a]]``; so ``O e^{[S] θ}`` is linear in (sin θ, 1 - cos θ, θ) with the products O·A precomputed.
    ``packed`` holds one row per frame for the compiled loop (columns: :mod:`._kernels`' ``TREE_*``).
    """

    def __init__(self, tree: TreeModel):
        F = tree.n_frames
        basis = np.zeros((F, 3, 4, 4))
        kind = np.zeros(F)
        for i in range(F):
            a = tree.axes[i]
            if not a.any():
                continue
            if tree.joint_types[i] == "prismatic":
                basis[i, 2, :3, 3] = a
                kind[i] = 2.0
            else:
                K = so3.hat(a)
                basis[i, 0, :3, :3] = K
                basis[i, 1, :3, :3] = K @ K
                kind[i] = 1.0
        self.O = np.ascontiguousarray(tree.origins)
        self.OB = tree.origins[:, None] @ basis  # (F, 3, 4, 4): O·A, O·B, O·C
        coefs = np.concatenate([self.O[:, None, :3], self.OB[:, :, :3]], axis=1).reshape(F, 48)
        self.packed = np.ascontiguousarray(np.column_stack(
            [tree.parent, tree.variable_of, tree.multiplier, tree.offset, kind, coefs]).astype(np.float64))
        self.scale = np.stack([tree.multiplier, tree.offset], axis=1)
        self.n = len(tree.variables)
        self.F = F
        self.q_shape, self.out_shape, self.out4_shape = (1, self.n), (F, 4, 4), (1, F, 4, 4)
        self.parent = [int(p) for p in tree.parent]
        self.var = np.where(tree.variable_of < 0, self.n, tree.variable_of)  # -1 -> an appended zero column
        # local_poses: the origin as (quaternion, translation) and the direction the joint acts along (the axis in
        # the joint frame for a revolute joint, in the parent frame for a prismatic one); columns: POSE_* of _kernels.
        self.kind = kind
        self.q_origin = rotations.quaternion_from_matrix(tree.origins[:, :3, :3])
        self.direction = np.where((kind == 2.0)[:, None], np.einsum("fij,fj->fi", tree.origins[:, :3, :3], tree.axes),
                                  tree.axes)
        self.packed_pose = np.ascontiguousarray(np.column_stack(
            [tree.variable_of, tree.multiplier, tree.offset, kind, self.q_origin, tree.origins[:, :3, 3],
             self.direction]).astype(np.float64))


def _plan(tree: TreeModel) -> _TreePlan:
    """The tree's FK plan, built on first use and kept on the (immutable) tree itself."""
    plan = tree.__dict__.get("_fk_plan")
    if plan is None:
        plan = _TreePlan(tree)
        object.__setattr__(tree, "_fk_plan", plan)
    return plan


def _joint_values(tree: TreeModel, q, plan: _TreePlan) -> np.ndarray:
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != plan.n:
        raise JointError(f"q: expected shape (..., {plan.n}) for the variables {list(tree.variables)}, got {a.shape}")
    return a


def _check_finite(q: np.ndarray) -> None:
    if not np.isfinite(q).all():
        raise JointError("q: contains NaN or inf")


def _local_numpy(plan: _TreePlan, q: np.ndarray) -> np.ndarray:
    """(..., F, 4, 4) local transforms by numpy, q (..., n)."""
    qq = np.concatenate([q, np.zeros(q.shape[:-1] + (1,))], axis=-1)
    theta = qq[..., plan.var] * plan.scale[:, 0] + plan.scale[:, 1]
    coef = np.stack([np.sin(theta), 1.0 - np.cos(theta), theta], axis=-1)  # (..., F, 3)
    return plan.O + np.einsum("...fk,fkij->...fij", coef, plan.OB)


def local_transforms(tree: TreeModel, q) -> np.ndarray:
    """``T_parent_frame(q)`` for every frame: what robot_state_publisher broadcasts per joint.

    q: (..., len(tree.variables)) in ``tree.variables`` order -> (..., F, 4, 4); the root's row is the identity.
    """
    return _run(tree, q, _kernels.tree_local, _local_numpy)


def _fk_numpy(plan: _TreePlan, q: np.ndarray) -> np.ndarray:
    L = _local_numpy(plan, q)
    out = np.empty_like(L)
    out[..., 0, :, :] = L[..., 0, :, :]
    for i in range(1, plan.F):
        np.matmul(out[..., plan.parent[i], :, :], L[..., i, :, :], out=out[..., i, :, :])
    return out


def fk_tree(tree: TreeModel, q) -> np.ndarray:
    """``T_root_frame(q)`` for every frame of the tree: the product of the local transforms down each branch.

    q: (..., len(tree.variables)) in ``tree.variables`` order -> (..., F, 4, 4) (frame 0, the root: identity).
    Compiled (numba) when available; the numpy loop gives the same answer.
    """
    return _run(tree, q, _kernels.tree_fk, _fk_numpy)


def _run(tree: TreeModel, q, kernel, numpy_twin) -> np.ndarray:
    """(..., F, 4, 4) from the compiled ``kernel`` (which checks finiteness itself), or from the numpy twin."""
    plan = _plan(tree)
    qa = _joint_values(tree, q, plan)
    if kernel is None:
        _check_finite(qa)
        return numpy_twin(plan, qa)
    if qa.ndim == 1:  # one configuration: the shapes are known, no batch bookkeeping
        out = np.empty(plan.out_shape)
        bad = kernel(qa.reshape(plan.q_shape), plan.packed, out.reshape(plan.out4_shape))
    else:
        lead = qa.shape[:-1]
        out = np.empty(lead + plan.out_shape)
        bad = kernel(qa.reshape((math.prod(lead), plan.n)), plan.packed, out.reshape((-1,) + plan.out_shape))
    if bad:
        raise JointError("q: contains NaN or inf")
    return out


def _poses_numpy(plan: _TreePlan, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    qq = np.concatenate([q, np.zeros(q.shape[:-1] + (1,))], axis=-1)
    theta = qq[..., plan.var] * plan.scale[:, 0] + plan.scale[:, 1]  # (..., F)
    half = np.where(plan.kind == 1.0, 0.5 * theta, 0.0)
    c, s = np.cos(half), np.sin(half)
    qw, qv = plan.q_origin[:, 0], plan.q_origin[:, 1:]
    jv = s[..., None] * plan.direction  # the joint's rotation (c, jv); the identity where it does not rotate
    w = qw * c - np.einsum("fi,...fi->...f", qv, jv)
    v = qw[:, None] * jv + c[..., None] * qv + np.cross(qv, jv)
    quat = np.concatenate([w[..., None], v], axis=-1)
    quat = np.where(w[..., None] < 0.0, -quat, quat)
    xyz = plan.O[:, :3, 3] + np.where(plan.kind == 2.0, theta, 0.0)[..., None] * plan.direction
    return xyz, quat


def local_poses(tree: TreeModel, q) -> tuple[np.ndarray, np.ndarray]:
    """:func:`local_transforms` as ``(translation (..., F, 3), quaternion (w, x, y, z) (..., F, 4))``, what a
    TransformStamped holds, computed without a matrix -> quaternion step.

    Revolute: ``q_parent_i = q_origin ⊗ (cos θ/2, sin θ/2 a)``, translation the origin's; prismatic: the origin's
    rotation, translation ``p_origin + R_origin a θ``; fixed: the origin.  Quaternions have ``w >= 0``.
    """
    plan = _plan(tree)
    qa = _joint_values(tree, q, plan)
    kernel = _kernels.tree_poses
    if kernel is None:
        _check_finite(qa)
        return _poses_numpy(plan, qa)
    lead = qa.shape[:-1]
    xyz, quat = np.empty(lead + (plan.F, 3)), np.empty(lead + (plan.F, 4))
    flat = qa.reshape((math.prod(lead), plan.n))
    if kernel(flat, plan.packed_pose, xyz.reshape((-1, plan.F, 3)), quat.reshape((-1, plan.F, 4))):
        raise JointError("q: contains NaN or inf")
    return xyz, quat
