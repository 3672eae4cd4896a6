"""Hand-eye calibration from robot and sensor poses: one call, one frozen result.

Two set-ups, one equation ``A_i X = Y B_i`` (see :mod:`rbot_calibration.closed_form`):

- ``eye_to_hand``, a tracker in the world sees a marker on the flange: the reading is ``T_tracker_marker``,
  ``X = T_flange_marker``, ``Y = T_base_tracker``;
- ``eye_in_hand``, a camera on the flange sees a fixed target: the reading is ``T_camera_target``,
  ``X = T_flange_camera``, ``Y = T_base_target``.

For ``eye_in_hand`` the reading is inverted (``B_i = T_target_camera``) so that the same equation holds:
``T_base_flange · T_flange_camera = T_base_target · T_target_camera``.

The closed form (any method of :data:`METHODS`) starts a Gauss–Newton refinement over every sample
(:mod:`rbot_calibration.refine`). Its residuals are written in the frame of the object the sensor measured (the
marker, the target: :data:`FRAME`), where a sensor's pose error is about the same at every station, and weighted
by a (6, 6) covariance estimated from them (:func:`_noise`: the error is anisotropic and couples rotation with
translation). Issue 23 found the refinement behind the best closed form on eye-in-hand sets: their residuals
were in the camera frame, weighted by one scale for rotation and one for translation. A sample whose Mahalanobis
distance under the robust covariance of the others is beyond :func:`_bound` (Bonferroni over the N samples, so
that a clean set loses one with probability :data:`FALSE_REJECTION`) is set aside, one at a time, each after a
refinement, and the result says which and why.  Set-ups that cannot determine the answer (too few samples, no
rotation, all rotation axes parallel, or a singular Hessian) are refused with :class:`CalibrationError`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rbot_geometry import se3, so3
from rbot_geometry.errors import NotRigidError

from . import closed_form, refine

__all__ = ["calibrate", "CalibrationResult", "BadSample", "CalibrationError", "METHODS", "SETUPS"]

METHODS = tuple(closed_form.HAND_EYE_METHODS) + tuple(closed_form.ROBOT_WORLD_METHODS)
SETUPS = ("eye_to_hand", "eye_in_hand")
_NAMES = {"eye_to_hand": ("T_flange_marker", "T_base_tracker"), "eye_in_hand": ("T_flange_camera", "T_base_target")}
#: The frame a sample's residual is written in: the measured object's (marker, target), where its error is about
#: the same at every station (:func:`rbot_calibration.refine.residuals`).
FRAME = {"eye_to_hand": "child", "eye_in_hand": "parent"}
#: Chance that a set of good samples loses one to the outlier test (the per-sample bound is Bonferroni's).
FALSE_REJECTION = 0.01
#: a motion rotating less than this carries no rotation-axis information.
MIN_MOTION_DEG = 2.0
#: two rotation axes closer than this (degrees) count as parallel.
PARALLEL_DEG = 5.0
#: the residuals' covariance is trimmed at this chi-square(6) quantile while it is estimated robustly.
_TRIM = 0.975
_FLOOR = 1e-24  # rad², m²: keeps the estimated covariance positive definite on noise-free samples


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
    (rad, m).  ``noise_covariance``: (6, 6) of one sample's residual (what the fit was weighted with);
    ``sigma_rot`` / ``sigma_trans``: its RMS per axis, rad and m.  ``residuals``: (N, 6) ``[ω; v]`` of every
    input sample under the final estimate, in the frame :data:`FRAME` names.  ``used``: (N,) bool.
    ``loo_rot_deg`` / ``loo_trans_mm``: RMS change of the estimate when one used sample is left out.
    ``weighting``: ``"reported"`` (each sample weighted by its reading's own covariance, scaled by
    ``noise_scale``, fitted to the residuals) or ``"estimated"`` (one covariance estimated from the residuals;
    ``noise_scale`` 1).  With reported weights ``noise_covariance`` is their mean over the used samples, scaled.
    """

    setup: str
    method: str
    X: np.ndarray
    Y: np.ndarray
    X_closed_form: np.ndarray
    Y_closed_form: np.ndarray
    covariance: np.ndarray
    noise_covariance: np.ndarray
    sigma_rot: float
    sigma_trans: float
    residuals: np.ndarray
    used: np.ndarray
    bad_samples: tuple[BadSample, ...]
    loo_rot_deg: float
    loo_trans_mm: float
    iterations: int
    weighting: str = "estimated"
    noise_scale: float = 1.0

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


