"""ICP correspondences ``Y_k = C(P_k, X)`` (RBOT101 eq. 3.3.2): match, gate, trim, weigh.

:func:`match` pairs every moved source point with its closest target point (a kd-tree for point clouds, the
exact closest point on a triangle mesh or segment set), then keeps a source point when

1. something lies within ``max_correspondence_distance`` (the search itself is bounded by it);
2. point-to-plane only: its target normal is usable (finite, non-zero);
3. its residual is among the best ``trim_fraction`` (trimmed ICP, Chetverikov et al. 2002);
4. its robust-kernel weight (Huber or Tukey, IRLS) is non-zero.

With a ``noise_model`` (point-to-plane), each match also carries its maximum-likelihood weight ``∝ 1/σᵢ²``
(:mod:`.sensor_noise`); a kernel then acts on the standardised residuals ``rᵢ √wᵢ`` and the weights multiply.

With ``kernel_scale=None`` the kernel scale follows the residuals at each iteration:
``c = k·1.4826·median|r|`` with the textbook ``k = 1.345`` (Huber) or ``4.685`` (Tukey).

Point-to-plane matches carry a (9, n) work array ``rows`` = ``[work; n; q]`` (the compiled path leaves out
``q``'s rows, (6, n), unless ``bidirectional`` reads them): rows 0-2 first hold ``p - q``
and the solvers then overwrite them with ``p × n``, so that ``rows[:6]`` is the Jacobian ``[p × n; n]`` in
the twist order ``[ω; v]`` without a copy; rows 3-5 are the target normals, rows 6-8 the target points.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _kernels
from .errors import ConvergenceError
from .kdtree import TrackedNearest
from .sensor_noise import NOISE_MODELS, ml_weights
from .settings import IcpSettings
from .target import Target

__all__ = ["Matches", "match", "kernel_weights"]

_KERNEL_K = {"huber": 1.345, "tukey": 4.685}
_NO_SEL = np.empty(0, dtype=np.int64)  # "every source row, in order" for the compiled loops


class Matches(NamedTuple):
    """The correspondences of one ICP iteration (n of them)."""

    sel: np.ndarray | None  # indices into the source of the matches (None = all, in order)
    feature: np.ndarray  # (n,) index of the target point / face / segment
    d2: np.ndarray  # (n,) squared point-to-point distance
    q: np.ndarray | None = None  # (n, 3) closest target points
    rows: np.ndarray | None = None  # (9, n) point-to-plane work rows [work; n; q] (module docstring)
    pT: np.ndarray | None = None  # (3, n) rows of the moved matched source points (point-to-plane)
    r: np.ndarray | None = None  # (n,) residual of the method (distance, or signed point-to-plane distance)
    w: np.ndarray | None = None  # (n,) weights (noise model × kernel's IRLS), None = all ones
    wh: np.ndarray | None = None  # (n,) the cost's curvature weights (noise model × ψ'), None = w (no kernel)
    mse: float = math.nan  # mean-square residual of the method
    fitness: float = math.nan  # matches / source points


def match(P: np.ndarray, tgt: Target, settings: IcpSettings, nearest: TrackedNearest | None = None,
          final: bool = False, T: np.ndarray | None = None) -> Matches:
    """Correspondences of the moved source ``P`` (N, 3) on ``tgt``.

    ``nearest``: the neighbour tracker of a point-cloud target (None: a fresh kd-tree search). ``final``: no
    later iteration is expected to match again (the tracker then skips bookkeeping that only pays off at a next
    call; the answer is the same either way). ``T``: the (4, 4) transform that moved the source to ``P`` (the
    sensor's pose for ``settings.noise_model``; needed only then).

    Raises:
        ConvergenceError: fewer than 3 matches (point-to-plane: 6), too few to fix a rigid motion.
    """
    if tgt.kind == "points":
        m = _cloud_matches(P, tgt, settings, nearest, final)
    else:
        m = _surface_matches(P, tgt, settings)
    m = _weigh(_trim(m, settings), settings, T)
    need = 6 if m.rows is not None else 3
    if m.r.size < need:
        raise ConvergenceError(
            f"ICP found {m.r.size} correspondences (need >= {need}) among {P.shape[0]} source points within "
            f"max_correspondence_distance={settings.max_correspondence_distance} m: the initial guess is too far "
            "off or the distance too small")
    if m.rows is not None:
        m = m._replace(q=m.rows[6:].T if m.rows.shape[0] == 9 else None, mse=float(np.dot(m.r, m.r)) / m.r.size)
    else:
        m = m._replace(mse=float(m.d2.mean()))
    return m._replace(fitness=m.r.size / P.shape[0])


def _cloud_matches(P, tgt: Target, settings: IcpSettings, nearest, final: bool) -> Matches:
    """Nearest target points of a point-cloud target, gated by the search bound."""
    if nearest is not None:
        d2, idx = nearest.query(P, final=final)
    else:
        d2, idx = tgt.tree.query(P, k=1, max_distance=settings.max_correspondence_distance, squared=True)
    plane = settings.method == "point_to_plane"
    if not plane and _kernels.gather_matches is not None:
        sel, feature, d2, q = _kernels.gather_matches(idx, d2, tgt.tree.n, tgt.points)
        return Matches(None if sel.size == idx.size else sel, feature, d2, q=q)
    found = idx < tgt.tree.n
    sel, feature = (None, idx) if found.all() else (np.flatnonzero(found), idx[found])
    d2 = d2 if sel is None else d2[sel]
    if not plane:
        return Matches(sel, feature, d2, q=np.take(tgt.points, feature, axis=0))
    if _kernels.plane_rows is not None and tgt.normals_all_valid:
        # the target points' rows only where a caller reads them (both ways): 24 bytes a match less
        rows, pT, r = _kernels.plane_rows(P, feature, _NO_SEL if sel is None else sel, tgt.normals, tgt.points,
                                          settings.bidirectional)
        return Matches(sel, feature, d2, rows=rows, pT=pT, r=r)
    rows = np.empty((9, feature.size))
    rows[3:6] = np.take(tgt.normals, feature, axis=0).T
    rows[6:] = np.take(tgt.points, feature, axis=0).T
    return _plane_residuals(P, tgt, Matches(sel, feature, d2, rows=rows))


def _surface_matches(P, tgt: Target, settings: IcpSettings) -> Matches:
    """Exact closest points on a mesh or segment set, within the correspondence distance."""
    res = tgt.surface.closest(P, max_distance=settings.max_correspondence_distance)
    sel = np.flatnonzero(res.index >= 0)
    feature = res.index[sel]
    m = Matches(sel, feature, res.distances[sel] ** 2, q=res.points[sel])
    if settings.method != "point_to_plane":
        return m
    rows = np.empty((9, feature.size))
    rows[3:6], rows[6:] = tgt.normals[feature].T, m.q.T
    return _plane_residuals(P, tgt, m._replace(q=None, rows=rows))


def _plane_residuals(P, tgt: Target, m: Matches) -> Matches:
    """Drop matches without a usable normal; fill ``pT``, ``rows[:3] = p - q`` and ``r = n · (p - q)``."""
    if not tgt.normals_all_valid:
        ok = np.isfinite(m.rows[3]) & (np.abs(m.rows[3:6]).sum(axis=0) > 0)
        if not ok.all():
            m = _keep(m, np.flatnonzero(ok))
    rows = m.rows
    pT = np.ascontiguousarray((P if m.sel is None else P[m.sel]).T)  # (3, n) rows
    e = np.subtract(pT, rows[6:], out=rows[:3])
    return m._replace(pT=pT, r=np.einsum("ij,ij->j", e, rows[3:6]))


def _keep(m: Matches, keep: np.ndarray) -> Matches:
    """The matches at positions ``keep`` (sorted indices into the current matches), every field alike."""
    def take(a, axis=0):
        return None if a is None else np.take(a, keep, axis=axis)

    return m._replace(sel=keep if m.sel is None else m.sel[keep], feature=m.feature[keep], d2=m.d2[keep],
                      q=take(m.q), rows=take(m.rows, 1), pT=take(m.pT, 1), r=take(m.r), w=take(m.w),
                      wh=take(m.wh))


def _trim(m: Matches, settings: IcpSettings) -> Matches:
    """Keep the best ``trim_fraction`` of the matches by squared residual (their order is kept)."""
    size = m.feature.size
    if settings.trim_fraction >= 1.0 or size == 0:
        return m
    keep_n = max(1, int(math.ceil(settings.trim_fraction * size)))
    if keep_n >= size:
        return m
    r2 = m.d2 if m.r is None else m.r * m.r
    keep = np.argpartition(r2, keep_n - 1)[:keep_n]
    keep.sort()
    return _keep(m, keep)


def _weigh(m: Matches, settings: IcpSettings, T: np.ndarray | None) -> Matches:
    """The method's residuals and their weights (noise model, kernel); matches of zero weight are dropped."""
    if m.r is None:
        m = m._replace(r=np.sqrt(m.d2))
    model = NOISE_MODELS[settings.noise_model]
    v = None if model is None or m.rows is None else ml_weights(m.pT, m.rows[3:6], np.eye(4) if T is None else T,
                                                                  model)
    k = kernel_weights(m.r if v is None else m.r * np.sqrt(v), settings)
    if k is None and v is None:
        return m
    w, wh = (v, None) if k is None else k if v is None else (v * k[0], v * k[1])
    m = m._replace(w=w, wh=wh)
    return m if (w > 0).all() else _keep(m, np.flatnonzero(w > 0))


def kernel_weights(u: np.ndarray, settings: IcpSettings) -> tuple[np.ndarray, np.ndarray] | None:
    """``(ψ(u)/u, ψ'(u))`` of the (standardised) residuals ``u`` (n,) under ``settings.kernel``: the IRLS weights
    of each step, and the robust cost's curvature, which :mod:`.quality` weighs its Hessian by (the M-estimator's
    sandwich, Huber 1967: the IRLS weights there would under-state the covariance). None for no kernel."""
    if settings.kernel == "none":
        return None
    a = np.abs(u)
    if settings.kernel_scale is not None:
        c = settings.kernel_scale
    else:
        c = max(_KERNEL_K[settings.kernel] * 1.4826 * float(np.median(a)), 1e-12)
    if settings.kernel == "huber":
        return np.minimum(1.0, c / np.maximum(a, 1e-300)), (a <= c).astype(np.float64)
    t = a / c
    t2 = np.where(t < 1.0, t * t, 1.0)
    return (1.0 - t2) ** 2, (1.0 - t2) * (1.0 - 5.0 * t2)
