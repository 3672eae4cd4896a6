"""The lean kd-tree point-to-plane path (rbot_registration.icp_plane) against the general array path.

The lean path keeps its matches in per-source-point buffers and makes the normal equations and quality sums in
compiled loops; the general path (matching + solvers + quality) with every compiled loop switched off is the
numpy twin that test_icp_real.py holds to Open3D. Both must give the same registration, figures and stopping
to rounding; the lean tracker's neighbours must be scipy cKDTree's at every iteration.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rbot_registration import _kernels, icp_plane, kdtree
from rbot_registration.errors import ConvergenceError
from rbot_registration.icp import IcpSettings, icp, prepare_target

pytestmark = pytest.mark.skipif(_kernels.numba is None, reason="the lean path runs only with numba")

_TWINNED = ("plane_rows", "plane_normal_equations", "transform_points", "certify", "cell_scores")


def _transform(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _sheet(n: int, seed: int) -> np.ndarray:
    """A wavy sheet with a bump, 0.6 m across, 1 m in front of the origin."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.3, 0.3, size=(n, 2))
    z = 0.03 * np.sin(10 * xy[:, 0]) * np.cos(8 * xy[:, 1]) + 0.06 * np.exp(-30 * (xy ** 2).sum(axis=1))
    return np.column_stack([xy, 1.0 + z])


def _numpy_twin(monkeypatch, source, target, settings, normals=None):
    """The general path with its compiled loops off (the kd-tree stays: test_kdtree holds it to brute force)."""
    with monkeypatch.context() as m:
        m.setattr(icp_plane, "applies", lambda *a: False)
        for name in _TWINNED:
            m.setattr(_kernels, name, None)
        return icp(source, prepare_target(target, normals, settings), settings)


def _assert_same(lean, twin):
    assert lean.iterations == twin.iterations and lean.stop_reason == twin.stop_reason
    assert lean.num_inliers == twin.num_inliers and lean.num_source_points == twin.num_source_points
    np.testing.assert_allclose(lean.T_target_source, twin.T_target_source, rtol=0, atol=1e-10)
    assert lean.fitness == twin.fitness
    assert lean.inlier_rmse == pytest.approx(twin.inlier_rmse, rel=1e-9)
    assert lean.sigma2 == pytest.approx(twin.sigma2, rel=1e-9)
    np.testing.assert_allclose([h.mse for h in lean.history], [h.mse for h in twin.history], rtol=1e-9)
    np.testing.assert_allclose(lean.hessian, twin.hessian, rtol=1e-9, atol=1e-12 * np.abs(twin.hessian).max())
    np.testing.assert_allclose(lean.covariance, twin.covariance, rtol=1e-7,
                               atol=1e-10 * np.abs(twin.covariance).max())
    assert lean.degeneracy.classification == twin.degeneracy.classification
    assert lean.degeneracy.unconstrained == twin.degeneracy.unconstrained
    assert lean.degeneracy.length_scale == pytest.approx(twin.degeneracy.length_scale, rel=1e-9)


def test_the_lean_path_is_taken_for_plain_point_to_plane_only():
    target = prepare_target(_sheet(500, 0), settings=IcpSettings(method="point_to_plane"))
    plain = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05)
    assert icp_plane.applies(plain, target)
    for other in (IcpSettings(method="point_to_plane", kernel="huber"), IcpSettings(method="point_to_plane",
                  trim_fraction=0.9), IcpSettings(method="point_to_plane", noise_model="kinect_v1"),
                  IcpSettings(method="point_to_plane", bidirectional=True), IcpSettings(method="point_to_point")):
        assert not icp_plane.applies(other, target)


@pytest.mark.parametrize("gate", [0.02, math.inf])
def test_the_kinect_pair_gives_the_numpy_twins_answer(monkeypatch, data_dir, gate):
    """The real pair (271k points each), with a gate (per-cell sandwich) and without (per-match sandwich)."""
    from rbot_msgs_py.files import read_points, structured_to_xyz

    source, target = (structured_to_xyz(read_points(data_dir / f"kinect_seq_{i}.pcd"), remove_nonfinite=True)[0]
                      for i in (1, 0))
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=gate, max_iterations=15)
    lean = icp(source, prepare_target(target, settings=settings), settings)
    _assert_same(lean, _numpy_twin(monkeypatch, source, target, settings))