def _noise(r: np.ndarray, shrink: float | None = None) -> np.ndarray:
    """(6, 6) covariance of one sample's residual ``[ω; v]`` from the residuals of a fit, in the form a rigid
    pose error takes: a rotation error ``ω`` about a centre ``c`` (where the sensor measured: the fiducials', the
    target's middle) and a translation error ``u`` there, independent. Then ``v = u + c × ω`` and

        ``Σ = [[D_ω, D_ω [c]ᵀ], [[c] D_ω, D_u + [c] D_ω [c]ᵀ]]``.

    Twelve numbers (``c`` by least squares of ``v ≈ c × ω``, ``D_ω`` full: a marker's fiducials need not lie along
    its axes; ``D_u`` diagonal) rather than a full matrix's 21: from 20 samples a full estimate is so uneven that
    the weighted fit chases its small directions and its covariance is overconfident. For the same reason each
    block is shrunk toward its mean variance by ``shrink`` (default ``min(1, 20 / N)``, 1: one scale for rotation
    and one for translation; the lever ``c`` is what matters most, and is kept). Variances are scaled by
    N / (N - 2) (the fit took 12 of the 6N numbers) and
    floored to stay positive definite."""
    w, v = r[:, :3], r[:, 3:]
    c = np.linalg.lstsq(-so3.hat(w).reshape(-1, 3), v.reshape(-1), rcond=None)[0]  # c × ω = -[ω] c
    u = v - np.cross(c, w)
    scale = 1.0 / max(len(r) - 2, 1)
    lam = min(1.0, 20.0 / len(r)) if shrink is None else shrink
    D_w, D_u = w.T @ w * scale, np.diag((u**2).sum(axis=0) * scale)
    D_w, D_u = ((1.0 - lam) * D + lam * np.trace(D) / 3.0 * np.eye(3) + _FLOOR * np.eye(3) for D in (D_w, D_u))
    C = so3.hat(c)
    return np.block([[D_w, D_w @ C.T], [C @ D_w, D_u + C @ D_w @ C.T]])


