"""Registration results as ROS messages: the covariance reorder from the cores' [ω; v] (left perturbation) to
ROS's (x, y, z, rot x, rot y, rot z), checked by sampling perturbations through scipy's matrix exponential and
reading the perturbed poses back as ROS does (position in the parent frame, rotation vector about its axes);
the MarkerArray of a paired fit."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from visualization_msgs.msg import Marker

from rbot_msgs_py.geometry import PoseError
from rbot_msgs_py.registration_output import (
    covariance_from_ros,
    covariance_to_ros,
    fiducial_markers,
    pose_with_covariance_stamped,
)


def _twist_matrix(xi: np.ndarray) -> np.ndarray:
    """4x4 se(3) matrix of [ω; v], written out here (not rbot_kinematics')."""
    w, v = xi[:3], xi[3:]
    return np.array([[0.0, -w[2], w[1], v[0]], [w[2], 0.0, -w[0], v[1]], [-w[1], w[0], 0.0, v[2]],
                     [0.0, 0.0, 0.0, 0.0]])


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-3.0, 3.0, 3)  # far from the origin: the ω × t term matters
    return T


def _covariance(seed: int, scale: float) -> np.ndarray:
    A = np.random.default_rng(seed + 100).normal(size=(6, 6))
    return scale**2 * (A @ A.T / 6 + 0.1 * np.eye(6))


def _sampled_ros_covariance(cov_wv: np.ndarray, T: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Covariance of (δt, δθ) over poses exp(ξ^) T with ξ ~ N(0, cov_wv): δt in the parent frame, δθ the
    rotation vector of R' Rᵀ (small rotations about the parent's fixed axes, ROS's reading)."""
    xi = np.random.default_rng(seed).multivariate_normal(np.zeros(6), cov_wv, size=n)
    Tk = expm(np.stack([_twist_matrix(x) for x in xi])) @ T  # scipy's batched matrix exponential
    out = np.empty((n, 6))
    out[:, :3] = Tk[:, :3, 3] - T[:3, 3]
    out[:, 3:] = Rotation.from_matrix(Tk[:, :3, :3] @ T[:3, :3].T).as_rotvec()
    return np.cov(out, rowvar=False)


@pytest.mark.parametrize("seed", [0, 1])
def test_covariance_to_ros_matches_sampled_perturbations(seed):
    T, cov = _pose(seed), _covariance(seed, 1e-3)
    sampled = _sampled_ros_covariance(cov, T, 5000, seed)
    got = covariance_to_ros(cov, T)
    d = np.sqrt(np.diag(sampled))
    corr_err = np.abs(got - sampled) / np.outer(d, d)
    assert corr_err.max() < 0.08, corr_err.max()  # sampling error of a correlation ~ 1/sqrt(n) = 0.014
    # the test can fail: a plain reorder of the blocks (ignoring ω × t) is far off
    naive = cov[np.ix_([3, 4, 5, 0, 1, 2], [3, 4, 5, 0, 1, 2])]
    assert (np.abs(naive - sampled) / np.outer(d, d)).max() > 0.3


def test_covariance_round_trip_and_origin_case():
    T, cov = _pose(3), _covariance(3, 0.1)
    np.testing.assert_allclose(covariance_from_ros(covariance_to_ros(cov, T), T), cov, atol=1e-15, rtol=1e-12)
    at_origin = np.eye(4)
    at_origin[:3, :3] = T[:3, :3]
    ros = covariance_to_ros(cov, at_origin)  # t = 0: exactly the blocks swapped
    np.testing.assert_array_equal(ros[:3, :3], cov[3:, 3:])
    np.testing.assert_array_equal(ros[3:, 3:], cov[:3, :3])
    with pytest.raises(PoseError, match=r"\(6, 6\)"):
        covariance_to_ros(np.eye(5), T)
    with pytest.raises(PoseError, match="finite"):
        covariance_to_ros(np.full((6, 6), np.nan), T)


def test_pose_with_covariance_stamped_fields():
    T, cov = _pose(4), _covariance(4, 0.01)
    msg = pose_with_covariance_stamped(T, cov, "model", 3_000_000_007)
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == ("model", 3, 7)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), T[:3, :3], atol=1e-9)
    C = np.array(msg.pose.covariance).reshape(6, 6)  # row-major, as the message says
    np.testing.assert_allclose(C, covariance_to_ros(cov, T), atol=1e-18)
    assert C[0, 0] > 0 and np.allclose(C, C.T)


def test_fiducial_markers():
    model = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    mapped = model + [[0.001, 0.0, 0.0], [0.0, -0.002, 0.0], [0.0, 0.0, 0.003]]
    arr = fiducial_markers(model, mapped, "model", 5, diameter=0.02)
    by_ns = {m.ns: m for m in arr.markers}
    assert set(by_ns) == {"model_fiducials", "measured_fiducials", "residuals"}
    assert all(m.header.frame_id == "model" and m.header.stamp.nanosec == 5 for m in arr.markers)
    assert by_ns["model_fiducials"].type == Marker.SPHERE_LIST and by_ns["residuals"].type == Marker.LINE_LIST
    pts = lambda m: np.array([[p.x, p.y, p.z] for p in m.points])  # noqa: E731
    np.testing.assert_array_equal(pts(by_ns["model_fiducials"]), model)
    np.testing.assert_array_equal(pts(by_ns["measured_fiducials"]), mapped)
    lines = pts(by_ns["residuals"])
    np.testing.assert_array_equal(lines[0::2], model)
    np.testing.assert_array_equal(lines[1::2], mapped)
    assert by_ns["model_fiducials"].scale.x == 0.02 and by_ns["model_fiducials"].color.a == 1.0
    with pytest.raises(PoseError, match="one shape"):
        fiducial_markers(model, mapped[:2], "model", 0)
