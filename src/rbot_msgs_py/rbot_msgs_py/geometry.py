"""geometry_msgs (Pose, Transform, their Stamped forms, PoseArray) <-> numpy.

Conventions (CONVENTIONS.md):
  - homogeneous transforms are (4, 4) float64 and named ``T_target_source``: ``T_a_b`` maps points given in
    frame b into frame a, and ``T_a_b @ T_b_c == T_a_c``;
  - quaternions in numpy are (w, x, y, z), Hamilton, unit norm. geometry_msgs stores x, y, z, w; this module is
    the only place that reorders, and it does so field by field (``q.w``, ``q.x``…), never by position;
  - metres.

A ``PoseStamped`` with ``header.frame_id = "map"`` gives ``T_map_body``; a ``TransformStamped`` with
``header.frame_id = a`` and ``child_frame_id = b`` gives ``T_a_b`` (tf2's meaning: the child frame's pose in the
parent frame).

Quaternions read from messages are normalised; a zero, near-zero (norm < 1e-9) or non-finite quaternion raises
PoseError. Matrices written to messages must be rigid: finite, bottom row [0, 0, 0, 1], and a rotation block with
``||R^T R - I||_max <= atol`` and ``det R > 0`` (atol defaults to 1e-6); otherwise PoseError names the
deviation. Quaternions written to messages are canonical (w >= 0).

The maths is rbot_kinematics' (the one rigidity check ``se3.check_rigid``, the one quaternion <-> matrix pair in
``rotations``); this module only reorders fields and turns their errors into PoseError.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Quaternion, Transform, TransformStamped
from std_msgs.msg import Header

from rbot_geometry import rotations, se3
from rbot_geometry.errors import NotRigidError
from rbot_msgs_py.time import ns_to_time, time_to_ns

__all__ = [
    "RIGID_ATOL",
    "PoseError",
    "check_rigid",
    "fiducials_from_pose_array",
    "matrices_to_poses",
    "matrix_to_pose",
    "matrix_to_pose_stamped",
    "matrix_to_transform",
    "matrix_to_transform_stamped",
    "numpy_to_pose_array",
    "pose_array_positions",
    "pose_array_to_numpy",
    "pose_stamped_to_matrix",
    "pose_to_matrix",
    "quaternion_msg_to_wxyz",
    "transform_stamped_to_matrix",
    "transform_to_matrix",
    "wxyz_to_quaternion_msg",
]

#: Default tolerance on ``max |R^T R - I|`` for a matrix to count as a rotation (rbot_geometry.se3's).
RIGID_ATOL = se3.RIGID_ATOL
_MIN_QUAT_NORM = 1e-9


class PoseError(ValueError):
    """A quaternion is zero/non-finite, a matrix is not a rigid transform, or arrays have the wrong shape."""


# ---------------------------------------------------------------------------------------------------------------
# quaternions
# ---------------------------------------------------------------------------------------------------------------

def _normalised_wxyz(q: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(q)):
        raise PoseError(f"{what}: quaternion (w, x, y, z) = {q.tolist()} is not finite")
    norm = float(np.linalg.norm(q))
    if norm < _MIN_QUAT_NORM:
        raise PoseError(f"{what}: quaternion (w, x, y, z) = {q.tolist()} has norm {norm:.3g}; it must be non-zero")
    return q / norm


def quaternion_msg_to_wxyz(q: Quaternion, what: str = "orientation") -> np.ndarray:
    """(4,) float64 unit (w, x, y, z) from a geometry_msgs/Quaternion (x, y, z, w), normalised."""
    return _normalised_wxyz(np.array([q.w, q.x, q.y, q.z], dtype=np.float64), what)


def wxyz_to_quaternion_msg(q_wxyz: np.ndarray, what: str = "quaternion") -> Quaternion:
    """geometry_msgs/Quaternion from (4,) (w, x, y, z); normalised, sign made canonical (w >= 0)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,):
        raise PoseError(f"{what}: expected a (4,) quaternion (w, x, y, z), got shape {q.shape}")
    q = _normalised_wxyz(q, what)
    if q[0] < 0:
        q = -q
    return Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))


# ---------------------------------------------------------------------------------------------------------------
# matrices
# ---------------------------------------------------------------------------------------------------------------

def check_rigid(T: np.ndarray, *, atol: float = RIGID_ATOL) -> np.ndarray:
    """T as a (4, 4) float64 copy after checking it is a rigid transform; raises PoseError saying why not.

    The check is :func:`rbot_geometry.se3.check_rigid`.
    """
    try:
        M = se3.check_rigid(T, atol=atol, name="transform")
    except NotRigidError as exc:
        raise PoseError(str(exc)) from None
    if M.shape != (4, 4):
        raise PoseError(f"transform must be (4, 4), got shape {M.shape}")
    return M


