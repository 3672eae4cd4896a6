"""Every rotation conversion against scipy.spatial.transform.Rotation."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from rbot_geometry import rotations as rot
from rbot_geometry.errors import GeometryError

seeds = st.integers(0, 2**31 - 1)


def scipy_wxyz(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_quaternion_to_matrix_matches_scipy(seed):
    q = Rotation.random(random_state=seed).as_quat(scalar_first=True)  # (w, x, y, z)
    np.testing.assert_allclose(rot.matrix_from_quaternion(q), Rotation.from_quat(q, scalar_first=True).as_matrix(),
                               atol=1e-14)


def test_seed_eq_3_1_18_is_wrong_and_ours_is_not():
    """RBOT101's printed quaternion matrix (eq. 3.1.18) differs from scipy; ours matches scipy."""
    q0, q1, q2, q3 = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_quat(scalar_first=True)
    seed_matrix = np.array([
        [q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
        [2 * (q1 * q2 + q0 * q3), q0**2 + q1**2 - q2**2 - q3**2, 2 * (q2 * q3 - q0 * q1)],
        [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 + q0 * q1), q0**2 + q3**2 - q1**2 - q2**2],
    ])
    ref = Rotation.from_quat([q0, q1, q2, q3], scalar_first=True).as_matrix()
    ours = rot.matrix_from_quaternion([q0, q1, q2, q3])
    np.testing.assert_allclose(ours, ref, atol=1e-14)
    wrong = np.abs(seed_matrix - ref) > 1e-9
    assert wrong[1, 1] and wrong[2, 0]  # exactly the (2,2) and (3,1) entries are misprinted
    assert wrong.sum() == 2


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_matrix_to_quaternion_matches_scipy_with_canonical_sign(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    q = rot.quaternion_from_matrix(R)
    assert q[0] >= 0
    np.testing.assert_allclose(q, scipy_wxyz(R), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_from_quaternion(q), R, atol=1e-12)


@pytest.mark.parametrize("R", [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
                               Rotation.from_rotvec([0, np.pi, 0]).as_matrix(),
                               Rotation.from_rotvec(np.pi * np.ones(3) / np.sqrt(3)).as_matrix()])
def test_quaternion_of_half_turns_and_identity(R):
    q = rot.quaternion_from_matrix(R)
    np.testing.assert_allclose(rot.matrix_from_quaternion(q), R, atol=1e-12)
    assert q[0] >= 0
    assert abs(np.linalg.norm(q) - 1) < 1e-15


def test_quaternion_batch_and_zero():
    Rs = Rotation.random(50, random_state=1).as_matrix()
    q = rot.quaternion_from_matrix(Rs)
    assert q.shape == (50, 4) and np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(rot.matrix_from_quaternion(q), Rs, atol=1e-12)
    with pytest.raises(GeometryError, match="zero quaternion"):
        rot.matrix_from_quaternion([0, 0, 0, 0])


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_axis_angle_matches_scipy_rotvec(seed):
    r = Rotation.random(random_state=seed)
    axis, angle = rot.axis_angle_from_matrix(r.as_matrix())
    assert 0 <= angle <= np.pi
    np.testing.assert_allclose(axis * angle, r.as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(rot.matrix_from_axis_angle(axis, angle), r.as_matrix(), atol=1e-12)


def test_axis_angle_at_zero_and_pi():
    axis, angle = rot.axis_angle_from_matrix(np.eye(3))
    assert angle == 0.0 and np.allclose(axis, [0, 0, 1])
    a = np.array([2.0, -1.0, 2.0]) / 3.0
    R = Rotation.from_rotvec(np.pi * a).as_matrix()
    axis, angle = rot.axis_angle_from_matrix(R)
    assert abs(angle - np.pi) < 1e-12
    np.testing.assert_allclose(np.abs(axis), np.abs(a), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_from_axis_angle(axis, angle), R, atol=1e-12)


SEQS = ["ZYZ", "ZYX", "YZX", "XYZ", "ZXZ", "XYX"]


@pytest.mark.parametrize("seq", SEQS)
@pytest.mark.parametrize("intrinsic", [True, False])
@settings(max_examples=60, deadline=None)
@given(seed=seeds)
def test_euler_both_directions_and_both_branches_match_scipy(seq, intrinsic, seed):
    scipy_seq = seq.upper() if intrinsic else seq.lower()  # scipy: upper = intrinsic, lower = extrinsic
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-np.pi, np.pi, 3)
    ref = Rotation.from_euler(scipy_seq, angles).as_matrix()
    np.testing.assert_allclose(rot.matrix_from_euler(angles, seq, intrinsic), ref, atol=1e-13)
    e = rot.euler_from_matrix(ref, seq, intrinsic)
    assert not e.singular
    for branch in (e.primary, e.alternate):
        np.testing.assert_allclose(Rotation.from_euler(scipy_seq, branch).as_matrix(), ref, atol=1e-12)
    # scipy returns the primary branch (middle angle in [0, π] for proper Euler, [-π/2, π/2] for Tait-Bryan)
    sp = Rotation.from_matrix(ref).as_euler(scipy_seq)
    np.testing.assert_allclose(np.cos(e.primary), np.cos(sp), atol=1e-9)
    np.testing.assert_allclose(np.sin(e.primary), np.sin(sp), atol=1e-9)


def test_intrinsic_is_post_multiplication_extrinsic_is_pre_multiplication():
    a, b, c = 0.3, -0.7, 1.1
    Rz = lambda t: Rotation.from_rotvec([0, 0, t]).as_matrix()  # noqa: E731
    Ry = lambda t: Rotation.from_rotvec([0, t, 0]).as_matrix()  # noqa: E731
    np.testing.assert_allclose(rot.matrix_from_euler([a, b, c], "ZYZ", True), Rz(a) @ Ry(b) @ Rz(c), atol=1e-15)
    np.testing.assert_allclose(rot.matrix_from_euler([a, b, c], "ZYZ", False), Rz(c) @ Ry(b) @ Rz(a), atol=1e-15)


def test_zyz_seed_eq_5_5_8_entries():
    """The final matrix of RBOT101 eq. 5.5.8 (which is printed correctly) equals ours."""
    al, be, ga = 0.4, 1.2, -2.1
    ca, sa, cb, sb, cg, sg = np.cos(al), np.sin(al), np.cos(be), np.sin(be), np.cos(ga), np.sin(ga)
    seed = np.array([
        [ca * cb * cg - sa * sg, -ca * cb * sg - sa * cg, ca * sb],
        [sa * cb * cg + ca * sg, -sa * cb * sg + ca * cg, sa * sb],
        [-sb * cg, sb * sg, cb],
    ])
    np.testing.assert_allclose(rot.matrix_from_euler([al, be, ga], "ZYZ"), seed, atol=1e-15)
    e = rot.euler_from_matrix(seed, "ZYZ")
    np.testing.assert_allclose(e.primary, [al, be, ga], atol=1e-12)  # sin β > 0 branch, RBOT101 eq. 5.5.9
    wrapped = np.angle(np.exp(1j * (e.alternate - [al + np.pi, -be, ga + np.pi])))
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-12)  # the sin β < 0 branch, RBOT101 eq. 5.5.10


