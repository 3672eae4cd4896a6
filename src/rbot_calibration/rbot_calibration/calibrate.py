"""Hand-eye calibration from robot and sensor poses: one call, one frozen result.

Two set-ups, one equation ``A_i X = Y B_i`` (see :mod:`rbot_calibration.closed_form`):

- ``eye_to_hand``, a tracker in the world sees a marker on the flange: the reading is ``T_tracker_marker``,
  ``X = T_flange_marker``, ``Y = T_base_tracker``;
- ``eye_in_hand``, a camera on the flange sees a fixed target: the reading is ``T_camera_target``,
  ``X = T_flange_camera``, ``Y = T_base_target``.

For ``eye_in_hand`` the reading is inverted (``B_i = T_target_camera``) so that the same equation holds:
``T_base_flange · T_flange_camera = T_base_target · T_target_camera``.

The closed form (any method of :data:`METHODS`) starts a Gauss–Newton refinement over every sample
(:mod:`rbot_calibration.refine`); samples whose whitened residual is beyond the chi-square bound are set aside
one at a time, and the result says which and why.  Set-ups that cannot determine the answer (too few samples,
no rotation, all rotation axes parallel, or a singular Hessian) are refused with :class:`CalibrationError`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rbot_geometry import se3
from rbot_geometry.errors import NotRigidError

from . import closed_form, refine

__all__ = ["calibrate", "CalibrationResult", "BadSample", "CalibrationError", "METHODS", "SETUPS"]

METHODS = tuple(closed_form.HAND_EYE_METHODS) + tuple(closed_form.ROBOT_WORLD_METHODS)
SETUPS = ("eye_to_hand", "eye_in_hand")
_NAMES = {"eye_to_hand": ("T_flange_marker", "T_base_tracker"), "eye_in_hand": ("T_flange_camera", "T_base_target")}
#: Chance that a set of good samples loses one to the outlier test (the per-sample bound is Bonferroni's).
FALSE_REJECTION = 0.01
#: a motion rotating less than this carries no rotation-axis information.
MIN_MOTION_DEG = 2.0
#: two rotation axes closer than this (degrees) count as parallel.
PARALLEL_DEG = 5.0
# median |r| of a 3-D isotropic Gaussian with unit σ: sqrt(chi2(3).ppf(0.5)).
_MEDIAN_NORM_3D = 1.5382


class CalibrationError(ValueError):
    """The samples cannot determine the calibration, or are malformed; the message says what is missing."""


@dataclasses.dataclass(frozen=True)
class BadSample:
    """A sample the calibration set aside: its index in the input and why."""

    index: int
    reason: str


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """The calibration and everything needed to trust it.

    ``X``, ``Y``: (4, 4) of ``A_i X = Y B_i`` (named by :attr:`names`: e.g. ``T_flange_marker``,
    ``T_base_tracker``).  ``covariance``: (12, 12) over the right perturbations ``[δx; δy]``, each ``[ω; v]``
    (rad, m).  ``residuals``: (N, 6) ``[ω; v]`` of every input sample under the final estimate.  ``used``: (N,)
    bool.  ``loo_rot_deg`` / ``loo_trans_mm``: RMS change of the estimate when one used sample is left out.
    """

    setup: str
    method: str
    X: np.ndarray
    Y: np.ndarray
    X_closed_form: np.ndarray
    Y_closed_form: np.ndarray
    covariance: np.ndarray
    sigma_rot: float
    sigma_trans: float
    residuals: np.ndarray
    used: np.ndarray
    bad_samples: tuple[BadSample, ...]
    loo_rot_deg: float
    loo_trans_mm: float
    iterations: int

    @property
    def names(self) -> tuple[str, str]:
        return _NAMES[self.setup]

    def as_dict(self) -> dict[str, np.ndarray]:
        """``{names[0]: X, names[1]: Y}``."""
        return {self.names[0]: self.X, self.names[1]: self.Y}

    @property
    def std(self) -> np.ndarray:
        """(12,) one-sigma of ``[δx; δy]`` (rad, m)."""
        return np.sqrt(np.diag(self.covariance))

    @property
    def residual_rot_deg(self) -> np.ndarray:
        return np.degrees(np.linalg.norm(self.residuals[:, :3], axis=1))

    @property
    def residual_trans_mm(self) -> np.ndarray:
        return 1e3 * np.linalg.norm(self.residuals[:, 3:], axis=1)


def _check_samples(T_base_flange, T_sensor_target, min_samples: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        A = se3.check_rigid(T_base_flange, atol=1e-5, name="T_base_flange")
        B = se3.check_rigid(T_sensor_target, atol=1e-5, name="T_sensor_target")
    except NotRigidError as e:
        raise CalibrationError(str(e)) from None
    if A.ndim != 3 or B.ndim != 3 or len(A) != len(B):
        raise CalibrationError(f"expected two (N, 4, 4) stacks of the same N, got {A.shape} and {B.shape}")
    if len(A) < min_samples:
        raise CalibrationError(f"need at least {min_samples} samples (robot pose + sensor pose), got {len(A)}")
    return A, B


def _check_motions(A: np.ndarray) -> None:
    """Refuse sample sets whose robot rotations cannot determine X: no rotation, or parallel axes."""
    MA, _ = closed_form.relative_motions(A, A)
    w = se3.log(MA)[:, :3]
    angle = np.linalg.norm(w, axis=1)
    moving = angle > math.radians(MIN_MOTION_DEG)
    if moving.sum() == 0:
        raise CalibrationError(f"the flange rotated at most {math.degrees(angle.max()):.2f}° between samples: "
                               "rotate it by 10° or more about two different axes")
    axes = w[moving] / angle[moving, None]
    s = np.linalg.svd(axes, compute_uv=False)
    if len(s) < 2 or s[1] < math.sin(math.radians(PARALLEL_DEG)) * s[0]:
        raise CalibrationError(
            f"every rotation between samples is about the same axis {np.round(axes[0], 3).tolist()} (within "
            f"{PARALLEL_DEG}°): the rotation about it and the translation along it are not determined; "
            "add samples rotated about a second axis")


def _sigmas(r: np.ndarray, robust: bool) -> tuple[float, float]:
    """Noise scales (rad, m) of the residual's rotation and translation parts (a floor keeps them positive)."""
    n_rot, n_tr = np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)
    if robust:
        s_rot, s_tr = np.median(n_rot) / _MEDIAN_NORM_3D, np.median(n_tr) / _MEDIAN_NORM_3D
    else:
        dof = max(3 * len(r) - 6, 1)  # 12 parameters shared between the two parts
        s_rot, s_tr = math.sqrt((n_rot**2).sum() / dof), math.sqrt((n_tr**2).sum() / dof)
    return max(s_rot, 1e-12), max(s_tr, 1e-12)


