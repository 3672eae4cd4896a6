"""Generalized ICP, plane-to-plane (Segal, Haehnel & Thrun 2009, "Generalized-ICP", RSS): the matcher, the
Gauss–Newton step and the quality figures that :func:`rbot_registration.icp.icp` runs for ``method="gicp"``.

Every point of both clouds gets a local covariance from its ``normal_k`` nearest neighbours, regularised to a
plane as Segal §III.B, small_gicp and Open3D do: the PCA eigenvalues replaced by ``(1, 1, ε)``, ``ε = 1e-3``, which
is ``Σ = I − (1 − ε) n nᵀ`` with ``n`` the PCA normal (:func:`plane_covariance`; no unique normal gives ``Σ = I``).
A match of a moved source point ``p' = T p`` with its nearest target point ``q`` has the residual ``e = p' − q``
and the combined covariance ``C = Σ_q + R Σ_p Rᵀ`` (Segal eq. 2); the cost is the Mahalanobis sum

    F(T) = ½ Σᵢ wᵢ eᵢᵀ Cᵢ⁻¹ eᵢ,

with ``Cᵢ`` held at the iteration's rotation (Segal, small_gicp and Open3D alike: its derivative in ``R`` is
left out of the step, not of the cost's value). One Gauss–Newton step per match set, as a left update
``T ← U T`` linearised about the matches' centroid ``c``: ``Jᵢ = [−[p'ᵢ − c]×, I]``, ``H = Σ wᵢ Jᵢᵀ Mᵢ Jᵢ``,
``g = Σ wᵢ Jᵢᵀ Mᵢ eᵢ``, ``ξ = −H⁺ g``, ``U = (R(ω), c − R c + v)`` (twists ``[ω; v]``, CONVENTIONS.md).

Gating and trimming are by the point-to-point distance (as the peers gate); a kernel acts on the Mahalanobis
distance ``uᵢ = √(eᵢᵀ Mᵢ eᵢ)`` (``kernel_scale`` is then in those units). The quality figures follow
:mod:`.quality`: the Hessian about the target origin, the degeneracy report of it, and the cluster-robust
sandwich ``H⁺ B H⁺`` with scores ``wᵢ Jᵢᵀ Mᵢ eᵢ``, which stays honest although ``C`` is a regularised shape and
not the noise's covariance.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rbot_geometry import so3

from . import _gicp_kernels
from .degeneracy import degeneracy_report
from .errors import ConvergenceError, RegistrationError
from .kdtree import TrackedNearest
from .matching import kernel_weights
from .normals import estimate_normals
from .quality import Quality, _covariance, _sandwich
from .settings import IcpSettings
from .solvers import solve_psd
from .target import Target

__all__ = ["EPSILON", "GicpMatches", "GicpMatcher", "plane_covariance", "gicp_step", "gicp_quality"]

EPSILON = 1e-3  # the regularised covariance's eigenvalue along the normal (Segal §III.B; small_gicp, Open3D)
_CHUNKS = 16  # parallel parts of the normal equations (a few per core, for balance)
_NO_WEIGHTS = np.empty(0)
_NO_SCORES = np.empty((0, 6))


class GicpMatches(NamedTuple):
    """The GICP correspondences of one iteration (n of them)."""

    sel: np.ndarray  # (n,) source rows of the matches
    feature: np.ndarray  # (n,) target point of each
    d2: np.ndarray  # (n,) squared point-to-point distance
    e: np.ndarray  # (n, 3) residuals p' − q
    M: np.ndarray  # (n, 6) information C⁻¹ as [m00, m01, m02, m11, m12, m22]
    r: np.ndarray  # (n,) Mahalanobis distances √(eᵀ M e)
    w: np.ndarray | None = None  # (n,) the kernel's IRLS weights, None = all ones
    wh: np.ndarray | None = None  # (n,) the kernel's curvature ψ', None = w
    mse: float = math.nan  # mean of eᵀ M e
    fitness: float = math.nan  # matches / source points


def plane_covariance(normals: np.ndarray, eps: float = EPSILON) -> np.ndarray:
    """(N, 3, 3) regularised covariances ``I − (1 − eps) n nᵀ`` of (N, 3) unit normals (NaN rows give ``I``)."""
    n = np.where(np.isfinite(normals).all(axis=1, keepdims=True), normals, 0.0)
    return np.eye(3) - (1.0 - eps) * n[:, :, None] * n[:, None, :]


def _upper(A: np.ndarray) -> np.ndarray:
    return A[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]


def _full(M6: np.ndarray) -> np.ndarray:
    return M6[:, [[0, 1, 2], [1, 3, 4], [2, 4, 5]]]


def terms_numpy(P, R, src_normals, sel, feature, normals, points, eps):
    """The numpy twin of :func:`._gicp_kernels.gicp_terms_loop`: ``(e, M, r2)``."""
    C = plane_covariance(normals[feature], eps)
    ns = src_normals[sel] @ R.T
    C += plane_covariance(ns, eps)
    M = np.linalg.inv(C)
    e = P[sel] - points[feature]
    return e, _upper(M), np.einsum("ni,nij,nj->n", e, M, e)


def system_numpy(P, sel, e, M6, w, c, want_scores: bool):
    """The numpy twin of :func:`._gicp_kernels.gicp_system_loop`: ``(H, g, scores or None)``."""
    x = P[sel] - c
    n = x.shape[0]
    J = np.zeros((n, 3, 6))
    J[:, 0, 1], J[:, 0, 2], J[:, 1, 0], J[:, 1, 2], J[:, 2, 0], J[:, 2, 1] = (
        x[:, 2], -x[:, 1], -x[:, 2], x[:, 0], x[:, 1], -x[:, 0])
    J[:, [0, 1, 2], [3, 4, 5]] = 1.0
    MJ = _full(M6) @ J
    wv = np.ones(n) if w is None else w
    scores = np.einsum("nia,ni->na", MJ, e) * wv[:, None]
    H = np.einsum("nia,nib,n->ab", J, MJ, wv)
    return 0.5 * (H + H.T), scores.sum(axis=0), (scores if want_scores else None)


def _system(P, m: GicpMatches, w, c, want_scores: bool):
    if _gicp_kernels.gicp_system is None:
        return system_numpy(P, m.sel, m.e, m.M, w, c, want_scores)
    scores = np.empty((m.sel.size, 6)) if want_scores else _NO_SCORES
    parallel = m.sel.size >= _gicp_kernels.PARALLEL_FROM
    system = _gicp_kernels.gicp_system if parallel else _gicp_kernels.gicp_system_serial
    H, g = system(P, m.sel, m.e, m.M, _NO_WEIGHTS if w is None else w, c, _CHUNKS if parallel else 1, scores)
    return H, g, (scores if want_scores else None)


class GicpMatcher:
    """The source's covariances (from its own neighbours, once per call) and the matches of each iteration."""

    def __init__(self, src: np.ndarray, tgt: Target, settings: IcpSettings) -> None:
        if tgt.kind != "points":
            raise RegistrationError(f"gicp needs a point cloud target (covariances of its points), got a "
                                    f"{tgt.kind} target")
        if tgt.normals is None:
            raise RegistrationError("gicp needs the target's covariances: build the Target with "
                                    "prepare_target(points, settings=IcpSettings(method='gicp'))")
        self.tgt, self.settings = tgt, settings
        self.src_normals = estimate_normals(src, k=settings.normal_k, radius=settings.normal_radius, viewpoint=None)
        self.nearest = TrackedNearest(tgt.tree, settings.max_correspondence_distance)

    def match(self, P: np.ndarray, T: np.ndarray, final: bool = False) -> GicpMatches:
        """Matches of the moved source ``P`` (N, 3) (``P = T src``), gated, trimmed and weighed.

        Raises:
            ConvergenceError: fewer than 6 matches within the correspondence distance."""
        st = self.settings
        d2, idx = self.nearest.query(P, final=final)
        sel = np.flatnonzero(idx < self.tgt.tree.n)
        feature, d2 = idx[sel], d2[sel]
        R = np.ascontiguousarray(T[:3, :3])
        if _gicp_kernels.gicp_terms is None:
            e, M, r2 = terms_numpy(P, R, self.src_normals, sel, feature, self.tgt.normals, self.tgt.points, EPSILON)
        else:
            e, M, r2 = np.empty((sel.size, 3)), np.empty((sel.size, 6)), np.empty(sel.size)
            parallel = sel.size >= _gicp_kernels.PARALLEL_FROM
            terms = _gicp_kernels.gicp_terms if parallel else _gicp_kernels.gicp_terms_serial
            terms(P, R, self.src_normals, sel, feature, self.tgt.normals, self.tgt.points, EPSILON, e, M, r2)
        m = GicpMatches(sel, feature, d2, e, M, np.sqrt(r2))
        m = _weigh(_trim(m, st), st)
        if m.sel.size < 6:
            raise ConvergenceError(
                f"GICP found {m.sel.size} correspondences (need >= 6) among {P.shape[0]} source points within "
                f"max_correspondence_distance={st.max_correspondence_distance} m: the initial guess is too far "
                "off or the distance too small")
        return m._replace(mse=float(np.dot(m.r, m.r)) / m.r.size, fitness=m.r.size / P.shape[0])


