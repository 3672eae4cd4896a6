"""The one rigidity check (se3.check_rigid) and URDF roll-pitch-yaw (rotations), against scipy and by hand."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from rbot_geometry import rotations, se3
from rbot_geometry.errors import GeometryError, NotRigidError


def _rigid(seed: int, n: int | None = None) -> np.ndarray:
    R = Rotation.random(n, random_state=seed)
    T = np.tile(np.eye(4), (1 if n is None else n, 1, 1))
    T[:, :3, :3] = R.as_matrix().reshape(-1, 3, 3)
    T[:, :3, 3] = np.random.default_rng(seed).normal(size=(T.shape[0], 3))
    return T[0] if n is None else T


def test_check_rigid_returns_a_float64_copy():
    T = _rigid(1).astype(np.float32)
    out = se3.check_rigid(T, atol=1e-6)
    assert out.dtype == np.float64 and out.shape == (4, 4)
    out[0, 3] = 99.0
    assert T[0, 3] != 99.0
    batch = _rigid(2, 5).reshape(5, 1, 4, 4)
    np.testing.assert_array_equal(se3.check_rigid(batch), batch)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda T: T[:3], "shape"),
        (lambda T: T * np.where(np.arange(16).reshape(4, 4) == 5, np.nan, 1.0), "non-finite"),
        (lambda T: T + np.diag([0.0, 0.0, 0.0, 0.5]), "last"),
        (lambda T: T @ np.diag([1.0, 1.0, 1.001, 1.0]), "not orthonormal"),
        (lambda T: T @ np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
    ],
)
def test_check_rigid_says_what_is_wrong(edit, match):
    with pytest.raises(NotRigidError, match=match) as info:
        se3.check_rigid(edit(_rigid(3)), name="T_a_b")
    assert isinstance(info.value, GeometryError) and isinstance(info.value, ValueError)
    assert "T_a_b" in str(info.value)


def test_check_rigid_names_the_first_bad_matrix_of_a_batch():
    T = _rigid(4, 6).reshape(2, 3, 4, 4)
    T[1, 2, 0, 1] += 0.01
    T[1, 0, 3, 0] = 0.2
    with pytest.raises(NotRigidError) as info:
        se3.check_rigid(T)
    assert info.value.index == (1, 0) and "last" in info.value.reason
    with pytest.raises(NotRigidError, match="array of numbers"):
        se3.check_rigid("not a matrix")


def test_check_rigid_tolerance():
    T = _rigid(5)
    T[:3, :3] *= 1.0 + 1e-7  # within 1e-6
    se3.check_rigid(T)
    with pytest.raises(NotRigidError):
        se3.check_rigid(T, atol=1e-8)


angles = arrays(np.float64, (3,), elements=st.floats(-np.pi, np.pi))


@settings(max_examples=200, deadline=None)
@given(angles)
def test_matrix_from_rpy_is_scipy_extrinsic_xyz(rpy):
    r, p, y = rpy
    R = rotations.matrix_from_rpy(rpy)
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-14)
    # URDF's definition, written out: fixed X, then Y, then Z.
    Rx = Rotation.from_rotvec([r, 0, 0]).as_matrix()
    Ry = Rotation.from_rotvec([0, p, 0]).as_matrix()
    Rz = Rotation.from_rotvec([0, 0, y]).as_matrix()
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rpy_from_matrix_round_trip_and_scipy(seed):
    R = Rotation.random(random_state=seed)
    rpy = rotations.rpy_from_matrix(R.as_matrix())
    np.testing.assert_allclose(rotations.matrix_from_rpy(rpy), R.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rpy, R.as_euler("xyz"), atol=1e-9)
    assert -np.pi / 2 <= rpy[1] <= np.pi / 2


def test_rpy_batched_and_gimbal_lock():
    rpy = np.random.default_rng(6).uniform(-1.5, 1.5, size=(4, 2, 3))
    R = rotations.matrix_from_rpy(rpy)
    assert R.shape == (4, 2, 3, 3)
    np.testing.assert_allclose(rotations.rpy_from_matrix(R), rpy, atol=1e-12)
    locked = Rotation.from_euler("xyz", [0.3, np.pi / 2, -0.4]).as_matrix()
    back = rotations.rpy_from_matrix(locked)
    assert back[0] == 0.0 and back[1] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(rotations.matrix_from_rpy(back), locked, atol=1e-12)
