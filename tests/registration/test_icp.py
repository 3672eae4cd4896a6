"""ICP on synthetic data with known answers: point sets, trimesh meshes, segment sets, outliers, settings,
stopping, errors. Real scans against Open3D are in test_icp_real.py."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from rbot_registration.closest import SegmentSet, TriangleMesh
from rbot_registration.errors import ConvergenceError, EmptyInputError, NonFiniteError, RegistrationError
from rbot_registration.icp import IcpIteration, IcpResult, IcpSettings, Target, icp, prepare_target


def _transform(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _apply(T, pts):
    return pts @ T[:3, :3].T + T[:3, 3]


def _errors(T_est, T_true):
    """(rotation error in degrees, translation error in metres) of T_est against T_true."""
    D = np.linalg.inv(T_true) @ T_est
    rot = math.degrees(Rotation.from_matrix(D[:3, :3]).magnitude())
    return rot, float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))


def _blob(n=2000, seed=0):
    """A generic smooth closed surface (a lumpy ellipsoid) with its exact normals, for known-answer tests."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axes = np.array([0.12, 0.08, 0.05])
    pts = d * axes + 0.01 * np.sin(6 * d[:, :1]) * d + [0.1, 0.0, 0.5]
    return pts


T_TRUE = _transform([0.10, -0.15, 0.08], [0.01, -0.02, 0.015])


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_recovers_a_known_transform_on_identical_point_sets(method):
    target = _blob()
    source = _apply(np.linalg.inv(T_TRUE), target)  # so that T_target_source = T_TRUE
    settings = IcpSettings(method=method, max_iterations=100, transform_epsilon=1e-10)
    res = icp(source, target, settings)
    assert isinstance(res, IcpResult) and res.converged
    deg, m = _errors(res.T_target_source, T_TRUE)
    assert deg < 1e-6 and m < 1e-8
    assert res.fitness == 1.0 and res.num_inliers == 2000 and res.inlier_rmse < 1e-8
    assert res.degeneracy.classification == "positive definite"


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_mesh_target_recovers_a_known_transform(method):
    mesh = trimesh.creation.icosphere(3)  # made generic: an ellipsoid with bumps, no symmetry left
    v = mesh.vertices
    mesh.vertices = v * [0.12, 0.08, 0.05] + 0.01 * np.sin(5 * v[:, :1]) * v + [0.0, 0.1, 0.7]
    model = TriangleMesh(mesh.vertices, mesh.faces)
    pts, _ = trimesh.sample.sample_surface(mesh, 1500, seed=1)
    T_true = _transform([0.05, -0.08, 0.12], [0.01, 0.005, -0.01])
    source = _apply(np.linalg.inv(T_true), pts)
    res = icp(source, model, IcpSettings(method=method, max_iterations=100, transform_epsilon=1e-9))
    deg, m = _errors(res.T_target_source, T_true)
    # Samples lie exactly on the faces, so the exact point-to-triangle ICP converges to T itself: point-to-plane
    # quadratically (to numerical precision), point-to-point linearly (it slides slowly along the surface).
    tol_deg, tol_m = (1e-6, 1e-8) if method == "point_to_plane" else (0.02, 1e-4)
    assert deg < tol_deg and m < tol_m, (deg, m, res.iterations, res.stop_reason)
    assert res.inlier_rmse < 100 * tol_m
    assert res.degeneracy.basis == "point-to-plane"


def test_segment_target_recovers_a_known_transform():
    s = np.linspace(0, 4 * np.pi, 400)
    # A closed 3-D curve without symmetry (a helix would not do: it slides along itself as a screw).
    curve = np.c_[0.1 * np.cos(s), 0.07 * np.sin(1.5 * s), 0.05 * np.cos(2.5 * s) + 0.01 * s] + [0, 0, 0.5]
    model = SegmentSet.from_polyline(curve)
    rng = np.random.default_rng(2)
    j = rng.integers(0, 399, 600)
    u = rng.uniform(size=(600, 1))
    pts = curve[j] + u * (curve[j + 1] - curve[j])  # points on the segments
    T_true = _transform([0.02, 0.03, -0.04], [0.004, -0.003, 0.002])
    res = icp(_apply(np.linalg.inv(T_true), pts), model, IcpSettings(max_iterations=300, transform_epsilon=1e-10))
    deg, m = _errors(res.T_target_source, T_true)
    assert deg < 1e-3 and m < 1e-5, (deg, m)
    assert res.degeneracy.basis == "point-to-line"


