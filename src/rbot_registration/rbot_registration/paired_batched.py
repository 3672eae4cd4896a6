"""Batched paired-point registration: B independent Kabsch or Horn problems in one vectorised call
(RBOT101 §3.2; the single-problem forms, the convention ``model_i ~= s R measured_i + t`` and the cost are in
:mod:`rbot_registration.paired`, whose helpers these build on)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from rbot_geometry.rotations import matrix_from_quaternion

from .errors import (
    DegenerateConfigurationError,
    InvalidWeightsError,
    MismatchedPointsError,
    NonFiniteError,
    RegistrationError,
    TooFewPointsError,
)
from .paired import DEGENERACY_TOL, condition_numbers, horn_matrix

__all__ = ["BatchedPairedResult", "kabsch_batched", "horn_batched"]

_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True)
class BatchedPairedResult:
    """B independent paired registrations ``model[b, i] ~= s[b] R[b] measured[b, i] + t[b]``.

    Attributes:
        R: (B, 3, 3) rotations. t: (B, 3). s: (B,) scales (ones unless ``with_scale``).
        T_model_measured: (B, 4, 4).
        fre: (B,) weighted RMS residual of each problem.
        condition: (B,) rotational condition as in :class:`PairedResult`.
        degenerate: (B,) bool; where True (only with ``on_degenerate="nan"``) R, t, s, T and fre are NaN.
    """

    R: np.ndarray
    t: np.ndarray
    s: np.ndarray
    T_model_measured: np.ndarray
    fre: np.ndarray
    condition: np.ndarray
    degenerate: np.ndarray = field(default=None)  # type: ignore[assignment]

    @property
    def T(self) -> np.ndarray:
        return self.T_model_measured


def _check_batched(model, measured, weights):
    m = np.asarray(model, dtype=np.float64)
    q = np.asarray(measured, dtype=np.float64)
    if m.ndim != 3 or m.shape[-1] != 3:
        raise MismatchedPointsError(f"model must have shape (B, N, 3), got {m.shape}")
    if q.shape != m.shape:
        raise MismatchedPointsError(f"model and measured must have the same shape: {m.shape} vs {q.shape}")
    b, n, _ = m.shape
    if n < 3:
        raise TooFewPointsError(f"paired registration needs at least 3 point pairs, got N = {n}")
    if not (np.isfinite(m).all() and np.isfinite(q).all()):
        bad = np.flatnonzero(~(np.isfinite(m).all(axis=(1, 2)) & np.isfinite(q).all(axis=(1, 2))))
        raise NonFiniteError(f"non-finite values in problem(s) {bad[:10].tolist()} of {b}")
    if weights is None:
        w = np.full((1, n), 1.0 / n)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape == (n,):
            w = w[None, :]
        if w.shape not in ((1, n), (b, n)):
            raise InvalidWeightsError(f"weights must have shape ({n},) or ({b}, {n}), got {np.shape(weights)}")
        if not np.isfinite(w).all():
            raise InvalidWeightsError("weights must be finite")
        if (w < 0).any():
            raise InvalidWeightsError(f"weights must be >= 0, got min {w.min():g}")
        tot = w.sum(axis=1, keepdims=True)
        if not (tot > 0).all():
            zero = np.flatnonzero(tot[:, 0] <= 0)[:10].tolist()
            raise InvalidWeightsError(f"weights are all zero in problem(s) {zero}")
        w = w / tot
    return m, q, w


class _Batch(NamedTuple):
    """Centred data of a batch: weights (1|B, N), centroids (B, 3), centred points (B, N, 3), H (B, 3, 3),
    weighted spreads sum w |x'|^2 (B,), and the largest |coordinate| per problem (B,)."""

    w: np.ndarray
    cm: np.ndarray
    cq: np.ndarray
    mc: np.ndarray
    qc: np.ndarray
    H: np.ndarray
    sm: np.ndarray
    sq: np.ndarray
    scale_m: np.ndarray
    scale_q: np.ndarray


def _batched_cov(m, q, w) -> _Batch:
    wb = np.broadcast_to(w, m.shape[:2])
    cm = np.einsum("bn,bni->bi", wb, m)
    cq = np.einsum("bn,bni->bi", wb, q)
    mc = m - cm[:, None, :]
    qc = q - cq[:, None, :]
    qw = qc * wb[..., None]
    H = np.swapaxes(qw, -1, -2) @ mc  # (B, 3, 3) = sum_i w q' m'^T
    sq = np.einsum("bni,bni->b", qw, qc)
    sm = np.einsum("bn,bni,bni->b", wb, mc, mc)
    return _Batch(wb, cm, cq, mc, qc, H, sm, sq, np.abs(m).max(axis=(1, 2)), np.abs(q).max(axis=(1, 2)))


def _rotate_rows(R: np.ndarray, x: np.ndarray) -> list[np.ndarray]:
    """Components of R[b] @ x[b, n] as three (B, N) arrays (elementwise; faster than stacked 3x3 matmuls)."""
    return [R[:, i, 0, None] * x[..., 0] + R[:, i, 1, None] * x[..., 1] + R[:, i, 2, None] * x[..., 2]
            for i in range(3)]


def _det3(A: np.ndarray) -> np.ndarray:
    """Determinants of (B, 3, 3) by the triple product."""
    return np.einsum("bi,bi->b", A[:, 0], np.cross(A[:, 1], A[:, 2]))


