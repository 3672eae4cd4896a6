"""Kd-tree point-to-plane ICP in buffers made once: the memory-lean path of :func:`rbot_registration.icp.icp`.

Plain point-to-plane against a point cloud (no robust kernel, trimming, noise model or matching both ways) needs
of each match only its target index and squared distance; :mod:`.matching`'s general path also builds (9, n) work
rows, the (3, n) matched points and the residuals at every iteration, ~130 bytes per source point on top of the
neighbour tracker's (and that, at a million points, was most of our process's peak). Here the matcher keeps four
arrays of the source's length, made once and rewritten each iteration, 20 bytes a point: ``j`` (int32, nearest
target point), ``d2`` (its squared distance), ``lower`` (float32, the certificate's bound, rounded down) and
``redo`` (int32, rows to search again); the compiled loops of :mod:`._plane_kernels` read the matches from them and
make the normal equations and the quality figures' sums directly. No moved copy of the source is stored, nor the
previous positions: each loop moves a point where it reads it, and as the source moves rigidly each point's motion
is ``|(T - T_prev) s|``.

The nearest neighbours are exactly :class:`~rbot_registration.kdtree.TrackedNearest`'s (the same certificate and
the same rule for switching it on and off), and the matches, steps and figures are those of the general path
up to rounding (``tests/registration/test_icp_plane.py``). Used only with numba's compiled kd-tree.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rbot_geometry import so3

from . import _kernels, _plane_kernels
from . import quality as _quality
from .errors import ConvergenceError
from .settings import IcpSettings
from .solvers import solve_psd
from .target import Target

__all__ = ["PlaneMatches", "PlaneMatcher", "applies", "about_centroid"]

if _kernels.numba is not None:  # pragma: no cover - which branch runs depends on the environment
    from . import _kdtree_numba
_ALL = np.empty(0, dtype=np.int32)  # "every row" for the compiled searches
_INT32_MAX = 2**31 - 1  # target indices (and the miss marker n) are int32


def applies(settings: IcpSettings, tgt: Target) -> bool:
    """Does ``settings`` on ``tgt`` take this path (plain point-to-plane on a cloud, compiled kd-tree)?"""
    return (settings.method == "point_to_plane" and tgt.kind == "points" and tgt.normals is not None
            and settings.kernel == "none" and settings.trim_fraction >= 1.0 and settings.noise_model == "none"
            and not settings.bidirectional and _plane_kernels.plane_system is not None
            and tgt.tree is not None and tgt.tree.leaf_order is not None and tgt.tree.n < _INT32_MAX)


def about_centroid(ref: np.ndarray, sx: np.ndarray, H: np.ndarray, g: np.ndarray, count: int):
    """``(c, H, g)`` of :func:`._plane_kernels.plane_system_loop`'s sums about the matches' centroid ``c = ref + d``,
    ``d = sx / count``: ``J = [(p - c) × n; n] = A J'`` with ``A = [[I, -[d]×], [0, I]]``, so ``H = A H' Aᵀ`` and
    ``g = A g'``."""
    d = sx / count
    A = np.eye(6)
    A[:3, 3:] = -so3.hat(d)
    return ref + d, A @ H @ A.T, A @ g


class PlaneMatches(NamedTuple):
    """One iteration's matches, as the normal equations of its step (the matches themselves are the matcher's
    buffers ``j``, ``d2``, valid until its next :meth:`PlaneMatcher.match`)."""

    centroid: np.ndarray  # (3,) of the matched moved source points
    H: np.ndarray  # (6, 6) Σ J Jᵀ, J = [(p - c) × n; n]
    g: np.ndarray  # (6,) Σ J r
    count: int  # matches
    mse: float  # mean-square point-to-plane residual (m²)
    fitness: float  # matches / source points
    d2_sum: float  # Σ squared point-to-point distances of the matches (m²)