def test_misses_unusable_normals_and_few_cells_match_the_twin(monkeypatch):
    """Source points beyond the gate, target normals that are NaN or zero (never matched), and a gate so wide
    that fewer than 50 cells hold matches (then every match is its own cluster, as in the twin)."""
    rng = np.random.default_rng(3)
    target = _sheet(6000, 1)
    normals = np.tile([0.0, 0.0, 1.0], (6000, 1)) + rng.normal(scale=0.2, size=(6000, 3))
    normals[::17] = np.nan
    normals[5::23] = 0.0
    T_true = _transform([0.02, -0.03, 0.01], [0.004, -0.003, 0.005])
    source = np.vstack([_sheet(3000, 2), rng.uniform(-1, 1, size=(200, 3)) + [0, 0, 3.0]])  # 200 far off
    source = source @ T_true[:3, :3] + 0.0  # moved: the registration has work to do
    for gate in (0.03, 0.4):
        settings = IcpSettings(method="point_to_plane", max_correspondence_distance=gate, max_iterations=30)
        lean = icp(source, prepare_target(target, normals, settings), settings)
        assert lean.num_inliers < source.shape[0] - 200
        _assert_same(lean, _numpy_twin(monkeypatch, source, target, settings, normals))


def test_the_tracked_neighbours_are_a_fresh_scipy_search_at_every_iteration():
    """The certificate (motion from T - T_prev, no copy of the old positions) never changes a neighbour."""
    from scipy.spatial import cKDTree

    target = _sheet(8000, 4)
    source = _sheet(5000, 5) + np.random.default_rng(6).normal(scale=0.002, size=(5000, 3))
    gate = 0.03
    tgt = prepare_target(target, settings=IcpSettings(method="point_to_plane"))
    matcher = icp_plane.PlaneMatcher(source, tgt, IcpSettings(method="point_to_plane",
                                                              max_correspondence_distance=gate))
    reference = cKDTree(target)
    rng = np.random.default_rng(7)
    T, tracked = np.eye(4), 0
    for step in range(20):
        scale = 0.01 if step % 8 == 0 else 2e-4 * 0.7 ** step  # occasional jumps, mostly shrinking steps
        T = _transform(rng.normal(scale=scale, size=3), rng.normal(scale=scale, size=3)) @ T
        P = source @ T[:3, :3].T + T[:3, 3]
        matcher.match(T, final=step == 19)
        tracked += matcher._tracking
        ref_d, ref_i = reference.query(P, distance_upper_bound=gate)
        found = ref_i < len(target)
        ours = (matcher.j < len(target)) & (matcher.d2 <= gate * gate)
        np.testing.assert_array_equal(ours, found)
        np.testing.assert_array_equal(matcher.j[found], ref_i[found])
        np.testing.assert_allclose(np.sqrt(matcher.d2[found]), ref_d[found], rtol=0, atol=1e-12)
    assert tracked > 5  # the certificate was on for most steps


def test_too_few_matches_raise():
    target = _sheet(2000, 8)
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.01)
    with pytest.raises(ConvergenceError, match="correspondences"):
        icp(target[:50] + [0.0, 0.0, 1.0], prepare_target(target, settings=settings), settings)


def test_without_the_compiled_tree_the_general_path_runs(monkeypatch):
    monkeypatch.setattr(kdtree, "BACKEND", "pykdtree" if kdtree._PyKDTree is not None else "scipy.cKDTree")
    target = prepare_target(_sheet(500, 9), settings=IcpSettings(method="point_to_plane"))
    assert not icp_plane.applies(IcpSettings(method="point_to_plane"), target)


def test_a_read_only_source_is_registered_as_a_writable_one():
    """A zero-copy view of a message's buffer is read-only; the lean path reads the source itself, unchanged."""
    target = _sheet(4000, 10)
    source = _sheet(2000, 11) @ _transform([0.01, 0.02, -0.01], [0.003, 0.0, -0.002])[:3, :3].T
    frozen = source.copy()
    frozen.setflags(write=False)
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.03)
    tgt = prepare_target(target, settings=settings)
    a, b = icp(frozen, tgt, settings), icp(source, tgt, settings)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)
    assert a.iterations == b.iterations and not frozen.flags.writeable
