"""ICP's registration step ``(q_k, d_k) = Q(P_0, Y_k)`` (RBOT101 eq. 3.3.3), and the Jacobians it shares with
the quality figures. Twists are ``[ω; v]``, angular first (CONVENTIONS.md), everywhere in this module.

- point-to-point: the weighted closed form (Kabsch/Umeyama, RBOT101 §3.2.1) from the *initial* source points
  ``P_0`` to their matches, so the result is the complete transformation;
- point-to-plane: one Gauss–Newton step on ``Σ w_i (n_i · (p_i - y_i))²`` (Chen & Medioni), as a left update
  ``T ← U T``.
"""
from __future__ import annotations

import numpy as np

from rbot_geometry import so3

from . import _kernels
from .matching import Matches

__all__ = ["kabsch_step", "gauss_newton_step", "cross_rows", "plane_jacobian", "p2p_hessian", "mean_rows"]


def mean_rows(a: np.ndarray) -> np.ndarray:
    """Mean of the rows of an (n, 3) array, as one BLAS product (``a.mean(axis=0)`` walks the strided columns)."""
    return np.ones(a.shape[0]) @ a / a.shape[0]


def kabsch_step(src: np.ndarray, m: Matches, src_centred: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Weighted closed-form ``T`` (4, 4) taking the initial source points ``src`` (N, 3) onto their matches.

    ``src_centred``: ``(centroid, src - centroid)`` of the whole source, reused across iterations when every
    point is matched with unit weight."""
    q = m.q
    if m.w is None and _kernels.cross_covariance is not None:
        pc, qc, C = _kernels.cross_covariance(src, np.empty(0, np.int64) if m.sel is None else m.sel, q)
    elif m.w is None:
        p = src if m.sel is None else src[m.sel]
        # Centred first: no cancellation for clouds far from the origin. Σ (pᵢ - p̄)(qᵢ - q̄)ᵀ =
        # Σ (pᵢ - p̄) qᵢᵀ - (Σ (pᵢ - p̄)) q̄ᵀ, and the last sum is ~0 (kept: it removes the rounding).
        if m.sel is None and src_centred is not None:
            pc, pcen = src_centred
        else:
            pc = mean_rows(p)
            pcen = p - pc
        qc = mean_rows(q)
        C = pcen.T @ q - np.outer(np.ones(pcen.shape[0]) @ pcen, qc)
    else:
        p = src if m.sel is None else src[m.sel]
        wsum = float(m.w.sum())
        pc, qc = m.w @ p / wsum, m.w @ q / wsum
        C = ((p - pc) * m.w[:, None]).T @ (q - qc)
    U, _, Vt = np.linalg.svd(C)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = qc - R @ pc
    return T


def gauss_newton_step(m: Matches) -> np.ndarray:
    """One Gauss–Newton step of point-to-plane, as the (4, 4) left update ``U`` (``T ← U T``).

    Linearised about the matched points' centroid ``c`` (well conditioned however far the cloud is from the
    origin): ``p' ≈ p + ω × (p - c) + v``, Jacobian rows ``[(p - c) × n; n]``, residuals ``n · (p - y)``; then
    ``U = (R(ω), c - R c + v)``, i.e. the rotation taken about ``c``. Uses the matches' (3, n) rows ``m.pT``
    of the moved source points, and overwrites rows 0-2 of ``m.rows`` (work rows).
    """
    pT, rows = m.pT, m.rows
    if m.w is None and _kernels.plane_normal_equations is not None:
        c, H, g = _kernels.plane_normal_equations(pT, rows, m.r)
    else:
        c = pT.sum(axis=1) / pT.shape[1]
        cross_rows(pT - c[:, None], rows[3:6], rows[:3])
        J = rows[:6]  # [(p - c) × n; n]
        Jw = J if m.w is None else J * m.w
        H = Jw @ J.T
        g = Jw @ m.r
    xi = -solve_psd(H, g)
    R = so3.exp(xi[:3])
    U = np.eye(4)
    U[:3, :3] = R
    U[:3, 3] = c - R @ c + xi[3:]
    return U


def solve_psd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Minimum-norm solution of ``H x = g`` for a symmetric PSD ``H`` (degenerate directions get no step)."""
    evals, evecs = np.linalg.eigh(H)
    keep = evals > evals[-1] * 1e-12
    return evecs[:, keep] @ ((evecs[:, keep].T @ g) / evals[keep])


def cross_rows(p: np.ndarray, n: np.ndarray, out: np.ndarray) -> None:
    """``out = p × n`` column by column, for (3, n) rows (each product runs over one contiguous row)."""
    tmp = np.empty(p.shape[1])
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(p[j], n[k], out=out[i])
        np.multiply(p[k], n[j], out=tmp)
        out[i] -= tmp


def plane_jacobian(pT: np.ndarray, nT: np.ndarray) -> np.ndarray:
    """(6, n) point-to-plane Jacobian rows ``[p × n; n]`` from (3, n) rows of points and normals."""
    J = np.empty((6, pT.shape[1]))
    cross_rows(pT, nT, J[:3])
    J[3:] = nT
    return J


def p2p_hessian(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``Σ wᵢ Jᵢᵀ Jᵢ`` with ``Jᵢ = [−[pᵢ]×, I]`` (the derivative of ``exp(ξ^) pᵢ`` at ξ = 0), (6, 6)."""
    ws = float(w.sum())
    s = w @ p
    S2 = (p * w[:, None]).T @ p if w.min() != w.max() else w[0] * (p.T @ p)  # unit weights: no (n, 3) product
    H = np.zeros((6, 6))
    H[:3, :3] = np.trace(S2) * np.eye(3) - S2
    H[:3, 3:] = so3.hat(s)
    H[3:, :3] = so3.hat(s).T
    H[3:, 3:] = ws * np.eye(3)
    return H
