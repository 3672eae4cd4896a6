"""The covariance of a sensor's pose reading from the points it was registered from.

A tracker's ``T_tracker_marker`` is the rigid fit of a marker's fiducials to where the tracker saw them; a
camera's ``T_camera_target`` is the fit of a target's points to where the camera saw them. When the sensor's
point noise is known (a tracker's fiducial localisation error; a depth camera's lateral and depth noise), the
reading's covariance follows from the geometry, to first order, and is what a calibration should weight each
station by (the maximum-likelihood weights): it differs from station to station when the noise is anisotropic
in the sensor's frame (a camera's depth), and it needs nothing estimated from the calibration's own residuals.

The fit ``T_sensor_object`` minimises ``Σ_j |s_j - T p_j|²`` over the object's points ``p_j`` (object frame) and
the seen points ``s_j = T p_j + n_j`` (sensor frame, ``n_j ~ N(0, S_j)``). Perturbing on the right,
``T exp(η) p_j ≈ T p_j + R (ω × p_j + v)``, so ``η̂ = H⁻¹ Σ_j J_jᵀ Rᵀ n_j`` with ``J_j = [-[p_j]×, I]`` and
``H = Σ_j J_jᵀ J_j``, and ``Cov(η̂) = H⁻¹ (Σ_j J_jᵀ Rᵀ S_j R J_j) H⁻¹`` (the sandwich: the fit is unweighted).
Returned on the left, as CONVENTIONS.md writes a transform's covariance (``T ← exp(δ) T``, ``δ = Ad(T) η``).
"""
from __future__ import annotations

import numpy as np

from rbot_geometry import se3, so3

__all__ = ["rigid_fit_covariance"]


def rigid_fit_covariance(points: np.ndarray, T_sensor_object: np.ndarray, point_covariance) -> np.ndarray:
    """(6, 6) covariance ``[ω; v]`` (rad², m²) of a least-squares rigid fit's ``T_sensor_object``, left
    perturbation (sensor frame), to first order.

    points: (n, 3) the object's points (object frame), n >= 3, not collinear.  T_sensor_object: (4, 4) the fit.
    point_covariance: each seen point's noise in the sensor frame: a scalar variance (isotropic, m²), (3,)
    per-axis variances, (3, 3), or (n, 3, 3) one per point.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"points must be (n, 3) with n >= 3, got {p.shape}")
    S = np.asarray(point_covariance, dtype=float)
    if S.ndim == 0:
        S = S * np.eye(3)
    elif S.shape == (3,):
        S = np.diag(S)
    if S.shape not in ((3, 3), (len(p), 3, 3)):
        raise ValueError(f"point_covariance must be a scalar, (3,), (3, 3) or ({len(p)}, 3, 3), got {S.shape}")
    R = T_sensor_object[:3, :3]
    J = np.concatenate([-so3.hat(p), np.broadcast_to(np.eye(3), (len(p), 3, 3))], axis=2)  # (n, 3, 6)
    H = np.einsum("nki,nkj->ij", J, J)
    if np.linalg.cond(H) > 1e12:
        raise ValueError("the object's points are collinear: the rotation about their line is not determined")
    S_object = R.T @ S @ R  # each point's noise in the object frame
    M = np.einsum("nki,nkl,nlj->ij", J, np.broadcast_to(S_object, (len(p), 3, 3)), J)
    H_inv = np.linalg.inv(H)
    right = H_inv @ M @ H_inv
    Ad = se3.adjoint(T_sensor_object)
    return Ad @ right @ Ad.T
