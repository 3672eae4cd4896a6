"""Projective-association tracking (rbot_registration.projective) against what we did not write: a pinhole camera
we set up, the simulator's truth (rendered depth frames, Kinect noise), the χ²(6) law an honest covariance gives,
and kd-tree ICP's nearest-point matches (itself held to Open3D in test_icp.py) on the same frames."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import binom, chi2

from rbot_registration.accuracy import angle_mm, chi2_bound, mahalanobis2, pose_error
from rbot_registration.errors import ConvergenceError, RegistrationError
from rbot_registration.icp import IcpSettings, icp, prepare_target
from rbot_registration.projective import (
    NotPinholeError,
    Pinhole,
    ProjectiveTracker,
    _supersampled,
    pinhole_from_organized,
)

N_FRAMES = 48


def _pinhole_image(cam: Pinhole, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    z = rng.uniform(0.5, 4.0, u.shape)
    xyz = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=-1).astype(np.float32)
    xyz[rng.random(u.shape) < 0.3] = np.nan  # holes, as a depth camera has
    return xyz


def test_pinhole_intrinsics_are_recovered_from_an_organized_cloud():
    cam = Pinhole(500.0, 510.0, 321.3, 239.7, 640, 480)
    got = pinhole_from_organized(_pinhole_image(cam))
    np.testing.assert_allclose([got.fx, got.fy, got.cx, got.cy], [cam.fx, cam.fy, cam.cx, cam.cy], rtol=1e-5)
    assert (got.width, got.height) == (640, 480)


def test_a_cloud_that_is_not_a_pinhole_image_is_refused():
    xyz = _pinhole_image(Pinhole(500.0, 500.0, 320.0, 240.0, 64, 48))
    shuffled = np.random.default_rng(1).permutation(xyz.reshape(-1, 3)).reshape(xyz.shape)
    with pytest.raises(NotPinholeError, match="not a pinhole"):
        pinhole_from_organized(shuffled)
    with pytest.raises(RegistrationError, match=r"\(H, W, 3\)"):
        pinhole_from_organized(xyz.reshape(-1, 3))


def test_a_supersampled_camera_puts_a_point_in_the_sub_pixels_of_its_frame_pixel():
    cam = Pinhole(145.0, 145.0, 79.875, 59.875, 160, 120)
    fine = _supersampled(cam, 640)
    assert fine.scale == 4 and (fine.width, fine.height) == (640, 480)
    rng = np.random.default_rng(2)
    p = rng.uniform([-0.5, -0.4, 1.0], [0.5, 0.4, 2.0], (1000, 3))
    x = cam.fx * p[:, 0] / p[:, 2] + cam.cx + 0.5
    u = np.floor(x)
    uf = np.floor(fine.fx * p[:, 0] / p[:, 2] + fine.cx + 0.5)
    inside = np.abs(x - np.round(x)) > 1e-6  # not on a pixel border, where rounding may go either way
    np.testing.assert_array_equal(np.floor(uf[inside] / 4), u[inside])


def test_a_mesh_or_a_target_without_normals_is_refused():
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(RegistrationError, match="normals"):
        ProjectiveTracker(prepare_target(pts))


def _rendered(decimation: int, n_frames: int):
    """(target, [(organized frame, truth, a start 1° and 1.4 cm off)]): the simulator's scene and camera path."""
    from rbot_sim.depth_camera import frame_rng
    from rbot_sim.scene import sample_model
    from rbot_sim.sim_depth import MODEL_SEED, MODEL_SPACING, SimulatedDepth

    sim = SimulatedDepth(seed=21, decimation=decimation)
    points, normals = sample_model(sim.mesh, MODEL_SPACING, MODEL_SEED)
    target = prepare_target(points, normals, IcpSettings(method="point_to_plane"))
    out = []
    for k in range(n_frames):
        T = sim.path.at(0.66 * k)
        start = np.eye(4)
        start[:3, :3] = Rotation.from_rotvec(np.radians(1.0) * np.array([1, -2, 2]) / 3).as_matrix() @ T[:3, :3]
        start[:3, 3] = T[:3, 3] + np.array([1.0, -1.0, 0.5]) / 100
        out.append((sim.camera.render(T, frame_rng(sim.seed, k)).points, T, start))
    return target, out


@pytest.fixture(scope="module")
def frames():
    return _rendered(4, N_FRAMES)