@pytest.mark.parametrize("beta", [0.0, np.pi])
def test_zyz_singular_case_homework_14(beta):
    """r13 = r23 = 0: only α + γ (β = 0) or α - γ (β = π) is determined; we report γ = 0."""
    R = Rotation.from_euler("ZYZ", [0.7, beta, 0.5]).as_matrix()
    e = rot.euler_from_matrix(R, "ZYZ")
    assert e.singular
    assert e.primary[2] == 0.0
    np.testing.assert_allclose(Rotation.from_euler("ZYZ", e.primary).as_matrix(), R, atol=1e-12)
    expected_alpha = 0.7 + 0.5 if beta == 0.0 else 0.7 - 0.5
    assert abs(np.angle(np.exp(1j * (e.primary[0] - expected_alpha)))) < 1e-12


@pytest.mark.parametrize("seq", ["ZYX", "YZX"])
def test_tait_bryan_gimbal_lock(seq):
    R = Rotation.from_euler(seq, [0.4, np.pi / 2, -0.9]).as_matrix()
    e = rot.euler_from_matrix(R, seq)
    assert e.singular
    np.testing.assert_allclose(Rotation.from_euler(seq, e.primary).as_matrix(), R, atol=1e-12)


def test_bad_sequences():
    with pytest.raises(GeometryError, match="seq"):
        rot.matrix_from_euler([0, 0, 0], "ZZY")
    with pytest.raises(GeometryError, match="seq"):
        rot.euler_from_matrix(np.eye(3), "ABC")
