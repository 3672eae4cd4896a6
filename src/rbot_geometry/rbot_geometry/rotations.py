"""Parameterisations of SO(3): quaternions, axis-angle and Euler angles (RBOT101 §5.5, 3.1).

Conventions (CONVENTIONS.md): rotation matrices are active, acting on column vectors.  Quaternions are
``(w, x, y, z)``, Hamilton, unit norm, canonical sign ``w >= 0``.  Axis-angle is ``(axis (3,), angle)`` with
``angle ∈ [0, π]``.

Euler angles name a sequence of three axes, e.g. ``"ZYZ"``, and say whether they are
- **intrinsic** (``intrinsic=True``): about the *current*, moving axes, i.e. post-multiplication,
  ``R = R_1(a) R_2(b) R_3(c)`` (RBOT101 §5.4.5, "current frame"); ZYZ of RBOT101 eq. 5.5.7 is intrinsic;
- **extrinsic** (``intrinsic=False``): about the *fixed* axes, pre-multiplication,
  ``R = R_3(c) R_2(b) R_1(a)``.
So extrinsic ``seq`` with angles ``(a, b, c)`` equals intrinsic ``reversed(seq)`` with ``(c, b, a)``.
This matches scipy's ``Rotation.from_euler("ZYZ")`` (upper case, intrinsic) / ``("zyz")`` (lower case,
extrinsic).  Sequences: RBOT101's ZYZ (Euler), ZYX (yaw-pitch-roll, Fick) and YZX (Helmholtz), and in fact
any of the 12 valid sequences (proper Euler ``i j i`` and Tait-Bryan ``i j k``).

URDF's roll-pitch-yaw (``<origin rpy="r p y">``) is extrinsic XYZ: fixed axes X, then Y, then Z,
``R = Rz(y) Ry(p) Rx(r)`` (:func:`matrix_from_rpy`, :func:`rpy_from_matrix`; scipy's ``"xyz"``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import so3
from ._checks import as_array
from .errors import GeometryError

__all__ = [
    "EulerAngles",
    "axis_angle_from_matrix",
    "euler_from_matrix",
    "matrix_from_axis_angle",
    "matrix_from_euler",
    "matrix_from_quaternion",
    "matrix_from_rpy",
    "quaternion_from_matrix",
    "rpy_from_matrix",
]

_AXES = {"X": 0, "Y": 1, "Z": 2}
# |sin b| (Tait-Bryan: |cos b|) below which a sequence is treated as singular (gimbal lock).
_SINGULAR = 1e-9


def matrix_from_quaternion(q_wxyz) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``, Hamilton convention.

    RBOT101's eq. 3.1.18 misprints two entries (see docs/ERRATA.md); this is the correct matrix, equal to
    scipy's.  The quaternion is normalised first; a zero or non-finite one raises.

    q_wxyz: (..., 4) float64 -> (..., 3, 3) float64.
    """
    q = as_array(q_wxyz, (4,), "q_wxyz")
    n = np.linalg.norm(q, axis=-1)
    if np.any(n < 1e-12):
        raise GeometryError(f"q_wxyz: zero quaternion (norm {n.min():.3g})")
    q = q / n[..., None]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = w * w + x * x - y * y - z * z
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = w * w - x * x + y * y - z * z
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = w * w - x * x - y * y + z * z
    return R


def _shepperd_map() -> tuple[np.ndarray, np.ndarray]:
    """``(A (9, 16), c (16,))`` with ``vec(K) = vec(R) @ A + c`` for the matrix K of :func:`quaternion_from_matrix`."""
    rows = [  # K's entries as (coefficient, R index) sums; K is 4 q qᵀ for a rotation
        [(1, 0), (1, 4), (1, 8)], [(1, 7), (-1, 5)], [(1, 2), (-1, 6)], [(1, 3), (-1, 1)],
        [(1, 7), (-1, 5)], [(1, 0), (-1, 4), (-1, 8)], [(1, 3), (1, 1)], [(1, 2), (1, 6)],
        [(1, 2), (-1, 6)], [(1, 3), (1, 1)], [(-1, 0), (1, 4), (-1, 8)], [(1, 7), (1, 5)],
        [(1, 3), (-1, 1)], [(1, 2), (1, 6)], [(1, 7), (1, 5)], [(-1, 0), (-1, 4), (1, 8)],
    ]
    A = np.zeros((9, 16))
    for col, terms in enumerate(rows):
        for coef, idx in terms:
            A[idx, col] += coef
    c = np.zeros(16)
    c[[0, 5, 10, 15]] = 1.0
    return A, c


_SHEPPERD_A, _SHEPPERD_C = _shepperd_map()
_DIAG16 = np.array([0, 5, 10, 15])


