"""SO(3): rotations as (3, 3) matrices and their Lie algebra so(3) (RBOT101 §5.2-5.3, 5.5.1).

Verbs (manif style): ``hat``, ``vee``, ``exp``, ``log``.  Batched: every function takes leading batch axes,
``(..., 3)`` vectors and ``(..., 3, 3)`` matrices.  Rotations are active and act on column vectors; composition
is the matrix product ``R_a_b @ R_b_c == R_a_c`` (RBOT101 eq. 5.4.22).

The exponential coordinates of a rotation are the rotation vector ``ω θ`` (unit axis ``ω`` times angle ``θ``).
"""
from __future__ import annotations

import numpy as np

from ._checks import as_array

__all__ = ["hat", "vee", "exp", "log"]

# Below this angle the Taylor series replace sin(θ)/θ and (1-cos θ)/θ² (their error is then < 1e-17).
_SMALL = 1e-4
# Above π - this, log() reads the axis from the symmetric part of R (the antisymmetric part is ~2 sin θ -> 0).
_NEAR_PI = 1e-2


def hat(omega) -> np.ndarray:
    """Skew-symmetric matrix of ``omega`` (RBOT101 eq. 5.3.5): ``hat(a) @ b == cross(a, b)``.

    omega: (..., 3) float64 -> (..., 3, 3) float64.
    """
    w = as_array(omega, (3,), "omega")
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W) -> np.ndarray:
    """Inverse of :func:`hat`: the vector of the skew-symmetric part of ``W``.

    W: (..., 3, 3) float64 -> (..., 3) float64.  For a non-skew ``W`` it returns vee((W - Wᵀ) / 2).
    """
    m = as_array(W, (3, 3), "W")
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], axis=-1
    )


def rodrigues_coefficients(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(sin θ / θ, (1 - cos θ) / θ², (θ - sin θ) / θ³)`` for ``θ = |w|``, w (..., 3) -> three (...,) arrays.

    The coefficients of Rodrigues' formula (:func:`exp`) and of the SE(3) exponential's ``V`` matrix
    (:func:`rbot_geometry.se3.exp`), with Taylor series below ``_SMALL`` so that θ -> 0 needs no division.
    """
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / (safe * safe * safe))
    return a, b, c


def exp(omega_theta) -> np.ndarray:
    """Rotation matrix of the rotation vector ``ω θ`` by Rodrigues' formula (RBOT101 eq. 5.2.6).

    ``R = I + sin θ [ω] + (1 - cos θ) [ω]²`` with ``θ = |ω θ|`` and unit ``ω``; written as
    ``I + (sin θ / θ) K + ((1 - cos θ) / θ²) K²`` with ``K = hat(ω θ)`` so that θ -> 0 needs no division
    (Taylor series below 1e-4 rad).  RBOT101's expanded matrix, eq. 5.5.3, misprints its (1,1) entry
    (see docs/ERRATA.md).

    omega_theta: (..., 3) float64 -> (..., 3, 3) float64.
    """
    w = as_array(omega_theta, (3,), "omega_theta")
    a, b, _ = rodrigues_coefficients(w)
    K = hat(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R) -> np.ndarray:
    """Rotation vector ``ω θ`` of a rotation matrix, ``θ ∈ [0, π]`` (RBOT101 eqs. 5.5.5-5.5.6, made robust).

    RBOT101's ``θ = arccos((tr R - 1) / 2)`` and ``ω = vee(R - Rᵀ) / (2 sin θ)`` lose all precision as θ -> 0
    and θ -> π.  Here θ = atan2(|vee(R - Rᵀ)| / 2, (tr R - 1) / 2), which is accurate over the whole range;
    near 0 the axis scale uses θ / sin θ's Taylor series; near π the axis is read from the symmetric part
    ``(R + Rᵀ)/2 = cos θ I + (1 - cos θ) ω ωᵀ`` (its largest diagonal entry) with the sign taken from the
    antisymmetric part.  At θ = π exactly, ``ω`` and ``-ω`` are the same rotation; we return the one whose
    largest-magnitude component is positive.

    R: (..., 3, 3) float64, a rotation (not re-orthonormalised) -> (..., 3) float64.
    """
    m = as_array(R, (3, 3), "R")
    s_vec = vee(m)  # = sin θ · ω
    s = np.linalg.norm(s_vec, axis=-1)
    c = 0.5 * (np.trace(m, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(s, np.clip(c, -1.0, 1.0))
    small = theta < _SMALL
    safe_s = np.where(small, 1.0, s)
    scale = np.where(small, 1.0 + theta * theta / 6.0, theta / np.where(s > 0, safe_s, 1.0))
    out = scale[..., None] * s_vec
    near_pi = theta > np.pi - _NEAR_PI
    if np.any(near_pi):
        mp = m[near_pi]
        th = theta[near_pi]
        sym = 0.5 * (mp + np.swapaxes(mp, -1, -2))
        one_minus_c = 1.0 - np.cos(th)
        B = (sym - np.cos(th)[:, None, None] * np.eye(3)) / one_minus_c[:, None, None]  # = ω ωᵀ
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        col = B[np.arange(len(k)), :, k]
        axis = col / np.sqrt(col[np.arange(len(k)), k])[:, None]
        sv = s_vec[near_pi]
        sign = np.sign(np.einsum("ij,ij->i", axis, sv))
        # At θ = π the antisymmetric part vanishes: choose the sign making the largest component positive.
        big = np.argmax(np.abs(axis), axis=-1)
        sign = np.where(sign == 0, np.sign(axis[np.arange(len(k)), big]), sign)
        out[near_pi] = (sign * th)[:, None] * axis
    return out