def _keep(m: GicpMatches, keep: np.ndarray) -> GicpMatches:
    return m._replace(sel=m.sel[keep], feature=m.feature[keep], d2=m.d2[keep], e=m.e[keep], M=m.M[keep],
                      r=m.r[keep], w=None if m.w is None else m.w[keep], wh=None if m.wh is None else m.wh[keep])


def _trim(m: GicpMatches, settings: IcpSettings) -> GicpMatches:
    """The best ``trim_fraction`` by point-to-point distance (the order kept)."""
    size = m.sel.size
    keep_n = max(1, int(math.ceil(settings.trim_fraction * size)))
    if settings.trim_fraction >= 1.0 or keep_n >= size:
        return m
    keep = np.argpartition(m.d2, keep_n - 1)[:keep_n]
    keep.sort()
    return _keep(m, keep)


def _weigh(m: GicpMatches, settings: IcpSettings) -> GicpMatches:
    k = kernel_weights(m.r, settings)
    if k is None:
        return m
    m = m._replace(w=k[0], wh=k[1])
    return m if (m.w > 0).all() else _keep(m, np.flatnonzero(m.w > 0))


def gicp_step(P: np.ndarray, m: GicpMatches) -> np.ndarray:
    """One Gauss–Newton step of the GICP cost (module docstring) as the (4, 4) left update ``U``."""
    c = np.ones(m.sel.size) @ P[m.sel] / m.sel.size
    H, g, _ = _system(P, m, m.w, c, False)
    xi = -solve_psd(H, g)
    R = so3.exp(xi[:3])
    U = np.eye(4)
    U[:3, :3] = R
    U[:3, 3] = c - R @ c + xi[3:]
    return U


