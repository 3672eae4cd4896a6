"""Hand-eye calibration against the truth it was simulated from, against OpenCV, and its refusals.

The samples are simulated here: a robot flange at random poses, a fixed tracker and a marker on the flange,
``T_tracker_marker = T_base_tracker⁻¹ · T_base_flange · T_flange_marker``, with right-multiplied tracker
noise ``exp(η)``.  OpenCV (``calibrateHandEye``, ``calibrateRobotWorldHandEye``) is the reference we did not
write.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rbot_calibration import CalibrationError, calibrate
from rbot_calibration import closed_form as cf
from rbot_geometry import se3

cv2 = pytest.importorskip("cv2", reason="opencv-python-headless is a test requirement")

X_TRUE = se3.from_rotation_translation(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [0.02, 0.03, 0.10])
Y_TRUE = se3.from_rotation_translation(Rotation.from_rotvec([0.5, 1.2, -0.4]).as_matrix(), [1.0, 0.4, 0.8])
SIGMA_ROT, SIGMA_TRANS = math.radians(0.05), 0.3e-3


def _poses(rng, n: int, spread: float = 0.6) -> np.ndarray:
    R = Rotation.from_rotvec(rng.normal(0.0, spread, (n, 3))).as_matrix()
    return se3.from_rotation_translation(R, rng.uniform(-0.3, 0.3, (n, 3)) + [0.4, 0.0, 0.4])


def _samples(seed: int, n: int = 25, noise: float = 1.0, spread: float = 0.6):
    rng = np.random.default_rng(seed)
    A = _poses(rng, n, spread)
    eta = np.concatenate([rng.normal(0, SIGMA_ROT, (n, 3)), rng.normal(0, SIGMA_TRANS, (n, 3))], axis=1)
    return A, se3.inverse(Y_TRUE) @ A @ X_TRUE @ se3.exp(noise * eta)


def _err(T_est, T_true) -> tuple[float, float]:
    d = se3.log(se3.inverse(T_true) @ T_est)
    return math.degrees(np.linalg.norm(d[:3])), 1e3 * np.linalg.norm(d[3:])


def _cv(T):
    return list(T[:, :3, :3]), [t.reshape(3, 1) for t in T[:, :3, 3]]


@pytest.mark.parametrize("method", sorted(cf.HAND_EYE_METHODS) + sorted(cf.ROBOT_WORLD_METHODS))
def test_noise_free_samples_give_the_truth(method):
    A, B = _samples(1, noise=0.0)
    res = calibrate(A, B, method=method)
    for est, true in ((res.X, X_TRUE), (res.Y, Y_TRUE), (res.X_closed_form, X_TRUE), (res.Y_closed_form, Y_TRUE)):
        rot, trans = _err(est, true)
        assert rot < 1e-9 and trans < 1e-9, (method, rot, trans)


@pytest.mark.parametrize("method,code", [("tsai", "CALIB_HAND_EYE_TSAI"), ("park", "CALIB_HAND_EYE_PARK"),
                                         ("horaud", "CALIB_HAND_EYE_HORAUD"),
                                         ("daniilidis", "CALIB_HAND_EYE_DANIILIDIS")])
def test_hand_eye_closed_forms_equal_opencv(method, code):
    # OpenCV's Tsai takes the minimal quaternion without fixing its sign, which flips it for motions beyond
    # 120°; keep the motions under 110° so that both read the same equations.
    A, B = _samples(2, spread=0.25)
    MA, _ = cf.relative_motions(A, B)
    assert np.degrees(np.linalg.norm(se3.log(MA)[:, :3], axis=1)).max() < 110
    C = se3.inverse(B)  # our A X = Y B is OpenCV's eye-in-hand A X C = const with C = B⁻¹
    R, t = cv2.calibrateHandEye(*_cv(A), *_cv(C), method=getattr(cv2, code))
    X_cv = se3.from_rotation_translation(R, t.ravel())
    X = cf.HAND_EYE_METHODS[method](A, B)
    rot, trans = _err(X, X_cv)
    rot_true, trans_true = _err(X, X_TRUE)
    assert 1e-4 < rot_true < 0.1 and 1e-3 < trans_true < 1.0  # the noise moved it: the agreement is not vacuous
    if method != "tsai":
        assert rot < 1e-9 and trans < 1e-9
    else:
        # OpenCV 5.1's Tsai lands 0.003° from the published formula on these samples (a difference we could not
        # trace in its source); both are equally close to the truth.
        assert rot < 0.25 * rot_true and trans < 0.25 * trans_true
        cv_rot, cv_trans = _err(X_cv, X_TRUE)
        assert abs(cv_rot - rot_true) < 0.3 * rot_true and abs(cv_trans - trans_true) < 0.3 * trans_true


@pytest.mark.parametrize("method,code", [("shah", "CALIB_ROBOT_WORLD_HAND_EYE_SHAH"),
                                         ("li", "CALIB_ROBOT_WORLD_HAND_EYE_LI")])
def test_robot_world_closed_forms_equal_opencv(method, code):
    A, B = _samples(3)
    # OpenCV solves A X = Z B with A = world2cam, B = base2gripper; hand it ours as they are.
    R_x, t_x, R_y, t_y = cv2.calibrateRobotWorldHandEye(*_cv(A), *_cv(B), method=getattr(cv2, code))
    X, Y = cf.ROBOT_WORLD_METHODS[method](A, B)
    for ours, theirs in ((X, se3.from_rotation_translation(R_x, t_x.ravel())),
                         (Y, se3.from_rotation_translation(R_y, t_y.ravel()))):
        rot, trans = _err(ours, theirs)
        assert rot < 1e-9
        if method == "shah":
            assert trans < 1e-9
        else:  # Li: OpenCV keeps the translations of the unconstrained solve; we solve them again with the
            # orthonormal R_Y, so they differ by less than the noise's own effect on them.
            assert trans < 0.5 * SIGMA_TRANS * 1e3


def test_eye_in_hand_matches_opencv_documented_use():
    rng = np.random.default_rng(4)
    T_base_flange = _poses(rng, 20, 0.25)
    T_flange_camera, T_base_target = X_TRUE, Y_TRUE
    T_camera_target = se3.inverse(T_flange_camera) @ se3.inverse(T_base_flange) @ T_base_target
    T_camera_target = T_camera_target @ se3.exp(rng.normal(0, 1e-3, (20, 6)))
    R, t = cv2.calibrateHandEye(*_cv(T_base_flange), *_cv(T_camera_target), method=cv2.CALIB_HAND_EYE_PARK)
    res = calibrate(T_base_flange, T_camera_target, setup="eye_in_hand", method="park")
    assert res.names == ("T_flange_camera", "T_base_target")
    rot, trans = _err(res.X_closed_form, se3.from_rotation_translation(R, t.ravel()))
    assert rot < 1e-9 and trans < 1e-9
    # the refined result's error against its covariance: over many seeds, in test_handeye_seeds.py


def test_covariance_is_honest_over_many_trials():
    """The 12-d error's Mahalanobis distance under the reported covariance follows chi-square(12)."""
    d2 = []
    for seed in range(120):
        A, B = _samples(100 + seed, n=20)
        res = calibrate(A, B, reject_outliers=False, leave_one_out=False)
        e = np.concatenate([se3.log(se3.inverse(res.X) @ X_TRUE), se3.log(se3.inverse(res.Y) @ Y_TRUE)])
        d2.append(e @ np.linalg.solve(res.covariance, e))
    d2 = np.array(d2)
    inside = np.mean(d2 <= chi2.ppf(0.99, 12))
    assert inside >= 0.95, (inside, np.mean(d2))
    assert 9.0 < np.mean(d2) < 16.0, np.mean(d2)  # chi-square(12) has mean 12


