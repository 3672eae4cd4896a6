"""SO(3) / SE(3): round trips, identities and agreement with modern_robotics and scipy (things we did not write)."""
from __future__ import annotations

import modern_robotics as mr
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from rbot_geometry import se3, so3
from rbot_geometry.errors import ShapeError

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
vec6 = arrays(np.float64, 6, elements=finite)
unit_axis = vec3.filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))


def rotation_vectors():
    """Rotation vectors with angles in [0, π], including the delicate ends."""
    angle = st.one_of(
        st.floats(0.0, np.pi),
        st.floats(0.0, 1e-6),  # θ -> 0
        st.floats(np.pi - 1e-6, np.pi),  # θ -> π
        st.just(0.0),
        st.just(np.pi),
    )
    return st.tuples(unit_axis, angle).map(lambda t: t[0] * t[1])


def same_rotation_vector(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal, or both angle π with opposite axes (the same rotation)."""
    if np.allclose(a, b, atol=1e-9):
        return True
    return abs(np.linalg.norm(a) - np.pi) < 1e-6 and np.allclose(a, -b, atol=1e-6)


@given(vec3, vec3)
def test_hat_is_cross_product(a, b):
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_array_equal(so3.vee(so3.hat(a)), a)


@given(rotation_vectors())
def test_so3_exp_matches_scipy(w):
    np.testing.assert_allclose(so3.exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-14)


@given(rotation_vectors())
def test_so3_log_exp_round_trip(w):
    R = so3.exp(w)
    w2 = so3.log(R)
    assert np.linalg.norm(w2) <= np.pi + 1e-12
    assert same_rotation_vector(w2, w), (w, w2)
    np.testing.assert_allclose(so3.exp(w2), R, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_so3_exp_log_round_trip_random_rotations(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-12)
    np.testing.assert_allclose(so3.log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


@pytest.mark.parametrize("axis", [np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], np.ones(3) / np.sqrt(3)])
def test_so3_log_at_exactly_pi(axis):
    R = 2.0 * np.outer(axis, axis) - np.eye(3)  # a half turn
    w = so3.log(R)
    assert abs(np.linalg.norm(w) - np.pi) < 1e-12
    np.testing.assert_allclose(so3.exp(w), R, atol=1e-12)


def test_so3_batched_log_mixes_regimes():
    ws = np.array([[0, 0, 0], [1e-9, 0, 0], [0.3, -0.2, 0.1], [0, np.pi - 1e-8, 0], [0, 0, np.pi]])
    Rs = so3.exp(ws)
    np.testing.assert_allclose(so3.exp(so3.log(Rs)), Rs, atol=1e-12)
    np.testing.assert_allclose(Rs, Rotation.from_rotvec(ws).as_matrix(), atol=1e-14)


@given(vec6)
def test_se3_exp_matches_scipy_expm_and_modern_robotics(xi):
    np.testing.assert_allclose(se3.exp(xi), expm(se3.hat(xi)), atol=1e-9)
    if not 0 < np.linalg.norm(xi[:3]) < 1e-5:  # modern_robotics rounds |ω| < 1e-6 to a pure translation
        np.testing.assert_allclose(se3.exp(xi), mr.MatrixExp6(mr.VecTose3(xi)), atol=1e-9)


@given(arrays(np.float64, 3, elements=st.floats(-1e-5, 1e-5)), vec3)
def test_se3_exp_small_rotation_against_expm(w, v):
    xi = np.concatenate([w, v])
    np.testing.assert_allclose(se3.exp(xi), expm(se3.hat(xi)), atol=1e-14)
    np.testing.assert_allclose(so3.exp(w), expm(so3.hat(w)), atol=1e-15)


@given(st.tuples(rotation_vectors(), vec3))
def test_se3_log_exp_round_trip(wv):
    w, v = wv
    xi = np.concatenate([w, v])
    T = se3.exp(xi)
    xi2 = se3.log(T)
    np.testing.assert_allclose(se3.exp(xi2), T, atol=1e-9)
    if np.linalg.norm(w) < np.pi - 1e-3:  # unique log away from π
        np.testing.assert_allclose(xi2, xi, atol=1e-8)


def test_se3_pure_translation_and_unit_screw_closed_form():
    # RBOT101 eq. 5.3.12 for |ω| = 1 (with the bottom-right entry 1) and the ω = 0 case
    w = np.array([0.0, 0.6, 0.8])
    v = np.array([0.3, -1.0, 2.0])
    th = 1.234
    R = so3.exp(w * th)
    p = (np.eye(3) - R) @ np.cross(w, v) + np.outer(w, w) @ v * th
    np.testing.assert_allclose(se3.exp(np.concatenate([w, v]) * th), se3.from_rotation_translation(R, p), atol=1e-14)
    T = se3.exp(np.concatenate([np.zeros(3), v * th]))
    np.testing.assert_allclose(T, se3.from_rotation_translation(np.eye(3), v * th), atol=0)


@given(vec6, vec6)
def test_inverse_compose_act(a, b):
    A, B = se3.exp(a), se3.exp(b)
    np.testing.assert_allclose(se3.compose(A, se3.inverse(A)), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(se3.inverse(A), np.linalg.inv(A), atol=1e-8)
    np.testing.assert_allclose(se3.inverse(A), mr.TransInv(A), atol=1e-12)
    x = b[:3]
    np.testing.assert_allclose(se3.act(A, x), (A @ np.append(x, 1.0))[:3], atol=1e-9)
    np.testing.assert_allclose(se3.act(A, x, w=0), (A @ np.append(x, 0.0))[:3], atol=1e-9)
    np.testing.assert_allclose(se3.act(se3.compose(A, B), x), se3.act(A, se3.act(B, x)), atol=1e-8)


@given(vec6, vec6)
def test_adjoint_identities(a, b):
    T = se3.exp(a)
    # Ad_T matches modern_robotics (same [ω; v] order)
    np.testing.assert_allclose(se3.adjoint(T), mr.Adjoint(T), atol=1e-12)
    # T hat(ξ) T⁻¹ = hat(Ad_T ξ)
    np.testing.assert_allclose(T @ se3.hat(b) @ se3.inverse(T), se3.hat(se3.adjoint(T) @ b), atol=1e-8)
    # Ad is a homomorphism and Ad(T⁻¹) = Ad(T)⁻¹ (RBOT101 eq. 5.7.15)
    U = se3.exp(b)
    np.testing.assert_allclose(se3.adjoint(T @ U), se3.adjoint(T) @ se3.adjoint(U), atol=1e-8)
    np.testing.assert_allclose(se3.adjoint(se3.inverse(T)), np.linalg.inv(se3.adjoint(T)), atol=1e-8)
    # ad is the Lie bracket, and matches modern_robotics' ad
    np.testing.assert_allclose(
        se3.ad(a) @ b, se3.vee(se3.hat(a) @ se3.hat(b) - se3.hat(b) @ se3.hat(a)), atol=1e-9
    )
    np.testing.assert_allclose(se3.ad(a), mr.ad(a), atol=1e-12)


def test_adjoint_derivative_of_exp_by_finite_difference():
    # d/dt Ad(exp(t a)) at t = 0 is ad(a)
    rng = np.random.default_rng(3)
    a = rng.normal(size=6)
    h = 1e-6
    fd = (se3.adjoint(se3.exp(h * a)) - se3.adjoint(se3.exp(-h * a))) / (2 * h)
    np.testing.assert_allclose(fd, se3.ad(a), atol=1e-8)


def test_bad_shapes_raise():
    with pytest.raises(ShapeError, match=r"expected shape \(\.\.\., 3\), got \(4,\)"):
        so3.exp(np.zeros(4))
    with pytest.raises(ShapeError, match="NaN"):
        se3.exp(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="w must be 1"):
        se3.act(np.eye(4), np.zeros(3), w=2)