def _d2(r: np.ndarray, s_rot: float, s_tr: float) -> np.ndarray:
    return (r[:, :3] ** 2).sum(axis=1) / s_rot**2 + (r[:, 3:] ** 2).sum(axis=1) / s_tr**2


def _closed_form(A, B, method: str) -> tuple[np.ndarray, np.ndarray]:
    if method in closed_form.HAND_EYE_METHODS:
        X = closed_form.HAND_EYE_METHODS[method](A, B)
        return X, closed_form.y_from_x(A, B, X)
    if method in closed_form.ROBOT_WORLD_METHODS:
        return closed_form.ROBOT_WORLD_METHODS[method](A, B)
    raise CalibrationError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


def _reject(A, B, X, Y, used: np.ndarray, max_rejected: int, min_samples: int) -> list[BadSample]:
    """Set aside, one at a time, the worst sample beyond the chi-square bound (robust noise scale)."""
    from scipy.stats import chi2  # here, not at the top: the package's slowest import, which only this bound needs

    bad: list[BadSample] = []
    bound = float(chi2.ppf(1.0 - FALSE_REJECTION / len(A), 6))
    while len(bad) < max_rejected and used.sum() > min_samples:
        r = refine.residuals(A, B, X, Y)
        s_rot, s_tr = _sigmas(r[used], robust=True)
        d2 = np.where(used, _d2(r, s_rot, s_tr), -1.0)
        k = int(np.argmax(d2))
        if d2[k] <= bound:
            break
        used[k] = False
        bad.append(BadSample(k, f"sample {k}: residual {math.degrees(np.linalg.norm(r[k, :3])):.3f}° / "
                                f"{1e3 * np.linalg.norm(r[k, 3:]):.2f} mm is {math.sqrt(d2[k]):.1f}σ from the fit "
                                f"of the others (bound {math.sqrt(bound):.1f}σ)"))
        fit = refine.refine(A[used], B[used], X, Y, s_rot, s_tr, max_iterations=5)
        X, Y = fit.X, fit.Y
    return bad


