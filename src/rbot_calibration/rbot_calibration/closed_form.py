"""Closed-form hand-eye solvers: ``AX = XB`` (Tsai–Lenz, Park–Martin, Horaud, Daniilidis) and ``AX = YB``
(Shah, Li).

Every solver here takes the same samples: ``A`` (N, 4, 4), the robot's poses ``T_base_flange``, and ``B``
(N, 4, 4), the sensor's ``T_sensor_target`` turned so that one unknown pair ``(X, Y)`` satisfies

    ``A_i X = Y B_i``  for every sample i.

For eye-to-hand (a tracker fixed in the world sees a marker on the flange) that is
``T_base_flange · T_flange_marker = T_base_tracker · T_tracker_marker``: ``X = T_flange_marker``,
``Y = T_base_tracker``.  :mod:`rbot_calibration.calibrate` maps the eye-in-hand case onto the same equation.

The ``AX = XB`` methods work on relative motions: from samples i and j,
``(A_j⁻¹ A_i) X = X (B_j⁻¹ B_i)``; all pairs i < j are used, as OpenCV's ``calibrateHandEye`` does.  They
return X; Y then follows from ``Y = A_i X B_i⁻¹`` averaged on SE(3) (:func:`y_from_x`).

Quaternions are (w, x, y, z) as everywhere in rbot; rotation vectors and twists are ``[ω; v]``.
"""
from __future__ import annotations

import numpy as np

from rbot_geometry import rotations, se3, so3

__all__ = [
    "relative_motions", "tsai_lenz", "park_martin", "horaud", "daniilidis", "shah", "li", "y_from_x",
    "HAND_EYE_METHODS", "ROBOT_WORLD_METHODS",
]


def relative_motions(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Motion pairs ``(A_j⁻¹ A_i, B_j⁻¹ B_i)`` for all i < j.  A, B: (N, 4, 4) -> two (N(N-1)/2, 4, 4)."""
    i, j = np.triu_indices(len(A), k=1)
    return se3.inverse(A[j]) @ A[i], se3.inverse(B[j]) @ B[i]


def _orthonormalise(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to M in the Frobenius norm (SVD with the reflection removed)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _translation_ax_xb(RA: np.ndarray, tA: np.ndarray, tB: np.ndarray, R_X: np.ndarray) -> np.ndarray:
    """Least squares of ``(R_A - I) t_X = R_X t_B - t_A`` over all motions (the translation rows of AX = XB)."""
    M = (RA - np.eye(3)).reshape(-1, 3)
    rhs = (np.einsum("ij,nj->ni", R_X, tB) - tA).reshape(-1)
    return np.linalg.lstsq(M, rhs, rcond=None)[0]


def _finish(MA: np.ndarray, MB: np.ndarray, R_X: np.ndarray) -> np.ndarray:
    t_X = _translation_ax_xb(MA[:, :3, :3], MA[:, :3, 3], MB[:, :3, 3], R_X)
    return se3.from_rotation_translation(R_X, t_X)


def tsai_lenz(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X of ``AX = XB`` by Tsai & Lenz (1989): modified Rodrigues vectors ``P = 2 sin(θ/2) n``.

    For each motion ``skew(P_A + P_B) P' = P_B - P_A`` is linear in ``P'``; then ``P_X = 2 P' / sqrt(1 + |P'|²)``
    and ``R_X = (1 - |P_X|²/2) I + (P_X P_Xᵀ + sqrt(4 - |P_X|²) skew(P_X)) / 2``.  Returns (4, 4).
    """
    MA, MB = relative_motions(A, B)
    PA, PB = (_modified_rodrigues(M[:, :3, :3]) for M in (MA, MB))
    Pp = np.linalg.lstsq(so3.hat(PA + PB).reshape(-1, 3), (PB - PA).reshape(-1), rcond=None)[0]
    P = 2.0 * Pp / np.sqrt(1.0 + Pp @ Pp)
    n2 = P @ P
    R_X = (1.0 - 0.5 * n2) * np.eye(3) + 0.5 * (np.outer(P, P) + np.sqrt(4.0 - n2) * so3.hat(P))
    return _finish(MA, MB, R_X)


def _modified_rodrigues(R: np.ndarray) -> np.ndarray:
    w = so3.log(R)
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    return np.where(theta > 1e-12, 2.0 * np.sin(theta / 2.0) * w / np.where(theta > 1e-12, theta, 1.0), 0.0)


def park_martin(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X of ``AX = XB`` by Park & Martin (1994), on the log map of SO(3) (RBOT101 eq. 5.5.5).

    With ``α = log R_A`` and ``β = log R_B`` the rotation satisfies ``α = R_X β``; the least-squares
    ``R_X = (MᵀM)^{-1/2} Mᵀ`` with ``M = Σ β αᵀ`` is the polar factor of ``Mᵀ``.  Returns (4, 4).
    """
    MA, MB = relative_motions(A, B)
    alpha, beta = so3.log(MA[:, :3, :3]), so3.log(MB[:, :3, :3])
    R_X = _orthonormalise(alpha.T @ beta)  # Σ α βᵀ = Mᵀ
    return _finish(MA, MB, R_X)


def _quat_left(q: np.ndarray) -> np.ndarray:
    """(..., 4, 4) matrix L(q) with ``q ⊗ p = L(q) p`` (Hamilton, w first)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w], axis=-1).reshape(q.shape[:-1] + (4, 4))


