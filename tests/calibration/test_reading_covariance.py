"""Samples that carry their reading's covariance (issue 23): the rigid fit's covariance against Monte Carlo, the
refinement weighted per sample against a finite-difference Gauss-Newton, and the input checks.

The references are brute force: 20 000 noisy rigid fits by an SVD written here, and central differences of the
exact residual.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rbot_calibration import CalibrationError, calibrate, refine
from rbot_calibration.reading_noise import rigid_fit_covariance
from rbot_calibration.simulate import MARKER, TARGET, sample_set
from rbot_geometry import se3


def _svd_fit(P, Q):
    """T with Q ≈ R P + t (Arun's SVD, written here as the reference)."""
    p0, q0 = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((Q - q0).T @ (P - p0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return se3.from_rotation_translation(R, q0 - R @ p0)


@pytest.mark.parametrize("points,sigma", [(MARKER, np.full(3, 0.25e-3)), (TARGET, np.array([0.2e-3, 0.2e-3, 1.2e-3]))])
def test_rigid_fit_covariance_matches_monte_carlo(points, sigma):
    rng = np.random.default_rng(4)
    T = se3.from_rotation_translation(Rotation.from_rotvec([0.3, -0.5, 1.0]).as_matrix(), [0.1, 0.05, 0.45])
    seen = points @ T[:3, :3].T + T[:3, 3]
    # the left error exp(δ) = T_fit T⁻¹, in the sensor frame
    d = np.array([se3.log(_svd_fit(points, seen + rng.normal(size=seen.shape) * sigma) @ se3.inverse(T))
                  for _ in range(20000)])
    P = rigid_fit_covariance(points, T, sigma**2)
    C = np.cov(d.T)
    # 20 000 draws: a variance within ~2 % (3 σ of its sampling error), a correlation within 0.03
    np.testing.assert_allclose(np.diag(C), np.diag(P), rtol=0.05)
    s = np.sqrt(np.diag(P))
    np.testing.assert_allclose(C / np.outer(s, s), P / np.outer(s, s), atol=0.03)
    # the whitened errors are chi-square(6)
    d2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(P), d)
    assert abs(np.mean(d2 <= chi2.ppf(0.9, 6)) - 0.9) < 0.01


def test_rigid_fit_covariance_refuses_collinear_points_and_bad_shapes():
    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    with pytest.raises(ValueError, match="collinear"):
        rigid_fit_covariance(line, np.eye(4), 1e-8)
    with pytest.raises(ValueError, match=r"point_covariance must be.*got \(2,\)"):
        rigid_fit_covariance(MARKER, np.eye(4), [1e-8, 1e-8])
    with pytest.raises(ValueError, match=r"points must be \(n, 3\)"):
        rigid_fit_covariance(MARKER[:2], np.eye(4), 1e-8)


@pytest.mark.parametrize("setup,frame", [("eye_to_hand", "child"), ("eye_in_hand", "parent")])
def test_per_sample_weights_give_the_finite_difference_gauss_newton_optimum(setup, frame):
    """Weighted by each sample's own covariance, the refined (X, Y) is where the exact weighted cost's gradient,
    by central differences, vanishes, and its covariance is that problem's (JᵀJ)⁻¹ times the fitted scale."""
    s = sample_set(setup, "wide", 3)
    res = calibrate(s.A, s.readings, setup=setup, covariance=s.covariances, leave_one_out=False)
    assert res.weighting == "reported" and not res.bad_samples
    B = s.readings if setup == "eye_to_hand" else se3.inverse(s.readings)
    Ad = se3.adjoint(se3.inverse(s.readings))
    W = refine.whitening(Ad @ s.covariances @ Ad.transpose(0, 2, 1))
    Jn = refine.numeric_jacobian(s.A, B, res.X, res.Y, W, frame)
    r = refine._whitened(s.A, B, res.X, res.Y, W, frame)
    C, Cn = res.covariance, res.noise_scale * np.linalg.inv(Jn.T @ Jn)
    s_, sn = np.sqrt(np.diag(C)), np.sqrt(np.diag(Cn))
    # the exact problem's Gauss-Newton step from there is a few % of one σ (the refinement's Jacobian is first
    # order in the residual, ~1e-3)
    step = np.linalg.solve(Jn.T @ Jn, Jn.T @ r)
    assert np.abs(step / sn).max() < 0.05, step / sn
    np.testing.assert_allclose(s_, sn, rtol=5e-3)
    np.testing.assert_allclose(C / np.outer(s_, s_), Cn / np.outer(sn, sn), atol=1e-2)
    # the reported covariances are right here (the robot adds a few µm): the fitted scale is near 1
    assert 0.6 < res.noise_scale < 1.6


def test_a_covariance_of_the_wrong_shape_or_not_positive_is_refused():
    s = sample_set("eye_to_hand", "wide", 3)
    with pytest.raises(CalibrationError, match=r"one \(6, 6\) per sample: \(20, 6, 6\), got \(19, 6, 6\)"):
        calibrate(s.A, s.readings, covariance=s.covariances[:19])
    C = s.covariances.copy()
    C[5] = -C[5]
    with pytest.raises(CalibrationError, match="covariance of sample 5 is not positive definite"):
        calibrate(s.A, s.readings, covariance=C)


def test_covariances_travel_with_the_samples_through_a_yaml_file_and_the_sampler(tmp_path):
    import yaml

    from rbot_calibration.io import read_covariances, read_samples
    from rbot_calibration.samples import StillSampler

    s = sample_set("eye_in_hand", "wide", 5, n=12)
    docs = [{"T_base_flange": a.ravel().tolist(), "T_sensor_target": b.ravel().tolist(),
             "covariance": c.ravel().tolist()} for a, b, c in zip(s.A, s.readings, s.covariances)]
    path = tmp_path / "samples.yaml"
    path.write_text(yaml.safe_dump({"setup": "eye_in_hand", "samples": docs}))
    A, B, setup = read_samples(path)
    C = read_covariances(path)
    np.testing.assert_allclose(C, s.covariances, rtol=1e-12)
    direct = calibrate(s.A, s.readings, setup="eye_in_hand", covariance=s.covariances, leave_one_out=False)
    read = calibrate(A, B, setup=setup, covariance=C, leave_one_out=False)
    np.testing.assert_allclose(read.X, direct.X, atol=1e-9)
    del docs[3]["covariance"]  # one sample without: no reported weights for the set
    path.write_text(yaml.safe_dump({"setup": "eye_in_hand", "samples": docs}))
    assert read_covariances(path) is None

    sampler = StillSampler()
    for k, (a, b, c) in enumerate(zip(s.A, s.readings, s.covariances)):
        sampler.add_robot(k * 10**9, a)
        sampler.take(k * 10**9, b, c if k != 3 else None)
    assert sampler.covariances() is None
    sampler.samples[3] = dataclasses.replace(sampler.samples[3], covariance=s.covariances[3])
    np.testing.assert_allclose(sampler.covariances(), s.covariances)


@pytest.mark.parametrize("setup", ["eye_to_hand", "eye_in_hand"])
def test_new_stations_with_their_covariance_hold_as_often_as_promised_and_a_knock_is_caught(setup, tmp_path):
    """Validation (issue 23, easy_handeye #53, #117) of a cell weighted by reported covariances, with each new
    station's own: its d² is chi-square(6)-sized, good cells hold, a 0.3° / 1 mm knock is caught."""
    from rbot_calibration import io
    from rbot_calibration.validate import validate

    from .test_handeye_validate import _knocked

    held, d2, knocked = 0, [], 0
    for seed in range(40, 60):
        s = sample_set(setup, "wide", seed, n=40)
        res = calibrate(s.A[:20], s.readings[:20], setup=setup, covariance=s.covariances[:20], leave_one_out=False)
        io.save_result(tmp_path / "cell.yaml", res)
        cal = io.load_result(tmp_path / "cell.yaml")
        v = validate(cal, s.A[20:], s.readings[20:], covariance=s.covariances[20:])
        held += v.holds
        d2 += list(v.sigmas**2)
        knocked += not validate(cal, s.A[20:], _knocked(setup, s.readings[20:]), covariance=s.covariances[20:]).holds
    # a good cell fails with probability ~1 % (a station) + 0.1 % (the sum): 2 or more of 20 has probability 2 %
    assert held >= 19, f"{held} of 20 good cells held"
    assert 0.8 < np.median(d2) / chi2.ppf(0.5, 6) < 1.25, np.median(d2)
    assert knocked == 20, f"{knocked} of 20 knocked cells were caught"


def test_the_calibration_bag_with_the_trackers_noise_recovers_the_truth_within_its_bounds():
    """The recorded scenario (rbot-sim-calibration: joint states through FK, fiducials through the paired core,
    0.25 mm per axis) read with the tracker's noise: every reading carries its covariance, and the result weighted
    by them holds the simulator's truth within 3 σ and sets aside the stations it spoiled."""
    import json
    import pathlib

    from rbot_calibration.bag_samples import samples_from_bag

    fixtures = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
    truth = json.loads((fixtures / "calibration.truth.json").read_text())
    A, B, C = samples_from_bag(fixtures / "calibration", "/joint_states", "/tracker/marker_fiducials",
                               model="ur5e", fiducial_sigma=truth["fle_m"], with_covariance=True)
    assert C is not None and C.shape == (len(A), 6, 6) and len(A) == len(truth["stations"])
    res = calibrate(A, B, covariance=C, leave_one_out=False)
    assert res.weighting == "reported"
    e = np.concatenate([se3.log(se3.inverse(res.X) @ np.array(truth["T_flange_marker"])),
                        se3.log(se3.inverse(res.Y) @ np.array(truth["T_base_tracker"]))])
    assert np.all(np.abs(e) <= 3.0 * res.std), (e / res.std).round(2)
    # its two spoiled stations (0.5° / 1 mm) are 8-10 σ of their own readings' noise: both set aside, no other
    # (with weights estimated from the residuals neither is: test_handeye_cli)
    assert sorted(b.index for b in res.bad_samples) == truth["bad_stations"], res.bad_samples