def test_segment_target_rejects_point_to_plane():
    model = SegmentSet.from_polyline(np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]]))
    with pytest.raises(RegistrationError, match="normals"):
        icp(np.array([[0.5, 0.1, 0], [1.1, 0.5, 0], [0.2, 0, 0.1]]), model, IcpSettings(method="point_to_plane"))


def test_nonfinite_source_points_are_dropped_and_inputs_not_mutated():
    target = _blob()
    source = _apply(np.linalg.inv(T_TRUE), target)
    with_nan = np.vstack([source, np.full((300, 3), np.nan), [[np.inf, 0, 0]]])
    before = with_nan.copy()
    target_before = target.copy()
    a = icp(source, target)
    b = icp(with_nan, target)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)
    assert b.num_source_points == 2000 and b.fitness == 1.0
    np.testing.assert_array_equal(with_nan, before)
    np.testing.assert_array_equal(target, target_before)
    with pytest.raises(ValueError):
        b.T_target_source[0, 0] = 2.0  # results are read-only


def test_a_prepared_target_gives_the_same_answer_and_is_reusable():
    target = _blob()
    settings = IcpSettings(method="point_to_plane")
    prepared = prepare_target(target, settings=settings)
    assert isinstance(prepared, Target) and prepared.has_normals
    src1 = _apply(np.linalg.inv(T_TRUE), target[::2])
    src2 = _apply(np.linalg.inv(T_TRUE), target[1::2])
    r_array = icp(src1, target, settings)
    r_prepared = icp(src1, prepared, settings)
    np.testing.assert_allclose(r_array.T_target_source, r_prepared.T_target_source, atol=1e-12)
    r2 = icp(src2, prepared, settings)  # the same Target again, another frame
    assert _errors(r2.T_target_source, T_TRUE)[0] < 0.05


def test_point_to_plane_against_a_target_without_normals_is_refused():
    prepared = prepare_target(_blob(), settings=IcpSettings(method="point_to_point"))
    assert not prepared.has_normals
    with pytest.raises(RegistrationError, match="normals"):
        icp(_blob(), prepared, IcpSettings(method="point_to_plane"))


def _with_outliers(frac=0.3, seed=3):
    rng = np.random.default_rng(seed)
    target = _blob(3000)
    clean = _apply(np.linalg.inv(T_TRUE), target[:2000] + rng.normal(scale=2e-4, size=(2000, 3)))
    n_out = int(frac / (1 - frac) * clean.shape[0])
    lo, hi = clean.min(axis=0), clean.max(axis=0)
    junk = rng.uniform(lo - 0.05, hi + 0.05, size=(n_out, 3))
    junk += 0.04 * np.sign(rng.normal(size=(n_out, 1)))  # a shifted cloud of clutter, not symmetric noise
    return np.vstack([clean, junk]), target


@pytest.mark.parametrize("robust", [
    dict(trim_fraction=0.65),
    dict(kernel="tukey"),
    dict(kernel="huber", kernel_scale=0.002),
])
def test_trimming_and_robust_kernels_resist_injected_outliers(robust):
    source, target = _with_outliers()
    plain = icp(source, target, IcpSettings(max_iterations=100))
    robust_res = icp(source, target, IcpSettings(max_iterations=100, **robust))
    plain_deg, plain_m = _errors(plain.T_target_source, T_TRUE)
    deg, m = _errors(robust_res.T_target_source, T_TRUE)
    assert plain_deg > 1.0 or plain_m > 0.005  # 30 % clutter really pulls plain ICP off
    assert deg < plain_deg / 5 and m < plain_m / 5, (robust, deg, m, plain_deg, plain_m)
    assert deg < 0.5 and m < 0.002
    if robust.get("kernel") != "huber":  # Huber down-weights but never drops a match
        assert robust_res.fitness < 0.95  # the clutter is not counted as matched