@pytest.mark.slow
def test_tracking_rendered_frames_is_as_accurate_as_nearest_point_icp_and_its_covariance_is_honest(frames):
    """48 rendered frames (160x120, Kinect noise) from the truth moved by 1° and 1.4 cm (a tracking start): the
    errors' p50 and p95 within 15 % (+ 0.01 mm / 0.002°) of kd-tree ICP's on the same frames and settings, every
    frame converged and locked on, and the covariance's 99 % ellipsoid holding at least binomial(48, 0.99)'s 1 %
    quantile of the frames with the median d² inside χ²(6)'s quartiles (test_accuracy_sim's rule)."""
    target, rendered = frames
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=None)
    tracker = ProjectiveTracker(target, settings)
    ours, ref, d2 = [], [], []
    for xyz, T, start in rendered:
        r = tracker.register(xyz, start)
        assert r.converged and r.fitness > 0.95, (r.history, r.fitness)
        ours.append(angle_mm(r.T_target_source @ np.linalg.inv(T)))
        d2.append(mahalanobis2(pose_error(r.T_target_source, T), r.covariance))
        flat = xyz.reshape(-1, 3)
        ri = icp(flat[np.isfinite(flat).all(axis=1)].astype(np.float64), target, settings, start)
        ref.append(angle_mm(ri.T_target_source @ np.linalg.inv(T)))
    for q in (50, 95):
        mine, theirs = np.percentile(ours, q, axis=0), np.percentile(ref, q, axis=0)
        assert np.all(mine <= 1.15 * theirs + [0.002, 0.01]), (q, mine, theirs)
    d2 = np.array(d2)
    assert np.sum(d2 <= chi2_bound(0.99)) >= binom.ppf(0.01, N_FRAMES, 0.99), np.sort(d2)
    assert chi2.ppf(0.25, 6) < np.median(d2) < chi2.ppf(0.75, 6), np.median(d2)


def test_a_start_with_the_model_out_of_view_raises(frames):
    target, rendered = frames
    xyz, T, _ = rendered[0]
    away = T.copy()
    away[:3, 3] += [0.0, 0.0, 50.0]  # the camera 50 m off: nothing is rendered near its points
    with pytest.raises(ConvergenceError):
        ProjectiveTracker(target, IcpSettings(method="point_to_plane", max_correspondence_distance=0.05)).register(
            xyz, away)


@pytest.mark.slow
def test_full_resolution_frames_track_as_well_as_nearest_point_icp_on_the_same_sampling():
    """640x480 rendered frames (a depth camera's full resolution): the levels scale with the width, so the finest
    is a 160x120 sampling of the frame; its errors' p50 and p95 within 15 % (+ 0.01 mm / 0.002°) of kd-tree ICP's
    on those same points, every frame converged, and no frame outside the covariance's 99.9 % ellipsoid."""
    from rbot_registration.projective import organized_points

    target, rendered = _rendered(1, 8)
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=None)
    tracker = ProjectiveTracker(target, settings)
    ours, ref, d2 = [], [], []
    for xyz, T, start in rendered:
        assert xyz.shape[:2] == (480, 640)
        r = tracker.register(xyz, start)
        assert r.converged and r.fitness > 0.95, (r.history, r.fitness)
        assert r.num_source_points == organized_points(xyz, 4).shape[0]  # the quality figures' 160x120 sampling
        ours.append(angle_mm(r.T_target_source @ np.linalg.inv(T)))
        d2.append(mahalanobis2(pose_error(r.T_target_source, T), r.covariance))
        ri = icp(organized_points(xyz, 4), target, replace_gate(settings, r), start)
        ref.append(angle_mm(ri.T_target_source @ np.linalg.inv(T)))
    for q in (50, 95):
        mine, theirs = np.percentile(ours, q, axis=0), np.percentile(ref, q, axis=0)
        assert np.all(mine <= 1.15 * theirs + [0.002, 0.01]), (q, mine, theirs)
    assert max(d2) <= chi2_bound(0.999), np.sort(d2)


def replace_gate(settings: IcpSettings, result) -> IcpSettings:
    """The same settings with the correspondence distance the tracker derived (both then gate alike)."""
    from dataclasses import replace

    return replace(settings, max_correspondence_distance=result.max_correspondence_distance)