def _quat_right(q: np.ndarray) -> np.ndarray:
    """(..., 4, 4) matrix R(q) with ``p ⊗ q = R(q) p``."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w], axis=-1).reshape(q.shape[:-1] + (4, 4))


def horaud(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X of ``AX = XB`` by Horaud & Dornaika (1995): ``q_A ⊗ q_X = q_X ⊗ q_B`` in unit quaternions.

    ``(L(q_A) - R(q_B)) q_X = 0`` for every motion; ``q_X`` is the eigenvector of the smallest eigenvalue of
    ``Σ (L - R)ᵀ (L - R)``.  Both quaternions of a motion take ``w >= 0``: a motion's two rotations have
    the same angle, so that sign choice makes the equation hold.  Returns (4, 4).
    """
    MA, MB = relative_motions(A, B)
    qA = rotations.quaternion_from_matrix(MA[:, :3, :3])
    qB = rotations.quaternion_from_matrix(MB[:, :3, :3])
    D = _quat_left(qA) - _quat_right(qB)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->ij", D, D))
    R_X = rotations.matrix_from_quaternion(vecs[:, 0])
    return _finish(MA, MB, R_X)


def _dual_quaternion(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real and dual parts ``(q, q') = (q, ½ (0, t) ⊗ q)`` of (..., 4, 4) transforms, ``w >= 0``."""
    q = rotations.quaternion_from_matrix(T[..., :3, :3])
    t = np.concatenate([np.zeros(T.shape[:-2] + (1,)), T[..., :3, 3]], axis=-1)
    return q, 0.5 * np.einsum("...ij,...j->...i", _quat_left(t), q)


def daniilidis(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X of ``AX = XB`` by Daniilidis (1999): rotation and translation at once, in dual quaternions.

    Each motion gives six linear equations in the 8-vector ``(q, q')`` of X (its eq. 31); the two right
    singular vectors of the stacked (6M, 8) matrix with the smallest singular values span the solution, and the
    unit-norm and ``qᵀq' = 0`` constraints fix their combination (its eqs. 34-35).  Returns (4, 4).
    """
    MA, MB = relative_motions(A, B)
    a, ad = _dual_quaternion(MA)
    b, bd = _dual_quaternion(MB)
    S = np.zeros((len(MA), 6, 8))
    S[:, :3, 0] = a[:, 1:] - b[:, 1:]
    S[:, :3, 1:4] = so3.hat(a[:, 1:] + b[:, 1:])
    S[:, 3:, 0] = ad[:, 1:] - bd[:, 1:]
    S[:, 3:, 1:4] = so3.hat(ad[:, 1:] + bd[:, 1:])
    S[:, 3:, 4] = S[:, :3, 0]
    S[:, 3:, 5:8] = S[:, :3, 1:4]
    v7, v8 = np.linalg.svd(S.reshape(-1, 8), full_matrices=False)[2][-2:]
    u1, w1, u2, w2 = v7[:4], v7[4:], v8[:4], v8[4:]
    roots = np.roots([u1 @ w1, u1 @ w2 + u2 @ w1, u2 @ w2]).real
    vals = roots**2 * (u1 @ u1) + 2.0 * roots * (u1 @ u2) + u2 @ u2
    k = int(np.argmax(vals))
    l2 = 1.0 / np.sqrt(vals[k])
    l1 = roots[k] * l2
    q, qd = l1 * v7[:4] + l2 * v8[:4], l1 * v7[4:] + l2 * v8[4:]
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    t = 2.0 * (_quat_left(qd) @ conj)[1:]
    return se3.from_rotation_translation(rotations.matrix_from_quaternion(q), t)


def y_from_x(A: np.ndarray, B: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Y of ``A_i X = Y B_i`` given X: the chordal mean rotation and the mean translation of ``A_i X B_i⁻¹``."""
    Ys = A @ X @ se3.inverse(B)
    return se3.from_rotation_translation(_orthonormalise(Ys[:, :3, :3].sum(axis=0)), Ys[:, :3, 3].mean(axis=0))


def _translations_ax_yb(A: np.ndarray, B: np.ndarray, R_Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of ``R_A t_X - t_Y = R_Y t_B - t_A`` for ``(t_X, t_Y)`` (the translation rows of AX = YB)."""
    n = len(A)
    M = np.concatenate([A[:, :3, :3], np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2).reshape(-1, 6)
    rhs = (np.einsum("ij,nj->ni", R_Y, B[:, :3, 3]) - A[:, :3, 3]).reshape(-1)
    sol = np.linalg.lstsq(M, rhs, rcond=None)[0]
    return sol[:3], sol[3:]


def _rotation_from_vec(v: np.ndarray) -> np.ndarray:
    """A 3x3 from a column-major 9-vector, scaled to det 1 and orthonormalised."""
    M = v.reshape(3, 3, order="F")
    det = np.linalg.det(M)
    return _orthonormalise(M / (np.sign(det) * abs(det) ** (1.0 / 3.0)))


def shah(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) of ``A_i X = Y B_i`` by Shah (2013), with the Kronecker product.

    ``R_A R_X = R_Y R_B`` gives ``(R_B ⊗ R_A) vec R_X = vec R_Y`` (column-major vec), so with
    ``K = Σ R_B ⊗ R_A``, ``K vec R_X = N vec R_Y``: vec R_X and vec R_Y are the top right and left singular
    vectors of K.  Translations by linear least squares.  Returns two (4, 4).
    """
    K = np.einsum("nij,nkl->ikjl", B[:, :3, :3], A[:, :3, :3]).reshape(9, 9)
    U, _, Vt = np.linalg.svd(K)
    R_X, R_Y = _rotation_from_vec(Vt[0]), _rotation_from_vec(U[:, 0])
    t_X, t_Y = _translations_ax_yb(A, B, R_Y)
    return se3.from_rotation_translation(R_X, t_X), se3.from_rotation_translation(R_Y, t_Y)


def li(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) of ``A_i X = Y B_i`` by Li, Wang & Wu (2010): one linear system in all 24 unknowns.

    Per sample, ``(I ⊗ R_A) vec R_X - (R_Bᵀ ⊗ I) vec R_Y = 0`` (9 rows) and
    ``R_A t_X - (t_Bᵀ ⊗ I) vec R_Y - t_Y = -t_A`` (3 rows); the least-squares solution's rotations are
    orthonormalised, and the translations solved again with the orthonormal ``R_Y``.  Returns two (4, 4).
    """
    n = len(A)
    I3 = np.eye(3)
    M = np.zeros((n, 12, 24))
    rhs = np.zeros((n, 12))
    M[:, :9, :9] = np.einsum("ij,nkl->nikjl", I3, A[:, :3, :3]).reshape(n, 9, 9)
    M[:, :9, 9:18] = -np.einsum("nji,kl->nikjl", B[:, :3, :3], I3).reshape(n, 9, 9)
    M[:, 9:, 9:18] = -np.einsum("nj,kl->nkjl", B[:, :3, 3], I3).reshape(n, 3, 9)
    M[:, 9:, 18:21] = A[:, :3, :3]
    M[:, 9:, 21:24] = -I3
    rhs[:, 9:] = -A[:, :3, 3]
    sol = np.linalg.lstsq(M.reshape(-1, 24), rhs.reshape(-1), rcond=None)[0]
    R_X, R_Y = _rotation_from_vec(sol[:9]), _rotation_from_vec(sol[9:18])
    t_X, t_Y = _translations_ax_yb(A, B, R_Y)
    return se3.from_rotation_translation(R_X, t_X), se3.from_rotation_translation(R_Y, t_Y)


#: ``AX = XB`` solvers by name: each returns X only.
HAND_EYE_METHODS = {"tsai": tsai_lenz, "park": park_martin, "horaud": horaud, "daniilidis": daniilidis}
#: ``AX = YB`` solvers by name: each returns (X, Y).
ROBOT_WORLD_METHODS = {"shah": shah, "li": li}