def test_max_correspondence_distance_gates_matches():
    target = _blob()
    source = np.vstack([_apply(np.linalg.inv(T_TRUE), target), target + [0, 0, 1.0]])  # half far away
    res = icp(source, target, IcpSettings(max_correspondence_distance=0.05, max_iterations=100))
    assert res.fitness == pytest.approx(0.5)
    assert _errors(res.T_target_source, T_TRUE)[0] < 1e-4


def test_stopping_rules_and_history():
    target = _blob()
    source = _apply(np.linalg.inv(T_TRUE), target)
    seen = []
    res = icp(source, target, IcpSettings(max_iterations=3, tolerance=0, transform_epsilon=0),
              progress=lambda i, rec: seen.append((i, rec)))
    assert not res.converged and res.stop_reason == "max_iterations" and res.iterations == 3
    assert [i for i, _ in seen] == [1, 2, 3] and tuple(r for _, r in seen) == res.history
    assert all(isinstance(r, IcpIteration) for r in res.history)
    mses = [r.mse for r in res.history]
    assert mses[0] > mses[1] > mses[2]  # Besl–McKay: monotone decrease
    res_tau = icp(source, target, IcpSettings(max_iterations=500, tolerance=1e-9, transform_epsilon=0))
    assert res_tau.converged and res_tau.stop_reason == "tolerance"
    assert abs(res_tau.history[-2].mse - res_tau.history[-1].mse) < 1e-9
    res_eps = icp(source, target, IcpSettings(max_iterations=500, tolerance=0, transform_epsilon=1e-5))
    assert res_eps.converged and res_eps.stop_reason == "transform_epsilon"
    assert res_eps.history[-1].delta < 1e-5 <= res_eps.history[-2].delta


def test_voxel_size_downsamples_the_source_and_optionally_the_target():
    target = _blob(5000)
    source = _apply(np.linalg.inv(T_TRUE), target)
    res = icp(source, target, IcpSettings(method="point_to_plane", voxel_size=0.01, max_iterations=100))
    assert res.num_source_points < 2000
    prepared = prepare_target(target, settings=IcpSettings(voxel_size=0.01, downsample_target=True))
    assert 0.8 < prepared.points.shape[0] / res.num_source_points < 1.25  # same cell size, rotated cloud
    # Voxel centroids sit slightly inside a curved surface; point-to-plane makes that a small bias only.
    assert _errors(res.T_target_source, T_TRUE)[0] < 0.5


def test_too_few_correspondences_raise_instead_of_returning_identity():
    target = _blob()
    far = _transform([0, 0, 0], [1.0, 0, 0])
    with pytest.raises(ConvergenceError, match="correspondences"):
        icp(target, target, IcpSettings(max_correspondence_distance=0.01), init=far)


def test_bad_inputs_raise_specific_errors():
    good = _blob(100)
    with pytest.raises(EmptyInputError):
        icp(np.full((10, 3), np.nan), good)
    with pytest.raises(EmptyInputError):
        icp(good, np.empty((0, 3)))
    with pytest.raises(RegistrationError, match=r"\(10, 2\)"):
        icp(np.zeros((10, 2)), good)
    with pytest.raises(RegistrationError, match="rigid"):
        icp(good, good, init=np.diag([2.0, 1, 1, 1]))
    with pytest.raises(NonFiniteError):
        icp(good, good, init=np.full((4, 4), np.nan))
    with pytest.raises(RegistrationError, match="shape"):
        icp(good, good, init=np.eye(3))
    with pytest.raises(RegistrationError, match="IcpSettings"):
        icp(good, good, settings={"method": "point_to_point"})
    with pytest.raises(RegistrationError, match="normals must match"):
        prepare_target(good, normals=np.ones((5, 3)))


@pytest.mark.parametrize("field,value", [
    ("method", "plane"), ("max_correspondence_distance", 0.0), ("max_correspondence_distance", float("nan")),
    ("max_iterations", 0), ("max_iterations", 2.5), ("tolerance", -1.0), ("transform_epsilon", float("inf")),
    ("trim_fraction", 0.0), ("trim_fraction", 1.5), ("kernel", "cauchy"), ("kernel_scale", 0.0),
    ("voxel_size", -0.01), ("normal_k", 2), ("normal_radius", 0.0), ("degeneracy_threshold", 1.0),
])
def test_settings_validate_each_field(field, value):
    with pytest.raises(RegistrationError, match=field):
        IcpSettings(**{field: value})