def test_refinement_is_at_least_as_good_as_the_closed_forms_on_average():
    err = {"refined": [], "tsai": [], "park": []}
    for seed in range(30):
        A, B = _samples(300 + seed, n=15)
        res = calibrate(A, B, method="tsai", leave_one_out=False)
        err["refined"].append(_err(res.Y, Y_TRUE)[1])
        err["tsai"].append(_err(res.Y_closed_form, Y_TRUE)[1])
        err["park"].append(_err(cf.y_from_x(A, B, cf.park_martin(A, B)), Y_TRUE)[1])
    assert np.mean(err["refined"]) <= min(np.mean(err["tsai"]), np.mean(err["park"])) * 1.02, err


def test_bad_samples_are_set_aside_and_named():
    A, B = _samples(5, n=30)
    B = B.copy()
    for k, bump in ((7, [0.03, 0, 0, 0, 0.004, 0]), (19, [0, 0, 0, 0.006, 0, 0])):
        B[k] = B[k] @ se3.exp(np.array(bump))
    res = calibrate(A, B)
    assert sorted(b.index for b in res.bad_samples) == [7, 19]
    assert all(f"sample {b.index}:" in b.reason and "σ" in b.reason for b in res.bad_samples)
    assert not res.used[7] and not res.used[19] and res.used.sum() == 28
    e = np.concatenate([se3.log(se3.inverse(res.X) @ X_TRUE), se3.log(se3.inverse(res.Y) @ Y_TRUE)])
    assert np.all(np.abs(e) <= 4 * res.std)