def _batched_finish(bt: _Batch, R, s, cond, on_degenerate, tol) -> BatchedPairedResult:
    t = bt.cm - s[:, None] * np.einsum("bij,bj->bi", R, bt.cq)           # eq. 3.2.22
    rq = _rotate_rows(R, bt.qc)
    e2 = sum((bt.mc[..., i] - s[:, None] * rq[i]) ** 2 for i in range(3))  # (B, N) squared residuals
    fre = np.sqrt(np.einsum("bn,bn->b", bt.w, e2))
    # Degeneracy (batched): judged on the cross-covariance rather than on each centred set: coincident when either
    # weighted RMS spread is below rounding, collinear when the smallest curvature sigma_2 + d sigma_3 is
    # <= tol * (sigma_1 + sigma_2), i.e. condition >= 1 / tol. Both mean the rotation is not determined.
    tiny = np.finfo(float).tiny
    coincident = (np.sqrt(bt.sm) <= 1e3 * _EPS * np.maximum(bt.scale_m, tiny)) | \
                 (np.sqrt(bt.sq) <= 1e3 * _EPS * np.maximum(bt.scale_q, tiny))
    collinear = ~coincident & ~(cond < 1.0 / tol)
    bad = coincident | collinear
    if bad.any() and on_degenerate == "raise":
        idx = np.flatnonzero(bad)
        kind = "coincident" if coincident[idx[0]] else "collinear"
        raise DegenerateConfigurationError(
            f"{idx.size} of {bad.size} problems are degenerate ({int(coincident.sum())} coincident, "
            f"{int(collinear.sum())} collinear), first at {idx[:10].tolist()}; pass on_degenerate='nan' to mark "
            "them instead", kind=kind)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    if bad.any():
        for a in (R, t, s, T, fre):
            a[bad] = np.nan
    return BatchedPairedResult(R=R, t=t, s=s, T_model_measured=T, fre=fre, condition=cond, degenerate=bad)


def kabsch_batched(model, measured, weights=None, with_scale: bool = False, on_degenerate: str = "raise",
                   degeneracy_tol: float = DEGENERACY_TOL) -> BatchedPairedResult:
    """B independent Kabsch problems at once (one stacked ``np.linalg.svd`` over (B, 3, 3)).

    Args:
        model, measured: (B, N, 3) float64, N >= 3.
        weights: None, (N,) shared or (B, N) per problem; non-negative, each row not all zero.
        with_scale: estimate ``s`` per problem (eq. 3.2.27).
        on_degenerate: "raise" (DegenerateConfigurationError naming the problems) or "nan" (those rows of the
            result are NaN and ``degenerate`` is True).
    """
    if on_degenerate not in ("raise", "nan"):
        raise RegistrationError(f"on_degenerate must be 'raise' or 'nan', got {on_degenerate!r}")
    m, q, w = _check_batched(model, measured, weights)
    bt = _batched_cov(m, q, w)
    U, sig, Vt = np.linalg.svd(bt.H)
    # d = sign det(V U^T) = sign(det U det V^T); it is also sign det H (H = U S V^T with S >= 0).
    dd = np.sign(_det3(U) * _det3(Vt))
    dd[dd == 0] = 1.0
    V = np.swapaxes(Vt, -1, -2).copy()
    V[:, :, 2] *= dd[:, None]
    R = V @ np.swapaxes(U, -1, -2)                                    # V diag(1, 1, d) U^T
    cond = condition_numbers(sig, dd)
    if with_scale:
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (sig[:, 0] + sig[:, 1] + dd * sig[:, 2]) / bt.sq      # tr(R H) / sum w |q'|^2 (eq. 3.2.27)
    else:
        s = np.ones(m.shape[0])
    return _batched_finish(bt, R, s, cond, on_degenerate, degeneracy_tol)


def horn_batched(model, measured, weights=None, with_scale: bool = False, on_degenerate: str = "raise",
                 degeneracy_tol: float = DEGENERACY_TOL) -> BatchedPairedResult:
    """B independent Horn problems at once (one stacked ``np.linalg.eigh`` over (B, 4, 4) eq. 3.2.30 matrices).

    Arguments as :func:`kabsch_batched`. The condition is ``(l1 - l4) / (l1 - l2)`` from the eigenvalues of N,
    which equals the Kabsch expression.
    """
    if on_degenerate not in ("raise", "nan"):
        raise RegistrationError(f"on_degenerate must be 'raise' or 'nan', got {on_degenerate!r}")
    m, q, w = _check_batched(model, measured, weights)
    bt = _batched_cov(m, q, w)
    N = horn_matrix(bt.H)
    lam, vec = np.linalg.eigh(N)  # ascending
    R = matrix_from_quaternion(vec[..., -1])
    num = lam[:, 3] - lam[:, 0]
    den = lam[:, 3] - lam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(den > 1e-15 * np.maximum(num, np.finfo(float).tiny), num / den, np.inf)
    if with_scale:
        with np.errstate(divide="ignore", invalid="ignore"):
            s = lam[:, 3] / bt.sq  # max q^T N q = sum w m' . R q'  (eq. 3.2.27)
    else:
        s = np.ones(m.shape[0])
    return _batched_finish(bt, R, s, cond, on_degenerate, degeneracy_tol)
