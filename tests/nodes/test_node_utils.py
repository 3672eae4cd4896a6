"""rbot_msgs_py.node_utils without DDS: the batched pose conversion against scipy, the fiducial id conventions,
and parameter declaration/validation on an in-process node."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import (
    NodeConfigError,
    Parameters,
    fiducials_from_cloud,
    fiducials_from_pose_array,
    matrices_to_poses,
)
from rbot_msgs_py.pointcloud2 import PointCloudError, array_to_cloud, create_cloud_xyz

finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(rotvec=arrays(np.float64, (5, 3), elements=st.floats(-4, 4)), t=arrays(np.float64, (5, 3), elements=finite))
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


def test_cloud_ids_from_an_id_field_or_the_index() -> None:
    arr = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("id", "u2")])
    arr["x"] = [1, 2, 3]
    arr["id"] = [7, 2, 5]
    xyz, ids, has = fiducials_from_cloud(array_to_cloud(arr))
    assert has and ids.tolist() == [7, 2, 5] and xyz[:, 0].tolist() == [1, 2, 3]
    xyz, ids, has = fiducials_from_cloud(create_cloud_xyz(np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1.0]])))
    assert not has and ids.tolist() == [0, 2]
    arr["id"] = [0, 0, 0]
    arr = arr.astype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("id", "f4")])
    arr["id"] = [0.5, 1, 2]
    with pytest.raises(PointCloudError, match="non-negative integers"):
        fiducials_from_cloud(array_to_cloud(arr))


def test_parameters_validate_on_declare_and_on_set() -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("params_probe", context=ctx,
                                 parameter_overrides=[Parameter("mode", value="fast")])
        p = Parameters(node)
        assert p.declare("mode", "fast", "a mode", choices=("fast", "slow")) == "fast"
        assert p.declare("gain", 1.0, "a gain", floating_range=(0.0, 2.0)) == 1.0
        assert p.declare("fixed", 3, "a restart-only value", read_only=True) == 3
        d = node.describe_parameter("gain")
        assert d.description == "a gain" and d.floating_point_range[0].to_value == 2.0
        assert "one of: fast, slow" in node.describe_parameter("mode").additional_constraints
        assert not node.set_parameters([Parameter("mode", value="medium")])[0].successful
        assert not node.set_parameters([Parameter("gain", value=3.0)])[0].successful
        assert not node.set_parameters([Parameter("fixed", value=4)])[0].successful
        assert node.set_parameters([Parameter("mode", value="slow")])[0].successful
        node2 = rclpy.create_node("params_probe2", context=ctx, parameter_overrides=[Parameter("mode", value="x")])
        with pytest.raises(NodeConfigError, match="mode"):
            Parameters(node2).declare("mode", "fast", "a mode", choices=("fast", "slow"))
        node.destroy_node()
        node2.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