class PlaneMatcher:
    """Matches of the moving source ``src`` (N, 3) on a point-cloud ``tgt`` with normals (module docstring).

    ``sample`` and ``min_pass``: the rule of :class:`~rbot_registration.kdtree.TrackedNearest` for when the
    certificate is on (it changes the speed only)."""

    def __init__(self, src: np.ndarray, tgt: Target, settings: IcpSettings, sample: int = 2000,
                 min_pass: float = 0.45) -> None:
        self.src, self.tgt = src, tgt
        self.gate = float(settings.max_correspondence_distance)
        self._gate2 = self.gate * self.gate if math.isfinite(self.gate) else np.inf
        self._bound = self.gate * 1.25 if math.isfinite(self.gate) else np.inf
        self._sample, self._min_pass = sample, min_pass
        size = src.shape[0]
        self.j, self.d2 = np.empty(size, dtype=np.int32), np.empty(size)
        self.lower, self.redo = np.empty(size, dtype=np.float32), np.empty(size, dtype=np.int32)
        self._tree = tgt.tree._compiled
        self._T_prev: np.ndarray | None = None
        self._tracking = False

    # ------------------------------------------------------------------------------------------ neighbours
    def _search(self, T: np.ndarray, rows: np.ndarray, k: int) -> None:
        bound = self._bound if k == 2 else self.gate
        max_d2 = bound * bound if math.isfinite(bound) else np.inf
        _kdtree_numba.query_rows(*self._tree, self.src, T, rows, k, max_d2, self.j, self.lower, self.d2)

    def _worth_tracking(self, T: np.ndarray) -> bool:
        """TrackedNearest's test: on a sample of runs of rows, would the certificate have passed for most of them
        over the last step (their two neighbours at the previous positions, the certificate at these)?"""
        if self._T_prev is None:
            return False
        n_pts = self.src.shape[0]
        size = min(self._sample, max(200, n_pts // 50), n_pts)
        run = max(1, min(50, size // 20))
        starts = np.linspace(0, n_pts - run, max(1, size // run)).astype(np.int64)
        take = (starts[:, None] + np.arange(run)).ravel()
        Tp = self._T_prev
        prev = self.src[take] @ Tp[:3, :3].T + Tp[:3, 3]
        dist, idx = self.tgt.tree.query(prev, k=2, max_distance=self._bound)
        n = self.tgt.tree.n
        j = idx[:, 0]
        lower = np.where((idx[:, 1] < n) & (j < n), dist[:, 1], self._bound)
        now = self.src[take] @ T[:3, :3].T + T[:3, 3]
        lower = lower - np.linalg.norm(now - prev, axis=1)
        hit = j < n
        d2 = np.where(hit, np.sum((now - self.tgt.tree.points[np.where(hit, j, 0)]) ** 2, axis=1), np.inf)
        passed = np.where(hit, (lower > 0) & (d2 < lower * lower), lower > self.gate)
        return float(np.mean(passed)) > self._min_pass + 0.1

    def _nearest(self, T: np.ndarray, final: bool) -> None:
        """``j`` and ``d2`` of every moved point ``T src``: exact nearest neighbours (``TrackedNearest.query``)."""
        n_pts = self.src.shape[0]
        if self._tracking and self._T_prev is not None:
            D = np.ascontiguousarray((T - self._T_prev)[:3])
            k = _plane_kernels.certify_moved(self.src, T, D, self.j, self.lower, self.d2, self.tgt.tree.points,
                                             self.tgt.tree.n, self.gate, self.redo)
            if k:
                self._search(T, self.redo[:k], 1 if final else 2)
            if k > (1.0 - self._min_pass) * n_pts:
                self._tracking = False  # mostly failing: plain searches until the motion settles
        elif not final and self._worth_tracking(T):
            self._search(T, _ALL, 2)
            self._tracking = True
        else:
            self._search(T, _ALL, 1)
            self._tracking = False
        self._T_prev = None if final else np.array(T, dtype=np.float64)

    # ------------------------------------------------------------------------------------------ ICP steps
    def match(self, T: np.ndarray, final: bool = False) -> PlaneMatches:
        """The matches of the source moved by ``T`` (4, 4), as their normal equations.

        Raises:
            ConvergenceError: fewer than 6 matches (as :func:`rbot_registration.matching.match`)."""
        T = np.ascontiguousarray(T, dtype=np.float64)
        self._nearest(T, final)
        t = self.tgt
        ref, sx, H, g, stats = _plane_kernels.plane_system(self.src, T, self.j, self.d2, t.tree.n, self._gate2,
                                                           t.normals, t.points)
        count = int(stats[0])
        if count < 6:
            raise ConvergenceError(
                f"ICP found {count} correspondences (need >= 6) among {self.src.shape[0]} source points within "
                f"max_correspondence_distance={self.gate} m: the initial guess is too far off or the distance too "
                "small")
        c, H, g = about_centroid(ref, sx, H, g, count)
        return PlaneMatches(c, H, g, count, float(stats[1]) / count, count / self.src.shape[0], float(stats[2]))

    @staticmethod
    def step(m: PlaneMatches) -> np.ndarray:
        """One Gauss–Newton step, the (4, 4) left update (:func:`rbot_registration.solvers.gauss_newton_step`)."""
        xi = -solve_psd(m.H, m.g)
        R = so3.exp(xi[:3])
        U = np.eye(4)
        U[:3, :3] = R
        U[:3, 3] = m.centroid - R @ m.centroid + xi[3:]
        return U

    def quality(self, T: np.ndarray, settings: IcpSettings) -> _quality.Quality:
        """The quality figures of the last matches, made at ``T`` (:func:`rbot_registration.quality.quality`'s,
        from sums)."""
        t = self.tgt
        T = np.ascontiguousarray(T, dtype=np.float64)
        args = (self.src, T, self.j, self.d2, t.tree.n, self._gate2, t.normals, t.points)
        H, B, sums = _plane_kernels.plane_quality_sums(*args)
        scores = None
        if math.isfinite(self.gate):
            scores = _plane_kernels.plane_cell_scores(*args, self.gate)
        return _quality.plane_quality_from_sums(H, B, sums, scores, settings)
