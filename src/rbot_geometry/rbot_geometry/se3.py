"""SE(3): rigid transforms as homogeneous (4, 4) matrices and twists in se(3) (RBOT101 §5.3, 5.6, 5.7).

Verbs (manif style): ``hat``, ``vee``, ``exp``, ``log``, ``inverse``, ``compose``, ``act``, ``adjoint``, ``ad``.

Names say where a transform maps from and to: ``T_target_source`` maps points expressed in *source* into
*target*, and ``compose(T_a_b, T_b_c) == T_a_b @ T_b_c == T_a_c`` (RBOT101 eq. 5.6.6-5.6.7).

Twists are 6-vectors ``[ω; v]``, angular first (Modern Robotics; RBOT101 eq. 5.3.6).  RBOT101's velocity
equations 5.7.10, 5.7.12-5.7.15 order twists ``(v; ω)`` (see docs/ERRATA.md); the Adjoint below is the same map
written for ``[ω; v]``: ``Ad_T = [[R, 0], [[p] R, R]]`` (as in RBOT101's Fig. 5.2 table).

All functions take leading batch axes: ``(..., 4, 4)`` transforms, ``(..., 6)`` twists.
"""
from __future__ import annotations

import numpy as np

from . import so3
from ._checks import as_array
from .errors import NotRigidError

__all__ = [
    "RIGID_ATOL",
    "act",
    "ad",
    "adjoint",
    "check_rigid",
    "compose",
    "exp",
    "from_rotation_translation",
    "hat",
    "inverse",
    "log",
    "vee",
]

#: Default tolerance of :func:`check_rigid` (on ``max |Rᵀ R - I|`` and on the last row).
RIGID_ATOL = 1e-6
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)

_SMALL = 1e-4


