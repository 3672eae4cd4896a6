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
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Quaternion, Transform, TransformStamped
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header

from rbot_msgs_py.time import ns_to_time, time_to_ns

__all__ = [
    "PoseError",
    "RIGID_ATOL",
    "quaternion_msg_to_wxyz",
    "wxyz_to_quaternion_msg",
    "check_rigid",
    "pose_to_matrix",
    "matrix_to_pose",
    "matrices_to_poses",
    "transform_to_matrix",
    "matrix_to_transform",
    "pose_stamped_to_matrix",
    "matrix_to_pose_stamped",
    "transform_stamped_to_matrix",
    "matrix_to_transform_stamped",
    "pose_array_to_numpy",
    "pose_array_positions",
    "fiducials_from_pose_array",
    "numpy_to_pose_array",
]

#: Default tolerance on ``max |R^T R - I|`` for a matrix to count as a rotation.
RIGID_ATOL = 1e-6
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


def _rotation_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q_wxyz, scalar_first=True).as_matrix()


# ---------------------------------------------------------------------------------------------------------------
# matrices
# ---------------------------------------------------------------------------------------------------------------

def _rigid_reason(t: list[list[float]], atol: float) -> str | None:
    """Why the (4, 4) matrix with rows ``t`` (nested lists) is not a rigid transform, or None if it is.

    The one rigidity check (:func:`check_rigid`, :func:`matrix_to_pose`, :func:`matrices_to_poses`): finite,
    bottom row [0, 0, 0, 1] within ``atol``, ``max |R^T R - I| <= atol`` and ``det R > 0``. Plain Python on
    nested lists, because for one 4x4 it is several times faster than numpy calls.
    """
    if not all(math.isfinite(v) for row in t for v in row):
        return "transform has non-finite entries"
    bottom = t[3]
    if max(abs(bottom[0]), abs(bottom[1]), abs(bottom[2]), abs(bottom[3] - 1.0)) > atol:
        return f"transform bottom row must be [0, 0, 0, 1], got {bottom}"
    c = [[t[0][j], t[1][j], t[2][j]] for j in range(3)]  # columns of R
    err = max(abs(c[i][0] * c[j][0] + c[i][1] * c[j][1] + c[i][2] * c[j][2] - (1.0 if i == j else 0.0))
              for i in range(3) for j in range(i, 3))  # R^T R is symmetric: the upper triangle is all of it
    if err > atol:
        return f"rotation block is not orthonormal: max|R^T R - I| = {err:.3g} > atol {atol:.3g}"
    det = (c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[2][1]) - c[0][1] * (c[1][0] * c[2][2] - c[1][2] * c[2][0])
           + c[0][2] * (c[1][0] * c[2][1] - c[1][1] * c[2][0]))
    if det <= 0:
        return f"rotation block has det {det:.6g}; a reflection is not a rigid transform"
    return None


def _orthonormalised(r: list[list[float]]) -> list[list[float]]:
    """``r`` (rows of a 3x3), or the nearest rotation ``U V^T`` of its SVD when ``R R^T`` is not the identity
    to 1e-12 (absolute; 1e-5 relative on the diagonal): the rule scipy's ``Rotation.from_matrix`` applies, so a
    rotation that is only orthonormal to ``atol`` (e.g. float32-rounded) gives scipy's quaternion too."""
    for i in range(3):
        a = r[i]
        for j in range(i, 3):
            b = r[j]
            d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
            if abs(d - 1.0) > 1e-12 + 1e-5 if i == j else abs(d) > 1e-12:
                U, _, Vt = np.linalg.svd(np.array(r))
                return (U @ Vt).tolist()
    return r


def _quat_xyzw(r: list[list[float]]) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (rows ``r``), Shepperd's method, sign ``w >= 0``.

    The one matrix -> quaternion path; it gives scipy's ``Rotation.from_matrix(...).as_quat(canonical=True)``
    (the tests compare against it). Plain Python on nested lists: a scipy call costs more than the arithmetic
    for one matrix.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = _orthonormalised(r)
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        s = 0.25 / w
        x, y, z = (m21 - m12) * s, (m02 - m20) * s, (m10 - m01) * s
    elif m00 >= m11 and m00 >= m22:
        x = 0.5 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        s = 0.25 / x
        w, y, z = (m21 - m12) * s, (m01 + m10) * s, (m02 + m20) * s
    elif m11 >= m22:
        y = 0.5 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        s = 0.25 / y
        w, x, z = (m02 - m20) * s, (m01 + m10) * s, (m12 + m21) * s
    else:
        z = 0.5 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        s = 0.25 / z
        w, x, y = (m10 - m01) * s, (m02 + m20) * s, (m12 + m21) * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return x / n, y / n, z / n, w / n


def _rows(T: np.ndarray) -> list[list[float]]:
    """Rows of a (4, 4) matrix as nested float lists; PoseError if the shape is wrong."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise PoseError(f"transform must be (4, 4), got shape {M.shape}")
    return M.tolist()


def check_rigid(T: np.ndarray, *, atol: float = RIGID_ATOL) -> np.ndarray:
    """T as a (4, 4) float64 copy after checking it is a rigid transform; raises PoseError saying why not."""
    M = np.array(T, dtype=np.float64)
    reason = _rigid_reason(_rows(M), atol)
    if reason:
        raise PoseError(reason)
    return M


def _matrix(position, q_wxyz: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rotation_matrix(q_wxyz)
    T[:3, 3] = position
    return T


def _position(p, what: str) -> np.ndarray:
    v = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise PoseError(f"{what} {v.tolist()} is not finite")
    return v


def _split(T: np.ndarray, atol: float) -> tuple[list[float], Quaternion]:
    """``(translation [x, y, z], orientation)`` of a rigid (4, 4) matrix; PoseError if it is not rigid."""
    t = _rows(T)
    reason = _rigid_reason(t, atol)
    if reason:
        raise PoseError(reason)
    x, y, z, w = _quat_xyzw([t[0][:3], t[1][:3], t[2][:3]])
    return [t[0][3], t[1][3], t[2][3]], Quaternion(x=x, y=y, z=z, w=w)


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
    rows = M.tolist()
    for i, t in enumerate(rows):
        reason = _rigid_reason(t, atol)
        if reason:
            raise PoseError(f"transform {i} is not rigid: {reason}: {t}")
    poses = out if out is not None else [Pose() for _ in rows]
    for pose, t in zip(poses, rows):
        pos, ori = pose.position, pose.orientation
        pos.x, pos.y, pos.z = t[0][3], t[1][3], t[2][3]
        ori.x, ori.y, ori.z, ori.w = _quat_xyzw([t[0][:3], t[1][:3], t[2][:3]])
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

    Id convention (README, paired_registration_node): ``poses[i]`` is marker ``i`` (the model's row i). A marker the tracker did not
    see is sent with a NaN position, which keeps every other marker at its index; those rows (any non-finite
    position) are left out here (``ids`` says which remain). Orientations are ignored (fiducials are points).
    The message is not modified.
    """
    xyz = pose_array_positions(msg, allow_nonfinite=True)
    finite = np.isfinite(xyz).all(axis=1)
    return xyz[finite], np.flatnonzero(finite).astype(np.int64)


def numpy_to_pose_array(positions: np.ndarray, quats_wxyz: Optional[np.ndarray] = None, frame_id: str = "",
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