def test_settings_are_frozen_and_defaults_are_sane():
    s = IcpSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.method = "point_to_plane"  # type: ignore[misc]
    assert s.method == "point_to_point" and math.isinf(s.max_correspondence_distance)
    assert s.trim_fraction == 1.0 and s.kernel == "none" and s.voxel_size == 0.0


@pytest.mark.parametrize("max_distance", [np.inf, 0.05, 0.01])
def test_tracked_nearest_neighbours_equal_a_fresh_scipy_search_at_every_step(max_distance):
    """The certificate that skips re-searching must never change an answer (scipy's cKDTree is the referee)."""
    from scipy.spatial import cKDTree

    from rbot_registration.kdtree import KdTree, TrackedNearest

    rng = np.random.default_rng(11)
    target = _blob(4000)
    source = _blob(3000, seed=12) + rng.normal(scale=0.003, size=(3000, 3))
    tracked = TrackedNearest(KdTree(target), max_distance)
    reference = cKDTree(target)
    P = source
    for step in range(25):
        scale = 0.02 if step % 7 == 0 else 1e-4 * 0.7**step  # occasional big jumps, mostly shrinking steps
        T = _transform(rng.normal(scale=scale, size=3), rng.normal(scale=scale, size=3))
        P = _apply(T, P)
        d2, idx = tracked.query(P)
        ref_d, ref_i = reference.query(P, distance_upper_bound=max_distance)
        found = ref_i < len(target)
        np.testing.assert_array_equal(idx < len(target), found)
        np.testing.assert_allclose(np.sqrt(d2[found]), ref_d[found], rtol=0, atol=1e-12)
        assert np.isinf(d2[~found]).all()
    assert tracked.searched < tracked.calls * P.shape[0]  # and it did skip work


_COMPILED = ("plane_rows", "cross_covariance", "gather_matches", "plane_normal_equations", "transform_points",
             "certify", "voxel_groups", "cell_scores")


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane", "point_to_plane both ways"])
def test_numpy_fallbacks_give_the_compiled_answer(monkeypatch, method):
    """Without numba, every compiled per-point loop has a numpy twin: switch them all off (and the kd-tree to
    pykdtree or scipy) and ICP must give the same result to rounding, from the same data."""
    from rbot_registration import _kernels, kdtree

    pytest.importorskip("numba")
    target = _blob(3000)
    T_true = _transform([0.05, -0.08, 0.03], [0.01, -0.004, 0.006])
    source = _apply(np.linalg.inv(T_true), target[::2]) + np.random.default_rng(2).normal(scale=5e-4, size=(1500, 3))
    settings = IcpSettings(method=method.split()[0], max_correspondence_distance=0.02, max_iterations=40,
                           voxel_size=0.004, bidirectional=method.endswith("both ways"))
    compiled = icp(source, prepare_target(target, settings=settings), settings)
    for name in _COMPILED:
        assert getattr(_kernels, name) is not None, f"_kernels.{name} is not compiled here"
        monkeypatch.setattr(_kernels, name, None)
    monkeypatch.setattr(kdtree, "BACKEND", "pykdtree" if kdtree._PyKDTree is not None else "scipy.cKDTree")
    fallback = icp(source, prepare_target(target, settings=settings), settings)
    assert fallback.iterations == compiled.iterations and fallback.num_inliers == compiled.num_inliers
    np.testing.assert_allclose(fallback.T_target_source, compiled.T_target_source, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fallback.hessian, compiled.hessian, rtol=1e-9, atol=1e-12)
    # the sandwich's per-cell scores: a hash table compiled, np.unique + bincount in the twin
    np.testing.assert_allclose(fallback.covariance, compiled.covariance, rtol=1e-6, atol=1e-12 * np.abs(
        compiled.covariance).max())
    rot, trans = _errors(compiled.T_target_source, T_true)
    assert rot < 0.1 and trans < 1e-3  # and the shared answer is right (0.5 mm noise, 4 mm voxels)
