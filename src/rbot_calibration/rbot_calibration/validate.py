"""Check a calibration on stations it was not solved from (issue 23; easy_handeye #53, #117).

For each new station (robot pose ``A_i``, sensor reading) the calibration predicts the reading; its error is the
residual of :func:`rbot_calibration.refine.residuals` in the frame the calibration was solved in (the measured
object's), reported in degrees and millimetres. The covariance predicts how large that error should be:

    ``P_i = J_i C J_iᵀ + N``

with ``C`` the calibration's (12, 12) covariance, ``J_i`` the residual's Jacobian at station i and ``N`` the (6, 6)
noise of one reading (both saved with the result). A station is out when ``r_iᵀ P_i⁻¹ r_i`` is beyond the bound a
good one exceeds with probability ``FALSE_REJECTION / n`` (:func:`rbot_calibration.calibrate._bound`); the
calibration holds when no station is out and their sum is within its :data:`TOTAL_LEVEL` point (a drift of
every station by a little is caught by the sum): ``Σ d² / 6n ~ F(6n, 6(m - 2))``, the noise having been
estimated from the ``m`` samples the calibration used (chi-square(6n)'s point, which takes it as known,
failed a quarter of good cells). When the new stations carry their readings' covariances and the calibration
was weighted by reported ones, ``N`` is each station's own (:func:`rbot_calibration.calibrate._reading_noise`)
times the calibration's ``noise_scale``, whose ``6m - 12`` degrees of freedom replace ``m - 2`` in the
station's bound (the sum's are ``6(m - 2)`` either way).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rbot_geometry import se3

from . import refine
from .calibrate import FALSE_REJECTION, FRAME, CalibrationError, _reading_noise

__all__ = ["Validation", "validate", "calibration_of", "TOTAL_LEVEL"]

#: The sum's bound: a good cell exceeds it with probability 1 - TOTAL_LEVEL if the noise model were exact; on the
#: simulated cells (anisotropic depth noise the 20-sample model takes as isotropic) 0-2 good cells of 20 do.
TOTAL_LEVEL = 0.999


@dataclasses.dataclass(frozen=True)
class Validation:
    """Per new station: ``rot_deg``, ``trans_mm`` (its prediction error), ``expected_rot_deg``,
    ``expected_trans_mm`` (the covariance's RMS prediction of them), ``sigmas`` (``sqrt(r P⁻¹ r)``); ``out``: the
    stations beyond ``bound_sigmas``; ``holds``: no station out and the sum within its bound."""

    rot_deg: np.ndarray
    trans_mm: np.ndarray
    expected_rot_deg: np.ndarray
    expected_trans_mm: np.ndarray
    sigmas: np.ndarray
    bound_sigmas: float
    out: tuple[int, ...]
    total: float
    total_bound: float
    holds: bool

    def report(self) -> str:
        lines = [f"{'station':>7s} {'error °':>9s} {'expected °':>10s} {'error mm':>9s} {'expected mm':>11s} "
                 f"{'σ':>6s}"]
        for k in range(len(self.sigmas)):
            mark = "  out" if k in self.out else ""
            lines.append(f"{k:7d} {self.rot_deg[k]:9.4f} {self.expected_rot_deg[k]:10.4f} {self.trans_mm[k]:9.3f} "
                         f"{self.expected_trans_mm[k]:11.3f} {self.sigmas[k]:6.2f}{mark}")
        verdict = "the calibration holds" if self.holds else (
            f"the calibration does not hold: stations {list(self.out)} beyond {self.bound_sigmas:.1f} σ"
            if self.out else f"the calibration does not hold: the stations' sum {self.total:.1f} is beyond "
                             f"{self.total_bound:.1f}")
        lines.append(f"{len(self.sigmas)} stations; {verdict}")
        return "\n".join(lines)


def calibration_of(res) -> dict:
    """A :class:`~rbot_calibration.calibrate.CalibrationResult` as :func:`validate` takes it (what
    :func:`rbot_calibration.io.load_result` gives for a saved one)."""
    return {"setup": res.setup, **res.as_dict(), "covariance": res.covariance,
            "noise_covariance": res.noise_covariance, "samples_used": int(res.used.sum()),
            "weighting": res.weighting, "noise_scale": res.noise_scale}


def validate(calibration: dict, T_base_flange: np.ndarray, T_sensor_target: np.ndarray,
             covariance=None) -> Validation:
    """``calibration``: :func:`rbot_calibration.io.load_result`'s dict (it must carry ``noise_covariance`` and
    ``samples_used``); T_base_flange, T_sensor_target: (N, 4, 4) the new stations; ``covariance``: (N, 6, 6)
    their readings' reported covariances (as :func:`rbot_calibration.calibrate` takes them), used when the
    calibration was weighted by reported ones."""
    from scipy.stats import f

    setup = calibration["setup"]
    names = ("T_flange_marker", "T_base_tracker") if setup == "eye_to_hand" else ("T_flange_camera", "T_base_target")
    if "noise_covariance" not in calibration:
        raise CalibrationError("the calibration file has no noise_covariance (saved before rbot_calibration "
                               "could validate): solve it again and save it")
    A = se3.check_rigid(np.asarray(T_base_flange, dtype=float).reshape(-1, 4, 4), atol=1e-5, name="T_base_flange")
    B = se3.check_rigid(np.asarray(T_sensor_target, dtype=float).reshape(-1, 4, 4), atol=1e-5,
                        name="T_sensor_target")
    if len(A) != len(B) or len(A) == 0:
        raise CalibrationError(f"expected the same number (1 or more) of robot poses and readings, got {len(A)} "
                               f"and {len(B)}")
    m = int(calibration["samples_used"])
    noise, dof = calibration["noise_covariance"], max(m - 2, 1)
    if covariance is not None and calibration.get("weighting") == "reported":
        noise, dof = calibration.get("noise_scale", 1.0) * _reading_noise(B, covariance), max(6 * m - 12, 1)
    if setup == "eye_in_hand":
        B = se3.inverse(B)
    X, Y, frame = calibration[names[0]], calibration[names[1]], FRAME[setup]
    r = refine.residuals(A, B, X, Y, frame)
    J = refine._jacobian(A, B, X, Y, np.eye(6), frame).reshape(len(A), 6, 12)
    P = J @ calibration["covariance"] @ J.transpose(0, 2, 1) + noise
    d2 = np.einsum("ni,nij,nj->n", r, np.linalg.inv(P), r)
    bound = float(6.0 * f.ppf(1.0 - FALSE_REJECTION / len(A), 6, dof))
    total_bound = float(6 * len(A) * f.ppf(TOTAL_LEVEL, 6 * len(A), 6 * max(m - 2, 1)))
    out = tuple(int(k) for k in np.flatnonzero(d2 > bound))
    diag = np.diagonal(P, axis1=1, axis2=2)
    return Validation(
        rot_deg=np.degrees(np.linalg.norm(r[:, :3], axis=1)), trans_mm=1e3 * np.linalg.norm(r[:, 3:], axis=1),
        expected_rot_deg=np.degrees(np.sqrt(diag[:, :3].sum(axis=1))),
        expected_trans_mm=1e3 * np.sqrt(diag[:, 3:].sum(axis=1)), sigmas=np.sqrt(d2), bound_sigmas=math.sqrt(bound),
        out=out, total=float(d2.sum()), total_bound=total_bound, holds=bool(not out and d2.sum() <= total_bound))
