"""How far to trust an ICP solution: its Gauss–Newton Hessian, covariance, residual variance and degeneracy report.

The Hessian is ``Σ wᵢ Jᵢᵀ Aᵢ Jᵢ`` for a left perturbation ``T ← exp(ξ^) T``, ``ξ = [ω; v]`` in the target frame
about its origin, with ``Aᵢ`` the point-to-surface information of each match: ``n nᵀ`` when the target has
normals, ``I − d dᵀ`` for segments, ``I`` for a point cloud without normals. ``H⁺`` inverts only the constrained
directions of the normalised Hessian of :func:`~rbot_registration.degeneracy.degeneracy_report` (RBOT101 ch. 2).

The covariance of point-to-plane matches is the **cluster-robust sandwich** ``H⁺ B H⁺``, ``B = Σ_c g_c g_cᵀ``,
``g_c = Σ_{i∈c} wᵢ rᵢ Jᵢ`` summed over clusters ``c`` of nearby matches (Liang & Zeger 1986; Cameron & Miller
2015, "A practitioner's guide to cluster-robust inference", with their small-sample factor
``C/(C−1)·(n−1)/(n−6)``). ``σ² H⁺`` is right only when the residuals are independent with one variance; a depth
camera's are neither: their variance grows with depth and incidence, and neighbouring residuals share the
model's misfit near edges and on sampled surfaces. The sandwich needs neither assumption (Huber 1967; White
1980, which it is with one match per cluster), only clusters that are independent of each other. The clusters
are cubic cells of the correspondence gate's size (a match can only be pulled by model points within the gate,
so misfit is local to that scale); with an infinite gate, or fewer than 50 cells (too few for the estimate,
Cameron & Miller §VI), every match is its own cluster. Other bases keep ``σ² H⁺``.

With a robust kernel the estimate is an M-estimate, and the sandwich's bread is the curvature of its cost,
``H = Σ vᵢ ψ'(uᵢ) Jᵢᵀ Jᵢ`` (``uᵢ`` the standardised residual, ``vᵢ`` the noise model's weight), not the IRLS
weights ``vᵢ ψ(uᵢ)/uᵢ`` of the steps (Huber 1967; Huber & Ronchetti, *Robust Statistics*, 2009, §6.2): for
Huber's kernel, residuals beyond its threshold still pull (their scores count in ``B``) but add no curvature.
The reported ``hessian`` is this one too.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rbot_geometry import so3

from . import _kernels
from .degeneracy import DegeneracyReport, degeneracy_report
from .matching import Matches
from .settings import IcpSettings
from .solvers import cross_rows, p2p_hessian, plane_jacobian
from .target import Target

__all__ = ["Quality", "quality"]


class Quality(NamedTuple):
    hessian: np.ndarray  # (6, 6), [ω; v] about the target origin
    covariance: np.ndarray  # (6, 6) σ² H⁺, same order
    sigma2: float  # residual variance per degree of freedom (m²)
    report: DegeneracyReport


def quality(P: np.ndarray, m: Matches, tgt: Target, settings: IcpSettings) -> Quality:
    """The quality figures of the matches ``m`` of the moved source ``P`` (N, 3) at the solution."""
    p = P if m.sel is None else (m.pT.T if m.pT is not None else P[m.sel])  # no copy where one is at hand
    w = np.ones(p.shape[0]) if m.w is None else m.w
    # the sandwich's bread: a kernel's curvature ψ', not its IRLS weights (module docstring)
    wh = w if m.wh is None or m.rows is None else m.wh
    wsum = float(wh.sum())
    centroid = wh @ p / wsum
    # Σ wᵢ|pᵢ − c|² = Σ wᵢ|pᵢ|² − wsum |c|², after centring on a point of the cloud (no cancellation far from
    # the origin, no (n, 3) array of differences)
    ref = p[0]
    sq = np.einsum("ij,ij->i", p, p) - 2.0 * (p @ ref) + float(ref @ ref)  # |pᵢ − ref|²
    d = centroid - ref
    length = math.sqrt(max((float(wh @ sq) - wsum * float(d @ d)) / wsum, 1e-24))
    H, r, dof, basis = _hessian(p, wh, m, tgt)
    H = 0.5 * (H + H.T)
    n_match = p.shape[0]
    sigma2 = float(np.dot(r, r) if m.w is None else w @ (r * r)) / max(dof, 1) * (n_match / float(w.sum()))
    report = degeneracy_report(H, centroid, length, wsum, settings.degeneracy_threshold, basis)
    cov = _covariance(report, 1.0 if m.rows is not None else sigma2, wsum, settings.degeneracy_threshold)
    if m.rows is not None:  # rows[:6] now hold J = [p × n; n] of every match (_hessian)
        cov = _sandwich(cov, m.rows[:6], w * r, p, settings.max_correspondence_distance)
    return Quality(H, cov, sigma2, report)


def _hessian(p: np.ndarray, w: np.ndarray, m: Matches, tgt: Target):
    """(H, residuals, degrees of freedom, basis label) of the matched source points ``p`` (n, 3)."""
    n_match = p.shape[0]
    if m.rows is not None:  # point-to-plane matches: finite normals, residuals at hand
        cross_rows(m.pT, m.rows[3:6], m.rows[:3])
        J = m.rows[:6]  # [p × n; n]
        return (J if m.w is None else J * w) @ J.T, m.r, n_match - 6, "point-to-plane"
    if tgt.kind in ("points", "mesh") and tgt.normals is not None:  # point-to-point against a target with normals
        nT = np.ascontiguousarray(tgt.normals[m.feature].T)
        if not np.isfinite(nT).all():
            nT = np.where(np.isfinite(nT), nT, 0.0)
        pT = np.ascontiguousarray(p.T)
        J = plane_jacobian(pT, nT)
        r = np.einsum("ij,ij->j", pT - m.q.T, nT)
        return (J if m.w is None else J * w) @ J.T, r, n_match - 6, "point-to-plane"
    if tgt.kind == "segments":
        d = tgt.directions[m.feature]
        u = plane_jacobian(np.ascontiguousarray(p.T), np.ascontiguousarray(d.T))  # Jᵢᵀ d = [p × d; d]
        e = p - m.q
        r = np.sqrt(np.maximum((e * e).sum(axis=1) - np.einsum("ij,ij->i", e, d) ** 2, 0.0))
        return p2p_hessian(p, w) - (u * w) @ u.T, r, 2 * n_match - 6, "point-to-line"
    basis = "point-to-point (target without normals: sliding along a surface is not seen)"
    return p2p_hessian(p, w), np.sqrt(m.d2), 3 * n_match - 6, basis


MIN_CLUSTERS = 50  # Cameron & Miller 2015, §VI: below ~50 clusters the cluster-robust estimate is unreliable


def _sandwich(h_pinv: np.ndarray, J: np.ndarray, wr: np.ndarray, p: np.ndarray, cell: float) -> np.ndarray:
    """Cluster-robust ``H⁺ B H⁺`` (module docstring) of the (6, n) Jacobian rows ``J``, weighted residuals ``wr``
    (n,) and matched points ``p`` (n, 3), clustered in cubic cells of edge ``cell`` (metres)."""
    n = wr.size
    clusters, scores = n, None
    if math.isfinite(cell) and _kernels.cell_scores is not None:
        scores = _kernels.cell_scores(p, float(cell), J, np.ascontiguousarray(wr)).T
        clusters = scores.shape[1]
        if clusters < MIN_CLUSTERS:
            clusters, scores = n, None
    elif math.isfinite(cell):
        label = _cell_labels(p, cell)
        clusters = int(label.max()) + 1
        if clusters < MIN_CLUSTERS:
            clusters = n
        else:  # the numpy twin of the compiled cell_scores
            scores = np.stack([np.bincount(label, weights=J[j] * wr, minlength=clusters) for j in range(6)])
    if scores is None:
        scores = J * wr
    return _sandwiched(h_pinv, scores @ scores.T, clusters, n)


def _sandwiched(h_pinv: np.ndarray, meat: np.ndarray, clusters: int, n: int) -> np.ndarray:
    """``H⁺ B H⁺`` with ``B`` = ``meat`` (``Σ_c g_c g_cᵀ``) times the small-sample factor (module docstring)."""
    B = meat * (clusters / max(clusters - 1, 1)) * ((n - 1) / max(n - 6, 1))
    cov = h_pinv @ B @ h_pinv
    return 0.5 * (cov + cov.T)


def plane_quality_from_sums(H: np.ndarray, B: np.ndarray, sums: np.ndarray, scores: np.ndarray | None,
                            settings: IcpSettings) -> Quality:
    """:func:`quality` of unweighted point-to-plane matches from their sums (the lean path of
    :mod:`.icp_plane`): ``H`` (6, 6) ``Σ J Jᵀ`` and ``B`` ``Σ (J r)(J r)ᵀ``, ``J = [p × n; n]`` about the origin;
    ``sums`` = ``[matches, Σ r², Σ d2, Σ |p − ref|², Σ p (3), ref (3)]``; ``scores`` (cells, 6) the scores summed
    per cell of the gate's size (None for an infinite gate)."""
    n = int(sums[0])
    centroid = sums[4:7] / n
    d = centroid - sums[7:10]
    length = math.sqrt(max((float(sums[3]) - n * float(d @ d)) / n, 1e-24))
    H = 0.5 * (H + H.T)
    sigma2 = float(sums[1]) / max(n - 6, 1)
    report = degeneracy_report(H, centroid, length, float(n), settings.degeneracy_threshold, "point-to-plane")
    h_pinv = _covariance(report, 1.0, float(n), settings.degeneracy_threshold)
    if scores is not None and scores.shape[0] >= MIN_CLUSTERS:
        cov = _sandwiched(h_pinv, scores.T @ scores, scores.shape[0], n)
    else:  # every match its own cluster
        cov = _sandwiched(h_pinv, B, n, n)
    return Quality(H, cov, sigma2, report)