@pytest.mark.slow
def test_the_noise_model_and_huber_weigh_the_projective_matches_as_icp_weighs_its_own(frames):
    """With ``noise_model=kinect_v1`` and ``kernel=huber`` (matching._weigh, as kd-tree ICP weighs its matches) the
    rendered frames' errors against truth are below the unweighted tracker's at p50 (rotation and translation),
    and the covariance (weighted sandwich) still holds the frames: median d² inside χ²(6)'s quartiles and at least
    binomial(48, 0.99)'s 1 % quantile inside the 99 % ellipsoid."""
    target, rendered = frames
    plain = ProjectiveTracker(target, IcpSettings(method="point_to_plane", max_correspondence_distance=None))
    weighted = ProjectiveTracker(target, IcpSettings(method="point_to_plane", max_correspondence_distance=None,
                                                     noise_model="kinect_v1", kernel="huber"))
    errs, d2 = {"plain": [], "weighted": []}, []
    for xyz, T, start in rendered:
        errs["plain"].append(angle_mm(plain.register(xyz, start).T_target_source @ np.linalg.inv(T)))
        r = weighted.register(xyz, start)
        assert r.converged, r.history
        errs["weighted"].append(angle_mm(r.T_target_source @ np.linalg.inv(T)))
        d2.append(mahalanobis2(pose_error(r.T_target_source, T), r.covariance))
    p50 = {k: np.percentile(v, 50, axis=0) for k, v in errs.items()}
    assert np.all(p50["weighted"] < p50["plain"]), p50
    d2 = np.array(d2)
    assert np.sum(d2 <= chi2_bound(0.99)) >= binom.ppf(0.01, N_FRAMES, 0.99), np.sort(d2)
    assert chi2.ppf(0.25, 6) < np.median(d2) < chi2.ppf(0.75, 6), np.median(d2)


def test_the_quality_figures_from_compiled_sums_are_those_of_the_matches_arrays(frames, monkeypatch):
    """Unweighted, the tracker makes its quality figures from the matches' sums (the lean path's passes, compiled
    or not); they equal :func:`rbot_registration.quality.quality` of the same matches as arrays, the weighted
    path's way: same pose, fitness, RMSE, Hessian, covariance."""
    target, rendered = frames
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=None)
    sums = [ProjectiveTracker(target, settings).register(xyz, start) for xyz, _, start in rendered[:6]]
    monkeypatch.setattr(ProjectiveTracker, "_quality_from_sums", False)
    arrays = [ProjectiveTracker(target, settings).register(xyz, start) for xyz, _, start in rendered[:6]]
    for a, b in zip(sums, arrays):
        assert np.array_equal(a.T_target_source, b.T_target_source)
        assert (a.num_inliers, a.num_source_points, a.degeneracy.classification) == (
            b.num_inliers, b.num_source_points, b.degeneracy.classification)
        np.testing.assert_allclose([a.fitness, a.inlier_rmse, a.sigma2], [b.fitness, b.inlier_rmse, b.sigma2],
                                   rtol=1e-9)
        np.testing.assert_allclose(a.hessian, b.hessian, rtol=1e-9, atol=1e-9 * np.abs(b.hessian).max())
        np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7, atol=1e-9 * np.abs(b.covariance).max())


def test_a_frame_projection_does_not_lock_on_to_is_registered_again_by_the_kd_tree(frames):
    """From 3° and 3 cm off (a first frame, a jump: beyond projective association's few-pixel basin), icp_node's
    rule (register_or_nearest) locks on to every rendered frame: where projection alone did not converge or lock on
    (some frames, or the test is void), the result is kd-tree ICP's from the same start on the same sampling, and
    every frame ends within 0.05° and 0.5 mm of the truth (whether kd-tree ICP met its own stopping test is its
    affair, held elsewhere)."""
    target, rendered = frames
    # the gate benchmarks/registration_accuracy.py derives from the depth_sim bag's first frame (23 mm); the
    # larger one derived from these frames lets projection lock on from these starts too
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.023)
    tracker = ProjectiveTracker(target, settings)
    fell_back = 0
    for xyz, T, _ in rendered[24:40]:  # frames 28 on: farther views, where projection alone stops short
        start = np.eye(4)
        start[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([1, -2, 2]) / 3).as_matrix() @ T[:3, :3]
        start[:3, 3] = T[:3, 3] + np.array([2.0, -2.0, 1.0]) / 100
        r, how = tracker.register_or_nearest(xyz, start)
        if how != "projective":
            fell_back += 1
            flat = xyz.reshape(-1, 3)  # 160x120: the quality sampling is every pixel
            ref = icp(flat[np.isfinite(flat).all(axis=1)].astype(np.float64), target,
                      replace_gate(settings, r), start)
            np.testing.assert_allclose(r.T_target_source, ref.T_target_source, atol=1e-9)
        assert r.fitness > 0.95, (how, r.history[-3:], r.fitness)
        deg, mm = angle_mm(r.T_target_source @ np.linalg.inv(T))
        assert deg < 0.05 and mm < 0.5, (how, deg, mm)
    assert fell_back > 0, "no frame fell back: the starts did not test the rule"