def gicp_quality(P: np.ndarray, m: GicpMatches, settings: IcpSettings) -> Quality:
    """Hessian about the target origin, degeneracy report and cluster-robust covariance of the matches ``m``
    (:mod:`.quality`'s rules, with GICP's 3-dimensional residuals)."""
    p = P[m.sel]
    wh = m.w if m.wh is None else m.wh
    H, _, _ = _system(P, m, wh, np.zeros(3), False)
    _, _, scores = _system(P, m, m.w, np.zeros(3), True)
    whv = np.ones(p.shape[0]) if wh is None else wh
    wsum = float(whv.sum())
    centroid = whv @ p / wsum
    d = p - centroid
    length = math.sqrt(max(float(whv @ np.einsum("ij,ij->i", d, d)) / wsum, 1e-24))
    wv = np.ones(p.shape[0]) if m.w is None else m.w
    sigma2 = float(wv @ (m.r * m.r)) / max(3 * p.shape[0] - 6, 1) * (p.shape[0] / float(wv.sum()))
    report = degeneracy_report(H, centroid, length, wsum, settings.degeneracy_threshold, "plane-to-plane (GICP)")
    cov = _covariance(report, 1.0, wsum, settings.degeneracy_threshold)
    cov = _sandwich(cov, np.ascontiguousarray(scores.T), np.ones(p.shape[0]), p,
                    settings.max_correspondence_distance)
    return Quality(H, cov, sigma2, report)