def from_rotation_translation(R, p) -> np.ndarray:
    """Homogeneous transform ``[[R, p], [0, 1]]`` (RBOT101 eq. 5.6.5).  R: (..., 3, 3), p: (..., 3) -> (..., 4, 4)."""
    Rm = as_array(R, (3, 3), "R")
    pv = as_array(p, (3,), "p")
    batch = np.broadcast_shapes(Rm.shape[:-2], pv.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = Rm
    T[..., :3, 3] = pv
    T[..., 3, 3] = 1.0
    return T


def check_rigid(T, *, atol: float = RIGID_ATOL, name: str = "T") -> np.ndarray:
    """``T`` as a float64 copy after checking that it is a rigid transform ``[[R, p], [0, 1]]``, R ∈ SO(3).

    The one rigidity check of the tree.  A matrix passes when it is finite, its last row is ``[0, 0, 0, 1]``
    within ``atol``, ``max |Rᵀ R - I| <= atol`` and ``det R > 0``.  Otherwise :class:`NotRigidError` says what
    is wrong (shape, non-finite, last row, not orthonormal, det/reflection) and, for a batch, the index of the
    first bad matrix (``err.index``).

    T: (4, 4) or (..., 4, 4) -> the same shape, float64 (never a view of the input).
    """
    try:
        M = np.array(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise NotRigidError(name, (), f"expected a (4, 4) array of numbers, got {type(T).__name__}") from None
    if M.ndim < 2 or M.shape[-2:] != (4, 4):
        raise NotRigidError(name, (), f"expected shape (4, 4) or (..., 4, 4), got {M.shape}")
    if np.isfinite(M).all():
        R = M[..., :3, :3]
        G = np.swapaxes(R, -1, -2) @ R
        G -= _EYE3
        np.abs(G, out=G)
        bad = G.max(axis=(-2, -1)) > atol
        bad |= np.abs(M[..., 3, :] - _LAST_ROW).max(axis=-1) > atol
        bad |= np.linalg.det(R) <= 0.0
        if not bad.any():
            return M
    else:
        bad = ~np.isfinite(M).all(axis=(-2, -1))
    i = tuple(int(k) for k in np.argwhere(bad)[0]) if bad.ndim else ()
    raise NotRigidError(name, i, _not_rigid_reason(M[i], atol))


def _not_rigid_reason(M: np.ndarray, atol: float) -> str:
    """What is wrong with one (4, 4) matrix that failed :func:`check_rigid`."""
    if not np.isfinite(M).all():
        return "it has non-finite entries (NaN or inf)"
    if np.abs(M[3] - _LAST_ROW).max() > atol:
        return f"its last row (the bottom row) must be [0, 0, 0, 1], got {M[3].tolist()}"
    R = M[:3, :3]
    err = np.abs(R.T @ R - _EYE3).max()
    if err > atol:
        return f"its rotation block is not orthonormal: max|RᵀR - I| = {err:.3g} > atol {atol:.3g}"
    return f"its rotation block has det {np.linalg.det(R):.6g}; a reflection is not a rigid transform"


def hat(xi) -> np.ndarray:
    """The se(3) matrix ``[[hat(ω), v], [0, 0]]`` of a twist ``[ω; v]`` (RBOT101 eq. 5.3.7).

    xi: (..., 6) -> (..., 4, 4).
    """
    x = as_array(xi, (6,), "xi")
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, :3] = so3.hat(x[..., :3])
    out[..., :3, 3] = x[..., 3:]
    return out


def vee(X) -> np.ndarray:
    """Inverse of :func:`hat`: ``[ω; v]`` of an se(3) matrix.  (..., 4, 4) -> (..., 6)."""
    m = as_array(X, (4, 4), "X")
    return np.concatenate([so3.vee(m[..., :3, :3]), m[..., :3, 3]], axis=-1)


def exp(xi_theta) -> np.ndarray:
    """Transform ``exp(hat(ξ θ))`` of the exponential coordinates ``ξ θ = [ω θ; v θ]`` (RBOT101 eq. 5.3.12).

    For a unit-|ω| screw RBOT101's eq. 5.3.12 is ``[[e^{[ω]θ}, (I - e^{[ω]θ})(ω × v) + ω ωᵀ v θ], [0, 1]]``
    (with the scalar 1 in the corner; see docs/ERRATA.md), and for a pure translation
    (ω = 0) it is ``[[I, v θ], [0, 1]]``.  Both are the same closed form
    ``p = (I + ((1 - cos θ)/θ²) K + ((θ - sin θ)/θ³) K²) (v θ)`` with ``K = hat(ω θ)``, which is what is
    computed here (with Taylor series for θ < 1e-4), for any ξ θ, not only unit ones.

    xi_theta: (..., 6) float64 -> (..., 4, 4) float64.
    """
    x = as_array(xi_theta, (6,), "xi_theta")
    w, v = x[..., :3], x[..., 3:]
    a, b, c = so3.rodrigues_coefficients(w)
    K = so3.hat(w)
    K2 = K @ K
    eye = np.eye(3)
    R = eye + a[..., None, None] * K + b[..., None, None] * K2
    V = eye + b[..., None, None] * K + c[..., None, None] * K2
    return from_rotation_translation(R, np.einsum("...ij,...j->...i", V, v))


def log(T) -> np.ndarray:
    """Exponential coordinates ``ξ θ = [ω θ; v θ]`` of a transform, with ``|ω θ| ∈ [0, π]`` (inverse of :func:`exp`).

    ``ω θ = so3.log(R)`` and ``v θ = V⁻¹ p`` with the closed form
    ``V⁻¹ = I - K/2 + (1/θ²)(1 - (θ/2) cot(θ/2)) K²`` (Taylor series for small θ), ``K = hat(ω θ)``.

    T: (..., 4, 4) float64 -> (..., 6) float64.
    """
    m = as_array(T, (4, 4), "T")
    w = so3.log(m[..., :3, :3])
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    half = 0.5 * safe
    d = np.where(small, 1.0 / 12.0 + theta2 / 720.0, (1.0 - half * np.cos(half) / np.sin(half)) / (safe * safe))
    K = so3.hat(w)
    Vinv = np.eye(3) - 0.5 * K + d[..., None, None] * (K @ K)
    return np.concatenate([w, np.einsum("...ij,...j->...i", Vinv, m[..., :3, 3])], axis=-1)


def inverse(T) -> np.ndarray:
    """``T⁻¹ = [[Rᵀ, -Rᵀ p], [0, 1]]``, so ``inverse(T_a_b) == T_b_a``.

    (RBOT101's eq. 5.6.8 misprints the translation; see docs/ERRATA.md.)
    T: (..., 4, 4) float64 -> (..., 4, 4) float64.
    """
    m = as_array(T, (4, 4), "T")
    Rt = np.swapaxes(m[..., :3, :3], -1, -2)
    return from_rotation_translation(Rt, -np.einsum("...ij,...j->...i", Rt, m[..., :3, 3]))


def compose(T_a_b, T_b_c) -> np.ndarray:
    """``T_a_c = T_a_b @ T_b_c`` (RBOT101 eq. 5.6.7).  (..., 4, 4) x (..., 4, 4) -> (..., 4, 4), broadcasting."""
    return as_array(T_a_b, (4, 4), "T_a_b") @ as_array(T_b_c, (4, 4), "T_b_c")


def act(T_a_b, x_b, w: float = 1.0) -> np.ndarray:
    """Map coordinates in frame b into frame a: points with ``w = 1``, free vectors with ``w = 0``.

    RBOT101 §5.6.1-5.6.5.

    A point moves as ``R x + p`` (homogeneous ``[x; 1]``); a vector, the difference of two points, as ``R x``
    (homogeneous ``[x; 0]``).
    T_a_b: (..., 4, 4); x_b: (..., 3) -> (..., 3).
    """
    m = as_array(T_a_b, (4, 4), "T_a_b")
    x = as_array(x_b, (3,), "x_b")
    if w not in (0, 1, 0.0, 1.0):
        raise ValueError(f"w must be 1 (points) or 0 (vectors), got {w!r}")
    y = np.einsum("...ij,...j->...i", m[..., :3, :3], x)
    return y + m[..., :3, 3] if w else y


def adjoint(T) -> np.ndarray:
    """Adjoint of ``T = (R, p)`` on twists ``[ω; v]``: ``[[R, 0], [[p] R, R]]`` (RBOT101 eq. 5.7.14 reordered).

    ``V_a = adjoint(T_a_b) @ V_b`` changes the frame a twist is expressed in.  RBOT101's eq. 5.7.14,
    ``[[R, [p] R], [0, R]]``, is the same map for twists ordered ``(v; ω)``.  The inverse (RBOT101 eq. 5.7.15)
    is ``adjoint(inverse(T)) = [[Rᵀ, 0], [-Rᵀ [p], Rᵀ]]``.
    T: (..., 4, 4) -> (..., 6, 6).
    """
    m = as_array(T, (4, 4), "T")
    R = m[..., :3, :3]
    out = np.zeros(m.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = so3.hat(m[..., :3, 3]) @ R
    return out


def ad(xi) -> np.ndarray:
    """Small adjoint (Lie bracket) of a twist ``[ω; v]``: ``[[hat(ω), 0], [hat(v), hat(ω)]]`` (RBOT101 Fig. 5.2).

    ``ad(a) @ b == vee(hat(a) @ hat(b) - hat(b) @ hat(a))``.  xi: (..., 6) -> (..., 6, 6).
    """
    x = as_array(xi, (6,), "xi")
    W = so3.hat(x[..., :3])
    out = np.zeros(x.shape[:-1] + (6, 6))
    out[..., :3, :3] = W
    out[..., 3:, 3:] = W
    out[..., 3:, :3] = so3.hat(x[..., 3:])
    return out