def _quat_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation block (canonical w >= 0), for writing a message field by field."""
    w, x, y, z = rotations.quaternion_from_matrix(R).tolist()
    return x, y, z, w


def _matrix(position, q_wxyz: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotations.matrix_from_quaternion(q_wxyz)
    T[:3, 3] = position
    return T


def _position(p, what: str) -> np.ndarray:
    v = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise PoseError(f"{what} {v.tolist()} is not finite")
    return v


def _split(T: np.ndarray, atol: float) -> tuple[list[float], Quaternion]:
    """``(translation [x, y, z], orientation)`` of a rigid (4, 4) matrix; PoseError if it is not rigid."""
    M = check_rigid(T, atol=atol)
    x, y, z, w = _quat_xyzw(M[:3, :3])
    return M[:3, 3].tolist(), Quaternion(x=x, y=y, z=z, w=w)


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """(4, 4) float64 ``T_frame_body`` of a geometry_msgs/Pose (orientation normalised)."""
    return _matrix(_position(pose.position, "position"), quaternion_msg_to_wxyz(pose.orientation))


def matrix_to_pose(T: np.ndarray, *, atol: float = RIGID_ATOL) -> Pose:
    """geometry_msgs/Pose of a rigid (4, 4) ``T_frame_body``; raises PoseError if T is not rigid."""
    t, q = _split(T, atol)
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = t
    pose.orientation = q
    return pose


def matrices_to_poses(T: np.ndarray, out: list[Pose] | None = None, *, atol: float = RIGID_ATOL) -> list[Pose]:
    """geometry_msgs/Pose for each of ``T (k, 4, 4)`` rigid transforms.

    The batched :func:`matrix_to_pose` (the same rigidity check and the same quaternion, canonical sign
    ``w >= 0``, written field by field x, y, z, w) for a node that publishes every link frame at 1 kHz.
    ``out``: k Pose messages (the caller's own output buffers) to fill in place instead of building new ones.
    Raises PoseError naming the first bad matrix, before any ``out`` message is touched.
    """
    M = np.asarray(T, dtype=np.float64)
    if M.ndim != 3 or M.shape[1:] != (4, 4):
        raise PoseError(f"transforms must be (k, 4, 4), got shape {M.shape}")
    if out is not None and len(out) != M.shape[0]:
        raise PoseError(f"out holds {len(out)} poses for {M.shape[0]} transforms")
    try:
        se3.check_rigid(M, atol=atol, name="transforms")
    except NotRigidError as exc:
        i = exc.index[0] if exc.index else 0
        raise PoseError(f"transform {i} is not rigid: {exc.reason}: {M[i].tolist()}") from None
    quats = rotations.quaternion_from_matrix(M[:, :3, :3]).tolist()  # (w, x, y, z) rows
    positions = M[:, :3, 3].tolist()
    poses = out if out is not None else [Pose() for _ in positions]
    for pose, p, q in zip(poses, positions, quats):
        pos, ori = pose.position, pose.orientation
        pos.x, pos.y, pos.z = p
        ori.w, ori.x, ori.y, ori.z = q
    return poses


def transform_to_matrix(tf: Transform) -> np.ndarray:
    """(4, 4) float64 of a geometry_msgs/Transform (rotation normalised)."""
    return _matrix(_position(tf.translation, "translation"), quaternion_msg_to_wxyz(tf.rotation, "rotation"))


def matrix_to_transform(T: np.ndarray, *, atol: float = RIGID_ATOL) -> Transform:
    """geometry_msgs/Transform of a rigid (4, 4) matrix; raises PoseError if T is not rigid."""
    t, q = _split(T, atol)
    tf = Transform()
    tf.translation.x, tf.translation.y, tf.translation.z = t
    tf.rotation = q
    return tf


def pose_stamped_to_matrix(msg: PoseStamped) -> tuple[np.ndarray, str, int]:
    """``(T_frame_body (4, 4), header.frame_id, stamp_ns)`` of a PoseStamped."""
    return pose_to_matrix(msg.pose), msg.header.frame_id, time_to_ns(msg.header.stamp)


def matrix_to_pose_stamped(T: np.ndarray, frame_id: str = "", stamp_ns: int = 0, *,
                           atol: float = RIGID_ATOL) -> PoseStamped:
    """PoseStamped of ``T_frame_body`` in ``frame_id`` at ``stamp_ns`` (int nanoseconds)."""
    return PoseStamped(header=Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id),
                       pose=matrix_to_pose(T, atol=atol))


def transform_stamped_to_matrix(msg: TransformStamped) -> tuple[np.ndarray, str, str, int]:
    """``(T_parent_child (4, 4), header.frame_id (parent), child_frame_id, stamp_ns)`` of a TransformStamped."""
    return (transform_to_matrix(msg.transform), msg.header.frame_id, msg.child_frame_id,
            time_to_ns(msg.header.stamp))


def matrix_to_transform_stamped(T: np.ndarray, frame_id: str, child_frame_id: str, stamp_ns: int = 0, *,
                                atol: float = RIGID_ATOL) -> TransformStamped:
    """TransformStamped from ``T_frame_child``: header.frame_id = frame_id (parent), child_frame_id = child."""
    return TransformStamped(header=Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id),
                            child_frame_id=child_frame_id, transform=matrix_to_transform(T, atol=atol))


# ---------------------------------------------------------------------------------------------------------------
# PoseArray
# ---------------------------------------------------------------------------------------------------------------

def pose_array_positions(msg: PoseArray, *, allow_nonfinite: bool = False) -> np.ndarray:
    """(N, 3) float64 positions of a PoseArray's poses (orientations are not read).

    Raises PoseError naming the index of the first non-finite position, unless ``allow_nonfinite`` (a tracker
    sends an unseen marker as a NaN position: see :func:`fiducials_from_pose_array`).
    """
    positions = np.empty((len(msg.poses), 3))
    for i, pose in enumerate(msg.poses):
        p = pose.position
        positions[i] = (p.x, p.y, p.z)
    if not allow_nonfinite:
        bad = ~np.isfinite(positions).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise PoseError(f"poses[{i}].position {positions[i].tolist()} is not finite")
    return positions


def pose_array_to_numpy(msg: PoseArray) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (N, 3) float64, quats_wxyz (N, 4) float64 unit)`` of a PoseArray.

    Raises PoseError naming the index of the first pose with a non-finite position or a zero/non-finite
    quaternion.
    """
    positions = pose_array_positions(msg)
    quats = np.empty((len(msg.poses), 4))
    for i, pose in enumerate(msg.poses):
        q = pose.orientation
        quats[i] = (q.w, q.x, q.y, q.z)
    norms = np.linalg.norm(quats, axis=1)
    bad = ~np.isfinite(norms) | (norms < _MIN_QUAT_NORM)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise PoseError(f"poses[{i}].orientation (w, x, y, z) = {quats[i].tolist()} is zero or not finite")
    return positions, quats / norms[:, None]


def fiducials_from_pose_array(msg: PoseArray) -> tuple[np.ndarray, np.ndarray]:
    """Measured markers of a PoseArray: ``(xyz (M, 3) float64, ids (M,) int64)``.

    Id convention (README, paired_registration_node): ``poses[i]`` is marker ``i`` (the model's row i). A marker
    the tracker did not see is sent with a NaN position, which keeps every other marker at its index; those rows
    (any non-finite position) are left out here (``ids`` says which remain). Orientations are ignored (fiducials
    are points).
    The message is not modified.
    """
    xyz = pose_array_positions(msg, allow_nonfinite=True)
    finite = np.isfinite(xyz).all(axis=1)
    return xyz[finite], np.flatnonzero(finite).astype(np.int64)


def numpy_to_pose_array(positions: np.ndarray, quats_wxyz: np.ndarray | None = None, frame_id: str = "",
                        stamp_ns: int = 0) -> PoseArray:
    """PoseArray from positions (N, 3) and unit-normalised quats_wxyz (N, 4) (w, x, y, z); identity if None."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise PoseError(f"positions must be (N, 3), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise PoseError("positions contain non-finite values")
    if quats_wxyz is None:
        q = np.tile([1.0, 0.0, 0.0, 0.0], (p.shape[0], 1))
    else:
        q = np.asarray(quats_wxyz, dtype=np.float64)
        if q.shape != (p.shape[0], 4):
            raise PoseError(f"quats_wxyz must be ({p.shape[0]}, 4) to match positions, got shape {q.shape}")
    msg = PoseArray(header=Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id))
    poses = []
    for i in range(p.shape[0]):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p[i])
        pose.orientation = wxyz_to_quaternion_msg(q[i], f"quats_wxyz[{i}]")
        poses.append(pose)
    msg.poses = poses
    return msg