def _cell_labels(p: np.ndarray, cell: float) -> np.ndarray:
    """(n,) number of each point's cubic cell of edge ``cell``, the cells numbered in the lexicographic order of their
    integer coordinates, as ``np.unique(axis=0)`` numbers them. The three coordinates are packed into one int64 when
    they fit: a 1-D unique sorts numbers, where ``axis=0`` sorts rows as byte records, far more slowly."""
    key = np.floor(p / cell).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0 ** 63:
        return np.unique(key, axis=0, return_inverse=True)[1].ravel()
    return np.unique((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2], return_inverse=True)[1]


def _covariance(report: DegeneracyReport, sigma2: float, wsum: float, threshold: float) -> np.ndarray:
    """``σ² H⁺`` over origin twists ``[ω; v]``, from the constrained eigen-directions of the normalised Hessian
    (the map back from normalised coordinates ``[L·ω; v_c]`` is ``M = A⁻¹ S`` of
    :func:`~rbot_registration.degeneracy.normalised_hessian`)."""
    keep = report.eigenvalues > threshold * report.eigenvalues[-1]
    V = report.eigenvectors[:, keep]
    hn_pinv = (V / report.eigenvalues[keep]) @ V.T
    a_inv = np.eye(6)
    a_inv[3:, :3] = so3.hat(report.centroid)
    M = a_inv @ np.diag([1.0 / report.length_scale] * 3 + [1.0] * 3)
    cov = sigma2 * (M @ hn_pinv @ M.T) / wsum
    return 0.5 * (cov + cov.T)