def _d2(r: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """(N,) squared Mahalanobis distance of each residual under ``noise``."""
    return np.einsum("ni,ij,nj->n", r, np.linalg.inv(noise), r)


def _robust_noise(r: np.ndarray) -> np.ndarray:
    """The residuals' covariance, not inflated by the outliers among them: scaled so that the median distance is
    chi-square(6)'s, then re-estimated three times from the residuals within its :data:`_TRIM` quantile, each time
    divided by a Gaussian's second-moment loss to that cut, F₈(q) / F₆(q)."""
    from scipy.stats import chi2  # here, not at the top: the package's slowest import, which only the bounds need

    S = _noise(r, 0.0)  # the test needs the anisotropy; no fit is weighted with it
    S = S * max(np.median(_d2(r, S)) / chi2.ppf(0.5, 6), 1e-12)
    q = chi2.ppf(_TRIM, 6)
    loss = chi2.cdf(q, 8) / chi2.cdf(q, 6)
    for _ in range(3):
        keep = _d2(r, S) <= q
        if keep.sum() < 8:
            break
        S = _noise(r[keep], 0.0) / loss
    return S


def _sigmas(noise: np.ndarray) -> tuple[float, float]:
    """RMS per axis (rad, m) of the rotation and translation parts of a residual covariance."""
    return math.sqrt(np.trace(noise[:3, :3]) / 3.0), math.sqrt(np.trace(noise[3:, 3:]) / 3.0)


def _closed_form(A, B, method: str) -> tuple[np.ndarray, np.ndarray]:
    if method in closed_form.HAND_EYE_METHODS:
        X = closed_form.HAND_EYE_METHODS[method](A, B)
        return X, closed_form.y_from_x(A, B, X)
    if method in closed_form.ROBOT_WORLD_METHODS:
        return closed_form.ROBOT_WORLD_METHODS[method](A, B)
    raise CalibrationError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


def _bound(n_samples: int, n_others: int) -> float:
    """The squared distance a good sample exceeds with probability ``FALSE_REJECTION / n_samples`` when the
    covariance it is judged by was estimated from ``n_others`` other residuals: its variances have
    ``ν = n_others - 2`` degrees of freedom each, so ``d² / 6 ~ F(6, ν)`` (chi-square(6) / 6 as ν grows).
    Chi-square(6)'s bound, which takes the covariance as known, failed 1-6 % of the good stations of 20-sample sets
    instead of the 0.05 % it promised."""
    from scipy.stats import f  # here, not at the top: the package's slowest import, which only the bounds need

    return float(6.0 * f.ppf(1.0 - FALSE_REJECTION / n_samples, 6, max(n_others - 2, 1)))


def _reject(A, B, X, Y, used: np.ndarray, max_rejected: int, min_samples: int, frame: str) -> list[BadSample]:
    """Set aside, one at a time, the worst sample if it is beyond :func:`_bound` under the robust covariance of the
    others, each test made on a fit refined with the robust covariance (a closed form's residuals are larger than
    the noise, and would fail good samples)."""
    bad: list[BadSample] = []
    fit = refine.refine(A, B, X, Y, _robust_noise(refine.residuals(A, B, X, Y, frame)), frame=frame,
                        max_iterations=10)
    X, Y = fit.X, fit.Y
    while len(bad) < max_rejected and used.sum() > min_samples:
        r = refine.residuals(A, B, X, Y, frame)
        noise = _robust_noise(r[used])
        d2 = np.where(used, _d2(r, noise), -1.0)
        k = int(np.argmax(d2))
        others = used.copy()
        others[k] = False
        d2[k] = _d2(r[k:k + 1], _robust_noise(r[others]))[0]
        bound = _bound(len(A), int(others.sum()))
        if d2[k] <= bound:
            break
        used[k] = False
        bad.append(BadSample(k, f"sample {k}: residual {math.degrees(np.linalg.norm(r[k, :3])):.3f}° / "
                                f"{1e3 * np.linalg.norm(r[k, 3:]):.2f} mm is {math.sqrt(d2[k]):.1f}σ from the fit "
                                f"(bound {math.sqrt(bound):.1f}σ)"))
        fit = refine.refine(A[used], B[used], X, Y, noise, frame=frame, max_iterations=5)
        X, Y = fit.X, fit.Y
    return bad


def _reading_noise(readings: np.ndarray, covariance) -> np.ndarray:
    """(N, 6, 6) each sample's residual covariance from its reading's reported one. In both set-ups the residual
    (in :data:`FRAME`'s frame) is the reading's error on the right, in the measured object's frame, so
    ``Σ_i = Ad(T_i⁻¹) C_i Ad(T_i⁻¹)ᵀ`` with ``T_i`` the reading ``T_sensor_target`` and ``C_i`` its covariance on
    the left (sensor frame, as CONVENTIONS.md and :mod:`rbot_calibration.reading_noise` write it). The robot's
    own noise (tens of µrad and µm) is not in it: the fitted ``noise_scale`` takes it up."""
    C = np.asarray(covariance, dtype=float)
    if C.shape != (len(readings), 6, 6) or not np.isfinite(C).all():
        raise CalibrationError(f"covariance must be finite, one (6, 6) per sample: ({len(readings)}, 6, 6), "
                               f"got {C.shape}")
    C = 0.5 * (C + C.transpose(0, 2, 1))
    low = np.flatnonzero(np.linalg.eigvalsh(C)[:, 0] <= 0.0)
    if len(low):
        raise CalibrationError(f"the covariance of sample {int(low[0])} is not positive definite")
    Ad = se3.adjoint(se3.inverse(readings))
    return Ad @ C @ Ad.transpose(0, 2, 1)


def _studentized(A, B, X, Y, noise: np.ndarray, used: np.ndarray, frame: str) -> np.ndarray:
    """(N,) ``d²`` of each residual under what it should be given the fit over ``used``: ``Σ_i - J_i H⁻¹ J_iᵀ``
    for a used sample (the fit leaned toward it), ``Σ_i + J_i H⁻¹ J_iᵀ`` for one set aside. To first order the
    first is the distance of its residual from the fit *without* it (chi-square(6) for a good sample), one fit
    for every sample instead of N."""
    J = refine._jacobian(A, B, X, Y, np.ones(6), frame).reshape(len(A), 6, 12)
    r = refine.residuals(A, B, X, Y, frame)
    H = np.einsum("nki,nkl,nlj->ij", J[used], np.linalg.inv(noise[used]), J[used])
    lever = J @ np.linalg.inv(H) @ J.transpose(0, 2, 1)
    V = noise + np.where(used, -1.0, 1.0)[:, None, None] * lever
    return np.einsum("ni,nij,nj->n", r, np.linalg.pinv(V, hermitian=True), r)


def _robust_scale(d2: np.ndarray) -> float:
    """How much the reported covariances understate the residuals (1 when they are right), not inflated by the
    outliers among ``d2``: the median over chi-square(6)'s, then three times the mean within its :data:`_TRIM`
    quantile over a Gaussian's mean there, 6 F₈(q) / F₆(q)."""
    from scipy.stats import chi2

    k = max(float(np.median(d2)) / chi2.ppf(0.5, 6), 1e-12)
    q = chi2.ppf(_TRIM, 6)
    loss = 6.0 * chi2.cdf(q, 8) / chi2.cdf(q, 6)
    for _ in range(3):
        keep = d2 <= q * k
        if keep.sum() < 3:
            break
        k = float(d2[keep].mean()) / loss
    return k


def _solve_reported(A, B, X, Y, noise, used, max_rejected: int, min_samples: int, frame: str):
    """Refine with each sample's reported covariance; set aside, one at a time, the worst sample while its
    studentized ``d²`` is beyond the bound a good one exceeds with probability ``FALSE_REJECTION / N``: with the
    scale fitted to the others' ``6 n - 12`` numbers, ``d² / (6 k) ~ F(6, 6 n - 12)``. The scale is at least 1: a
    reading's covariance leaves out the robot's noise, which only adds to it, so a smaller fit is the scale's own
    noise (taken at face value, it set aside 4 of 1800 good stations of 100 spoiled sets, twice the promise).
    Returns the fit, the samples set aside and the scale."""
    from scipy.stats import f

    bad: list[BadSample] = []
    while True:
        fit = refine.refine(A[used], B[used], X, Y, noise[used], frame=frame, max_iterations=10)
        X, Y = fit.X, fit.Y
        d2 = _studentized(A, B, X, Y, noise, used, frame)
        if len(bad) >= max_rejected or used.sum() <= min_samples:
            break
        k = int(np.argmax(np.where(used, d2, -1.0)))
        others = used.copy()
        others[k] = False
        scale = max(_robust_scale(d2[others]), 1.0)
        bound = 6.0 * scale * f.ppf(1.0 - FALSE_REJECTION / len(A), 6, 6 * int(others.sum()) - 12)
        if d2[k] <= bound:
            break
        used[k] = False
        r = refine.residuals(A[k:k + 1], B[k:k + 1], X, Y, frame)[0]
        bad.append(BadSample(k, f"sample {k}: residual {math.degrees(np.linalg.norm(r[:3])):.3f}° / "
                                f"{1e3 * np.linalg.norm(r[3:]):.2f} mm is {math.sqrt(d2[k] / scale):.1f}σ from the "
                                f"fit of the others (bound {math.sqrt(bound / scale):.1f}σ)"))
    return fit, bad, max(float(d2[used].mean()) / 6.0, 1.0)


def _solve_estimated(A, B, X0, Y0, used, reject: bool, min_samples: int, frame: str):
    """Refine with one covariance estimated from the residuals (samples without a reported covariance)."""
    bad = _reject(A, B, X0, Y0, used, len(A) // 5, min_samples, frame) if reject else []
    if bad:
        _check_motions(A[used])
    # One scale per part first, then the structured weights from that fit's residuals, once: weights re-estimated
    # from their own fit's residuals over and over chase the directions they happened to make small.
    fit = refine.refine(A[used], B[used], X0, Y0, _noise(refine.residuals(A[used], B[used], X0, Y0, frame), 1.0),
                        frame=frame)
    noise = _noise(fit.residuals)
    return refine.refine(A[used], B[used], fit.X, fit.Y, noise, frame=frame, max_iterations=10), bad, noise


def _leave_one_out(A, B, fit: refine.Refined, noise: np.ndarray, frame: str) -> tuple[float, float]:
    """RMS change of the estimate when one sample is left out; noise: (6, 6) or (N, 6, 6) per sample."""
    if len(A) <= 3:
        return math.nan, math.nan
    rot, tr = [], []
    for k in range(len(A)):
        keep = np.arange(len(A)) != k
        f = refine.refine(A[keep], B[keep], fit.X, fit.Y, noise[keep] if noise.ndim == 3 else noise, frame=frame,
                          max_iterations=3)
        d = np.concatenate([se3.log(se3.inverse(fit.X) @ f.X), se3.log(se3.inverse(fit.Y) @ f.Y)])
        rot.append(np.linalg.norm(d[[0, 1, 2, 6, 7, 8]]))
        tr.append(np.linalg.norm(d[[3, 4, 5, 9, 10, 11]]))
    return math.degrees(math.sqrt(np.mean(np.square(rot)))), 1e3 * math.sqrt(np.mean(np.square(tr)))


def calibrate(T_base_flange, T_sensor_target, *, setup: str = "eye_to_hand", method: str = "park",
              covariance=None, reject_outliers: bool = True, leave_one_out: bool = True,
              min_samples: int = 3) -> CalibrationResult:
    """Solve the calibration from N samples.

    T_base_flange: (N, 4, 4) the robot's flange poses (from FK or /tf).  T_sensor_target: (N, 4, 4) the sensor's
    readings at the same instants (``T_tracker_marker`` or ``T_camera_target``).  ``setup``: one of
    :data:`SETUPS`; ``method``: the closed form that starts the refinement, one of :data:`METHODS`.
    ``covariance``: (N, 6, 6) each reading's covariance as its registration reports it (left perturbation, sensor
    frame, ``[ω; v]``: :func:`rbot_calibration.reading_noise.rigid_fit_covariance`); the refinement is then
    weighted by it (the maximum-likelihood weights), up to one fitted scale. Without it, one covariance is
    estimated from the residuals.
    ``reject_outliers``: set aside samples beyond the bound (at most a fifth of them);
    ``leave_one_out``: compute the leave-one-out consistency figures (N more refinements).
    """
    if setup not in SETUPS:
        raise CalibrationError(f"setup must be one of {', '.join(SETUPS)}, got {setup!r}")
    A, B = _check_samples(T_base_flange, T_sensor_target, min_samples)
    reported = None if covariance is None else _reading_noise(B, covariance)
    if setup == "eye_in_hand":
        B = se3.inverse(B)
    _check_motions(A)
    X0, Y0 = _closed_form(A, B, method)
    used = np.ones(len(A), dtype=bool)
    frame = FRAME[setup]
    if reported is None:
        fit, bad, noise = _solve_estimated(A, B, X0, Y0, used, reject_outliers, min_samples, frame)
        scale, weights = 1.0, noise
    else:
        max_rejected = len(A) // 5 if reject_outliers else 0
        fit, bad, scale = _solve_reported(A, B, X0, Y0, reported, used, max_rejected, min_samples, frame)
        if bad:
            _check_motions(A[used])
        noise, weights = scale * reported[used].mean(axis=0), reported[used]
    s_rot, s_tr = _sigmas(noise)
    lost = refine.unobservable_directions(fit.H)
    if lost:
        raise CalibrationError("the samples do not determine " + "; ".join(lost) +
                               " (the Hessian is singular there): add samples that move along those directions")
    loo_rot, loo_tr = (_leave_one_out(A[used], B[used], fit, weights, frame) if leave_one_out
                       else (math.nan, math.nan))
    return CalibrationResult(
        setup=setup, method=method, X=fit.X, Y=fit.Y, X_closed_form=X0, Y_closed_form=Y0,
        covariance=scale * np.linalg.inv(fit.H), noise_covariance=noise, sigma_rot=s_rot, sigma_trans=s_tr,
        residuals=refine.residuals(A, B, fit.X, fit.Y, frame), used=used, bad_samples=tuple(bad),
        loo_rot_deg=loo_rot, loo_trans_mm=loo_tr, iterations=fit.iterations,
        weighting="estimated" if reported is None else "reported", noise_scale=scale)