def test_leave_one_out_is_of_the_size_the_covariance_predicts():
    A, B = _samples(6, n=25)
    res = calibrate(A, B)
    # Dropping one of N samples moves the estimate by about sqrt(1/(N-1)) of its standard deviation.
    predicted_rot = math.degrees(np.linalg.norm(res.std[[0, 1, 2, 6, 7, 8]])) / math.sqrt(24)
    assert 0.3 * predicted_rot < res.loo_rot_deg < 3.0 * predicted_rot


def test_too_few_samples_are_refused():
    A, B = _samples(7, n=2)
    with pytest.raises(CalibrationError, match="at least 3 samples"):
        calibrate(A, B)


def test_parallel_rotation_axes_are_refused():
    rng = np.random.default_rng(8)
    axis = np.array([0.0, 0.0, 1.0])
    R = Rotation.from_rotvec(np.outer(rng.uniform(-1.5, 1.5, 10), axis)).as_matrix()
    A = se3.from_rotation_translation(R, rng.uniform(-0.3, 0.3, (10, 3)))
    B = se3.inverse(Y_TRUE) @ A @ X_TRUE
    with pytest.raises(CalibrationError, match="same axis"):
        calibrate(A, B)


def test_no_rotation_is_refused():
    rng = np.random.default_rng(9)
    A = se3.from_rotation_translation(np.eye(3), rng.uniform(-0.3, 0.3, (8, 3)))
    with pytest.raises(CalibrationError, match="rotated at most"):
        calibrate(A, se3.inverse(Y_TRUE) @ A @ X_TRUE)


def test_malformed_samples_name_what_is_wrong():
    A, B = _samples(10, n=6)
    bad = A.copy()
    bad[3, :3, :3] *= 1.1
    with pytest.raises(CalibrationError, match=r"T_base_flange\[3\].*not orthonormal"):
        calibrate(bad, B)
    with pytest.raises(CalibrationError, match="same N"):
        calibrate(A, B[:5])
    with pytest.raises(CalibrationError, match="setup must be one of"):
        calibrate(A, B, setup="eye_on_hand")
    with pytest.raises(CalibrationError, match="method must be one of"):
        calibrate(A, B, method="andreff")


def test_refinement_jacobian_matches_finite_differences_near_the_solution():
    from rbot_calibration import refine

    A, B = _samples(21, n=10)
    res = calibrate(A, B, leave_one_out=False)
    w = refine.whitening(res.noise_covariance)
    J, Jn = refine._jacobian(A, B, res.X, res.Y, w), refine.numeric_jacobian(A, B, res.X, res.Y, w)
    # first order in the residual (|r| ~ 1e-3): the two agree to that order
    assert np.abs(J - Jn).max() <= 5e-3 * np.abs(Jn).max()
    cov_n = np.linalg.inv(Jn.T @ Jn)
    np.testing.assert_allclose(np.sqrt(np.diag(res.covariance)), np.sqrt(np.diag(cov_n)), rtol=5e-3)
