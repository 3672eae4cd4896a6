"""How far a registration is from the truth, and how consistent it is without one.

With truth: the error of an estimate ``T_est`` of ``T_true`` is the left perturbation ``ξ = [ω; v] =
log(T_est · T_true⁻¹)`` (``T_est = exp(ξ^) T_true``), the same convention as ICP's covariance
(CONVENTIONS.md), so ``ξᵀ Σ⁻¹ ξ`` is the squared Mahalanobis distance and, for an honest Gaussian covariance,
follows χ² with 6 degrees of freedom.

Without truth (Open3D's and KISS-ICP's evaluations do the same): the product of the registrations around a
cycle of frames, ``T_0←2 · T_2←1 · T_1←0``, should be the identity, and so should ``T_1←0 · T_0←1``
(forward/backward). Errors are reported as (rotation angle in degrees, translation norm in millimetres).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

from rbot_geometry import se3

__all__ = ["pose_error", "angle_mm", "mahalanobis2", "within_sigma", "coverage", "cycle_error",
           "forward_backward_error", "chi2_bound"]


def pose_error(T_est, T_true) -> np.ndarray:
    """(6,) ``[ω; v] = log(T_est · T_true⁻¹)`` (rad, m): the left perturbation taking the truth to the estimate."""
    return se3.log(np.asarray(T_est, dtype=np.float64) @ se3.inverse(T_true))


def angle_mm(E) -> tuple[float, float]:
    """(rotation angle in degrees, translation norm in mm) of a transform that should be the identity."""
    xi = se3.log(np.asarray(E, dtype=np.float64))
    return math.degrees(float(np.linalg.norm(xi[:3]))), 1000.0 * float(np.linalg.norm(np.asarray(E)[:3, 3]))


def mahalanobis2(xi, covariance) -> float:
    """``ξᵀ Σ⁺ ξ`` for a (6,) error and its (6, 6) covariance (pseudo-inverse: zero-variance directions of a
    degenerate covariance do not count)."""
    xi = np.asarray(xi, dtype=np.float64)
    return float(xi @ np.linalg.pinv(np.asarray(covariance, dtype=np.float64), hermitian=True) @ xi)


def chi2_bound(probability: float, dof: int = 6) -> float:
    """The χ² quantile: an honest covariance keeps ``mahalanobis2`` below it with this probability."""
    return float(chi2.ppf(probability, dof))


def within_sigma(xi, covariance, k: float = 3.0) -> np.ndarray:
    """(6,) bool: ``|ξ_i| ≤ k σ_i`` per component, ``σ_i = √Σ_ii`` (``[ω; v]`` order)."""
    sigma = np.sqrt(np.clip(np.diag(np.asarray(covariance, dtype=np.float64)), 0.0, None))
    return np.abs(np.asarray(xi, dtype=np.float64)) <= k * sigma


def coverage(errors, covariances, probability: float = 0.99) -> float:
    """Fraction of frames whose error lies inside the covariance's ``probability`` ellipsoid (χ², 6 dof)."""
    bound = chi2_bound(probability)
    d2 = [mahalanobis2(x, c) for x, c in zip(errors, covariances)]
    if not d2:
        raise ValueError("coverage needs at least one frame")
    return float(np.mean(np.asarray(d2) <= bound))


def cycle_error(T_1_0, T_2_1, T_0_2) -> tuple[float, float]:
    """(degrees, mm) of ``T_0←2 · T_2←1 · T_1←0``, the identity for perfect registrations (``T_b_a``: frame a's
    points into frame b)."""
    return angle_mm(np.asarray(T_0_2) @ np.asarray(T_2_1) @ np.asarray(T_1_0))


def forward_backward_error(T_1_0, T_0_1) -> tuple[float, float]:
    """(degrees, mm) of ``T_1←0 · T_0←1``: registering a pair both ways should give inverse transforms."""
    return angle_mm(np.asarray(T_1_0) @ np.asarray(T_0_1))