def quaternion_from_matrix(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix, canonical sign ``w >= 0`` (RBOT101 eq. 5.5.12).

    Shepperd's method: for a rotation the symmetric matrix
    ``K = [[1 + tr, r21 - r12, r02 - r20, r10 - r01], [·, 1 + r00 - r11 - r22, r10 + r01, r02 + r20], ...]``
    equals ``4 q qᵀ``.  Its largest diagonal entry (``4 w²``, ``4 x²``, ``4 y²`` or ``4 z²``) picks the row
    ``4 q_k q``, which is normalised, so nothing is divided by a small number.  When ``w == 0`` (a half turn)
    the sign makes the first non-zero of x, y, z positive.

    R: (..., 3, 3) float64 -> (..., 4) float64.
    """
    m = as_array(R, (3, 3), "R")
    K = m.reshape(-1, 9) @ _SHEPPERD_A
    K += _SHEPPERD_C
    k = K[:, _DIAG16].argmax(axis=-1)
    q = K.reshape(-1, 4, 4)[np.arange(K.shape[0]), k]
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    return _canonical(q).reshape(m.shape[:-2] + (4,))


def _canonical(q: np.ndarray) -> np.ndarray:
    """Flip q to -q where needed so that w > 0, or w == 0 and the first non-zero vector component > 0."""
    w = q[..., 0]
    if (np.abs(w) > 1e-15).all():
        return q * np.sign(w)[..., None]
    lead = np.where(np.abs(w) > 1e-15, w, 0.0)
    first = np.take_along_axis(q[..., 1:], np.argmax(np.abs(q[..., 1:]) > 1e-15, axis=-1)[..., None], axis=-1)[..., 0]
    sign = np.where(lead != 0, np.sign(lead), np.where(first < 0, -1.0, 1.0))
    return q * sign[..., None]


def matrix_from_axis_angle(axis, angle) -> np.ndarray:
    """``exp(hat(axis) angle)`` (RBOT101 eq. 5.2.6); ``axis`` is normalised, a zero axis raises.

    axis: (..., 3), angle: (...) -> (..., 3, 3).
    """
    a = as_array(axis, (3,), "axis")
    n = np.linalg.norm(a, axis=-1)
    if np.any(n < 1e-12):
        raise GeometryError(f"axis: zero vector (norm {n.min():.3g})")
    th = np.asarray(angle, dtype=np.float64)
    return so3.exp(a / n[..., None] * th[..., None])


def axis_angle_from_matrix(R) -> tuple[np.ndarray, np.ndarray]:
    """``(axis, angle)`` with unit ``axis`` and ``angle ∈ [0, π]`` (RBOT101 eqs. 5.5.5-5.5.6, robust version).

    RBOT101's eq. 5.5.6 is undefined at θ = 0 and θ = π (see docs/ERRATA.md).  Here (via
    :func:`so3.log`): at θ = 0 any axis is right and we return ``(0, 0, 1)``; at θ = π both ``±axis`` are
    right and we return the one whose largest-magnitude component is positive.

    R: (..., 3, 3) -> (axis (..., 3), angle (...)).
    """
    w = so3.log(R)
    theta = np.linalg.norm(w, axis=-1)
    zero = theta == 0.0
    axis = np.where(zero[..., None], np.array([0.0, 0.0, 1.0]), w / np.where(zero, 1.0, theta)[..., None])
    return axis, theta


def _axis_matrix(i: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def _parse_seq(seq: str) -> tuple[int, int, int]:
    if not isinstance(seq, str) or len(seq) != 3 or any(ch not in _AXES for ch in seq.upper()):
        raise GeometryError(f"seq: expected three of X/Y/Z such as 'ZYZ' or 'ZYX', got {seq!r}")
    i, j, k = (_AXES[ch] for ch in seq.upper())
    if i == j or j == k:
        raise GeometryError(f"seq: consecutive axes must differ, got {seq!r}")
    return i, j, k


def matrix_from_euler(angles, seq: str = "ZYZ", intrinsic: bool = True) -> np.ndarray:
    """Rotation matrix of Euler angles ``(a, b, c)`` about the axes of ``seq`` (RBOT101 eqs. 5.5.7-5.5.8).

    intrinsic=True: ``R = R_seq[0](a) R_seq[1](b) R_seq[2](c)`` (current axes, post-multiplication);
    intrinsic=False: ``R = R_seq[2](c) R_seq[1](b) R_seq[0](a)`` (fixed axes, pre-multiplication).
    (RBOT101's eq. 5.5.8 has typos in its middle line; its final matrix is right: see docs/ERRATA.md.)

    angles: (..., 3) radians -> (..., 3, 3).
    """
    i, j, k = _parse_seq(seq)
    a = as_array(angles, (3,), "angles")
    Ra, Rb, Rc = _axis_matrix(i, a[..., 0]), _axis_matrix(j, a[..., 1]), _axis_matrix(k, a[..., 2])
    return Ra @ Rb @ Rc if intrinsic else Rc @ Rb @ Ra


@dataclass(frozen=True)
class EulerAngles:
    """Both solutions of an Euler-angle extraction.

    primary:   (3,) radians; the middle angle in [0, π] for proper Euler sequences (sin b >= 0, RBOT101 eq.
               5.5.9) and in [-π/2, π/2] for Tait-Bryan sequences; first and third in (-π, π].
    alternate: (3,) radians, the other branch (RBOT101 eq. 5.5.10 for ZYZ: b -> -b; Tait-Bryan: b -> π - b),
               first and third shifted by π.  Equal to ``primary`` when singular.
    singular:  True at gimbal lock (ZYZ: r13 = r23 = 0, i.e. b = 0 or π; Tait-Bryan: b = ±π/2).  Then only
               a + c (b = 0) or a - c (b = π) is determined (RBOT101's "α + β" after homework 14: see
               docs/ERRATA.md); we choose c = 0 and put the whole rotation about that axis into a.  (For an
               extrinsic sequence, solved as the reversed intrinsic one, it is the first angle that is 0.)
    seq, intrinsic: as passed in.
    """

    primary: np.ndarray
    alternate: np.ndarray
    singular: bool
    seq: str
    intrinsic: bool


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angle(s) in (-π, π]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def euler_from_matrix(R, seq: str = "ZYZ", intrinsic: bool = True) -> EulerAngles:
    """Euler angles of a rotation matrix, both branches and the singular case (RBOT101 eqs. 5.5.9-5.5.10, hw 14).

    For intrinsic proper Euler ``i j i`` (ZYZ: i = z, j = y) with ``k`` the third axis and ``ε = ±1`` the
    parity of ``(i, j, k)``:
    ``b = atan2(sqrt(1 - r_ii²), r_ii)``, ``a = atan2(r_ji, -ε r_ki)``, ``c = atan2(r_ij, ε r_ik)``.
    For ZYZ these are ``β = atan2(sqrt(1 - r33²), r33)``, ``α = atan2(r23, r13)``, ``γ = atan2(r32, -r31)``.
    (RBOT101's eqs. 5.5.9a and 5.5.10a swap atan2's arguments: see docs/ERRATA.md.)  For Tait-Bryan ``i j k``:
    ``b = asin(ε r_ik)``, ``a = atan2(-ε r_jk, r_kk)``,
    ``c = atan2(-ε r_ij, r_ii)``.  Extrinsic sequences are solved as the reversed intrinsic one.

    R: (3, 3) float64 (one rotation) -> :class:`EulerAngles`.
    """
    i, j, k = _parse_seq(seq)
    m = as_array(R, (3, 3), "R")
    if m.ndim != 2:
        raise GeometryError(f"R: euler_from_matrix takes one (3, 3) rotation, got shape {m.shape}")
    if not intrinsic:
        rev = euler_from_matrix(m, seq[::-1], intrinsic=True)
        return EulerAngles(rev.primary[::-1].copy(), rev.alternate[::-1].copy(), rev.singular, seq, False)
    proper = i == k
    kk = 3 - i - j if proper else k
    eps = 1.0 if (i, j, kk) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    if proper:
        sb = np.hypot(m[j, i], m[kk, i])
        singular = bool(sb < _SINGULAR)
        b = np.arctan2(sb, m[i, i])
        if singular:
            a, c = np.arctan2(eps * m[kk, j], m[j, j]), 0.0
            p = np.array([a, b, c])
            return EulerAngles(_wrap(p), _wrap(p), True, seq, True)
        a = np.arctan2(m[j, i], -eps * m[kk, i])
        c = np.arctan2(m[i, j], eps * m[i, kk])
        p = np.array([a, b, c])
        alt = np.array([a + np.pi, -b, c + np.pi])
    else:
        cb = np.hypot(m[i, i], m[i, j])
        singular = bool(cb < _SINGULAR)
        b = np.arctan2(eps * m[i, k], cb)
        if singular:
            a, c = np.arctan2(eps * m[k, j], m[j, j]), 0.0
            p = np.array([a, b, 0.0])
            return EulerAngles(_wrap(p), _wrap(p), True, seq, True)
        a = np.arctan2(-eps * m[j, k], m[k, k])
        c = np.arctan2(-eps * m[i, j], m[i, i])
        p = np.array([a, b, c])
        alt = np.array([a + np.pi, np.pi - b, c + np.pi])
    return EulerAngles(_wrap(p), _wrap(alt), singular, seq, True)


def matrix_from_rpy(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, fixed axes X, then Y, then Z (extrinsic XYZ).

    rpy: (..., 3) radians ``(roll, pitch, yaw)`` -> (..., 3, 3).
    """
    return matrix_from_euler(rpy, "XYZ", intrinsic=False)


def rpy_from_matrix(R) -> np.ndarray:
    """``(roll, pitch, yaw)`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (inverse of :func:`matrix_from_rpy`).

    pitch ∈ [-π/2, π/2], roll and yaw ∈ (-π, π].  At gimbal lock (pitch = ±π/2) only yaw ∓ roll is
    determined: roll is set to 0 and yaw carries the rotation (see :class:`EulerAngles`).

    R: (..., 3, 3) -> (..., 3) radians.
    """
    m = as_array(R, (3, 3), "R")
    flat = m.reshape(-1, 3, 3)
    out = np.array([euler_from_matrix(r, "XYZ", intrinsic=False).primary for r in flat]).reshape(m.shape[:-2] + (3,))
    return out
