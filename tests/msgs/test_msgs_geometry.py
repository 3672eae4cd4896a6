"""geometry_msgs <-> 4x4 / arrays, against scipy's Rotation (which uses x, y, z, w) and by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Quaternion, Transform, TransformStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from rbot_msgs_py.geometry import (
    PoseError,
    fiducials_from_pose_array,
    matrices_to_poses,
    matrix_to_pose,
    matrix_to_pose_stamped,
    matrix_to_transform,
    matrix_to_transform_stamped,
    numpy_to_pose_array,
    pose_array_to_numpy,
    pose_stamped_to_matrix,
    pose_to_matrix,
    transform_stamped_to_matrix,
    transform_to_matrix,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)
quat_xyzw = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 1e-3)


def _pose(t, q_xyzw):
    p = Pose()
    p.position.x, p.position.y, p.position.z = t
    p.orientation = Quaternion(x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3])
    return p


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), quat_xyzw, st.floats(0.1, 10))
def test_pose_to_matrix_matches_scipy(t, q, scale):
    q_scaled = [scale * v for v in q]  # not unit: must be normalised
    T = pose_to_matrix(_pose(t, q_scaled))
    R_ref = Rotation.from_quat(q).as_matrix()  # scipy: scalar-last (x, y, z, w)
    np.testing.assert_allclose(T[:3, :3], R_ref, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    tf = Transform(rotation=_pose(t, q_scaled).orientation)
    tf.translation.x, tf.translation.y, tf.translation.z = t
    T2 = transform_to_matrix(tf)
    np.testing.assert_allclose(T2[:3, :3], R_ref, atol=1e-12)
    np.testing.assert_allclose(T2[:3, 3], t)


def test_order_is_reordered_field_by_field():
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45)
    s = np.sqrt(0.5)
    T = pose_to_matrix(_pose([1, 2, 3], [0.0, 0.0, s, s]))
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    p = matrix_to_pose(T)
    assert (p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z) == pytest.approx((s, 0, 0, s))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(finite, min_size=3, max_size=3))
def test_matrix_round_trips(seed, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = t
    for to_msg, from_msg in ((matrix_to_pose, pose_to_matrix), (matrix_to_transform, transform_to_matrix)):
        msg = to_msg(T)
        np.testing.assert_allclose(from_msg(msg), T, atol=1e-12)
    q = matrix_to_pose(T).orientation
    assert q.w >= 0
    ref = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
    ref = ref if ref[3] >= 0 else -ref
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], ref, atol=1e-12)


def test_stamped_round_trips():
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix()
    T[:3, 3] = [0.5, -1.0, 2.0]
    ps = matrix_to_pose_stamped(T, "map", 12_345_678_901)
    assert isinstance(ps, PoseStamped) and ps.header.stamp.sec == 12 and ps.header.stamp.nanosec == 345_678_901
    T2, frame, stamp = pose_stamped_to_matrix(ps)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    assert (frame, stamp) == ("map", 12_345_678_901)
    ts = matrix_to_transform_stamped(T, "odom", "base_link", 7)
    assert isinstance(ts, TransformStamped)
    T3, parent, child, stamp = transform_stamped_to_matrix(ts)
    np.testing.assert_allclose(T3, T, atol=1e-12)
    assert (parent, child, stamp) == ("odom", "base_link", 7)


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [1e-12, 0, 0, 0], [np.nan, 0, 0, 1], [0, np.inf, 0, 1]])
def test_zero_or_nonfinite_quaternion_rejected(q):
    with pytest.raises(PoseError, match="quaternion"):
        pose_to_matrix(_pose([0, 0, 0], q))
    with pytest.raises(PoseError, match="quaternion"):
        transform_to_matrix(Transform(rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))


def test_non_rigid_matrices_rejected():
    good = np.eye(4)
    with pytest.raises(PoseError, match="not orthonormal"):
        matrix_to_pose(np.diag([2.0, 1.0, 1.0, 1.0]))
    shear = good.copy()
    shear[0, 1] = 1e-3
    with pytest.raises(PoseError, match="not orthonormal"):
        matrix_to_transform(shear)
    with pytest.raises(PoseError, match="reflection"):
        matrix_to_pose(np.diag([-1.0, 1.0, 1.0, 1.0]))
    bottom = good.copy()
    bottom[3, 0] = 0.5
    with pytest.raises(PoseError, match="bottom row"):
        matrix_to_pose(bottom)
    with pytest.raises(PoseError, match=r"\(4, 4\)"):
        matrix_to_pose(np.eye(3))
    nan = good.copy()
    nan[0, 3] = np.nan
    with pytest.raises(PoseError, match="non-finite"):
        matrix_to_pose(nan)
    # within tolerance: a float32-rounded rotation is accepted
    R32 = Rotation.from_euler("z", 0.3).as_matrix().astype(np.float32)
    T = np.eye(4)
    T[:3, :3] = R32
    matrix_to_pose(T)


def test_pose_array_round_trip_and_errors():
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(6, 3))
    quats_xyzw = Rotation.random(6, random_state=4).as_quat()
    quats_wxyz = np.column_stack([quats_xyzw[:, 3], quats_xyzw[:, :3]]) * 3.0  # not unit
    msg = numpy_to_pose_array(positions, quats_wxyz, "map", 99)
    assert isinstance(msg, PoseArray) and len(msg.poses) == 6 and msg.header.frame_id == "map"
    for pose, q in zip(msg.poses, quats_xyzw):
        sign = 1.0 if q[3] >= 0 else -1.0
        np.testing.assert_allclose([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                                    pose.orientation.w], sign * q, atol=1e-12)
    p2, q2 = pose_array_to_numpy(msg)
    np.testing.assert_allclose(p2, positions)
    # same rotations (a quaternion and its negative are the same rotation)
    np.testing.assert_allclose(Rotation.from_quat(q2, scalar_first=True).as_matrix(),
                               Rotation.from_quat(quats_xyzw).as_matrix(), atol=1e-12)
    ident = pose_array_to_numpy(numpy_to_pose_array(positions))[1]
    np.testing.assert_array_equal(ident, np.tile([1.0, 0, 0, 0], (6, 1)))
    empty = pose_array_to_numpy(PoseArray())
    assert empty[0].shape == (0, 3) and empty[1].shape == (0, 4)
    msg.poses[4].orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    with pytest.raises(PoseError, match=r"poses\[4\]"):
        pose_array_to_numpy(msg)
    with pytest.raises(PoseError, match=r"quats_wxyz\[1\]"):
        numpy_to_pose_array(np.zeros((2, 3)), np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]]))
    with pytest.raises(PoseError, match=r"\(N, 3\)"):
        numpy_to_pose_array(np.zeros((2, 2)))


# batched poses (fk_node's link frames) and the PoseArray fiducial reader
small = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(rotvec=arrays(np.float64, (5, 3), elements=st.floats(-4, 4)), t=arrays(np.float64, (5, 3), elements=small))
def test_matrices_to_poses_agrees_with_scipy(rotvec, t) -> None:
    R = Rotation.from_rotvec(rotvec)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = t
    poses = matrices_to_poses(T)
    ref = R.as_quat(canonical=True)  # (x, y, z, w), w >= 0
    for pose, q_ref, p_ref in zip(poses, ref, t):
        q = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        assert q[3] >= 0
        # same rotation (q and -q are the same rotation when w == 0)
        assert min(np.abs(np.subtract(q, q_ref)).max(), np.abs(np.add(q, q_ref)).max()) < 1e-12
        np.testing.assert_allclose([pose.position.x, pose.position.y, pose.position.z], p_ref, atol=0)


def test_matrices_to_poses_half_turns_and_out_buffers() -> None:
    T = np.tile(np.eye(4), (4, 1, 1))
    for i, axis in enumerate(np.eye(3)):
        T[i + 1, :3, :3] = Rotation.from_rotvec(math.pi * axis).as_matrix()
    out = matrices_to_poses(T)
    again = matrices_to_poses(T[::-1], out)
    assert again is out
    for pose, M in zip(out, T[::-1]):
        q = pose.orientation
        np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), M[:3, :3], atol=1e-12)


@pytest.mark.parametrize("bad", ["nan", "bottom", "shear", "reflection"])
def test_matrices_to_poses_rejects_non_rigid(bad) -> None:
    T = np.tile(np.eye(4), (3, 1, 1))
    if bad == "nan":
        T[1, 0, 3] = math.nan
    elif bad == "bottom":
        T[1, 3, 0] = 0.5
    elif bad == "shear":
        T[1, 0, 1] = 0.1
    else:
        T[1, 2, 2] = -1.0
    with pytest.raises(ValueError, match="transform 1 is not rigid"):
        matrices_to_poses(T)


def test_pose_array_ids_are_indices_and_nan_marks_unseen() -> None:
    xyz = np.arange(15.0).reshape(5, 3)
    msg = numpy_to_pose_array(xyz)
    msg.poses[1].position.y = math.nan
    msg.poses[3].position.x = math.inf
    got, ids = fiducials_from_pose_array(msg)
    assert ids.tolist() == [0, 2, 4]
    np.testing.assert_array_equal(got, xyz[[0, 2, 4]])
    assert math.isnan(msg.poses[1].position.y)  # the message is not modified