def _leave_one_out(A, B, fit: refine.Refined, s_rot: float, s_tr: float) -> tuple[float, float]:
    if len(A) <= 3:
        return math.nan, math.nan
    rot, tr = [], []
    for k in range(len(A)):
        keep = np.arange(len(A)) != k
        f = refine.refine(A[keep], B[keep], fit.X, fit.Y, s_rot, s_tr, max_iterations=3)
        d = np.concatenate([se3.log(se3.inverse(fit.X) @ f.X), se3.log(se3.inverse(fit.Y) @ f.Y)])
        rot.append(np.linalg.norm(d[[0, 1, 2, 6, 7, 8]]))
        tr.append(np.linalg.norm(d[[3, 4, 5, 9, 10, 11]]))
    return math.degrees(math.sqrt(np.mean(np.square(rot)))), 1e3 * math.sqrt(np.mean(np.square(tr)))


def calibrate(T_base_flange, T_sensor_target, *, setup: str = "eye_to_hand", method: str = "park",
              reject_outliers: bool = True, leave_one_out: bool = True, min_samples: int = 3) -> CalibrationResult:
    """Solve the calibration from N samples.

    T_base_flange: (N, 4, 4) the robot's flange poses (from FK or /tf).  T_sensor_target: (N, 4, 4) the sensor's
    readings at the same instants (``T_tracker_marker`` or ``T_camera_target``).  ``setup``: one of
    :data:`SETUPS`; ``method``: the closed form that starts the refinement, one of :data:`METHODS`.
    ``reject_outliers``: set aside samples beyond the chi-square bound (at most a fifth of them);
    ``leave_one_out``: compute the leave-one-out consistency figures (N more refinements).
    """
    if setup not in SETUPS:
        raise CalibrationError(f"setup must be one of {', '.join(SETUPS)}, got {setup!r}")
    A, B = _check_samples(T_base_flange, T_sensor_target, min_samples)
    if setup == "eye_in_hand":
        B = se3.inverse(B)
    _check_motions(A)
    X0, Y0 = _closed_form(A, B, method)
    used = np.ones(len(A), dtype=bool)
    bad = _reject(A, B, X0, Y0, used, len(A) // 5, min_samples) if reject_outliers else []
    if bad:
        _check_motions(A[used])
    s_rot, s_tr = _sigmas(refine.residuals(A[used], B[used], X0, Y0), robust=False)
    fit = refine.refine(A[used], B[used], X0, Y0, s_rot, s_tr)
    s_rot, s_tr = _sigmas(fit.residuals, robust=False)
    fit = refine.refine(A[used], B[used], fit.X, fit.Y, s_rot, s_tr, max_iterations=5)
    lost = refine.unobservable_directions(fit.H)
    if lost:
        raise CalibrationError("the samples do not determine " + "; ".join(lost) +
                               " (the Hessian is singular there): add samples that move along those directions")
    loo_rot, loo_tr = _leave_one_out(A[used], B[used], fit, s_rot, s_tr) if leave_one_out else (math.nan, math.nan)
    return CalibrationResult(
        setup=setup, method=method, X=fit.X, Y=fit.Y, X_closed_form=X0, Y_closed_form=Y0,
        covariance=np.linalg.inv(fit.H), sigma_rot=s_rot, sigma_trans=s_tr,
        residuals=refine.residuals(A, B, fit.X, fit.Y), used=used, bad_samples=tuple(bad),
        loo_rot_deg=loo_rot, loo_trans_mm=loo_tr, iterations=fit.iterations)
