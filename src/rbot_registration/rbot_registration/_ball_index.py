"""Exact closest elements (segments, triangles) through kd-trees over their bounding balls (RBOT101 §3.1).

Each element ``j`` (a segment or a triangle) lies inside a ball with centre ``c_j`` and radius ``rho_j``
(segment: midpoint and half-length; triangle: its smallest enclosing ball). For a query ``q``, by the triangle
inequality every point ``x`` of element ``j`` has ``|q - x| >= |q - c_j| - rho_j``. The elements are grouped
into buckets of similar radius; within a bucket with largest radius ``H``, let the kd-tree over the centres
return the ``k`` nearest centres, the ``k``-th at distance ``r_k``. Every element *not* returned has
``|q - c_j| >= r_k`` and therefore distance ``>= r_k - H``. If ``r_k - H >= d*`` (``d*`` the best exact
distance found so far, over all buckets) or ``r_k - H >= max_distance``, no unreturned element can do better,
so the bucket is finished for that query; otherwise ``k`` is doubled and the query repeated. When the bucket
has fewer than ``k`` elements, or fewer than ``k`` centres lie within ``max_distance + H``, every element that
could matter has been examined. Queries still open after ``k`` passes 32 (far from the model) take, instead, all
centres within ``min(d*, max_distance) + H`` in one ball query: by the same bound no other element can be
nearer than ``d*``. Hence the answer equals brute force (up to ties between equidistant elements).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["BallIndex"]

# Pairs (query, candidate) evaluated at once in the exact searches; bounds the temporary memory (~100 MB).
_PAIR_CHUNK = 1 << 18
# Past this many nearest centres per query, the rest of a bucket's search is one radius query.
_BALL_SWITCH_K = 32


def _dot(x, y):
    return np.einsum("...i,...i->...", x, y)


class BallIndex:
    """kd-trees over element bounding-ball centres, bucketed by radius; the exact search of the module docstring.

    Args:
        centres: (E, 3) ball centres; radii: (E,) their radii (every point of element j lies in ball j).
        ratio: radius ratio between buckets.
    """

    def __init__(self, centres: np.ndarray, radii: np.ndarray, ratio: float = 4.0) -> None:
        self.n = centres.shape[0]
        self.centres = np.asarray(centres, dtype=np.float64)
        self.radii = np.asarray(radii, dtype=np.float64)
        from scipy.spatial import cKDTree  # here, not at import: a point-cloud ICP never builds a ball index

        rmin = max(float(radii[radii > 0].min()) if (radii > 0).any() else 1.0, 1e-300)
        level = np.floor(np.log(np.maximum(radii, rmin) / rmin) / np.log(ratio)).astype(np.int64)
        self.buckets = []  # (tree, element ids (n_b,), max radius)
        for lv in np.unique(level):
            ids = np.flatnonzero(level == lv)
            tree = cKDTree(centres[ids], balanced_tree=False, compact_nodes=False)
            self.buckets.append((tree, ids, float(radii[ids].max())))
        self.buckets.sort(key=lambda bucket: -len(bucket[1]))  # big buckets first: a good d* early

    def search(self, query: np.ndarray, exact: Callable, max_distance: float, k0: int, workers: int):
        """Return (points (M,3), squared distances (M,), element index (M,)) of the exact nearest element.

        ``exact(q (K,3), ids (K,)) -> closest points (K,3)`` evaluates query/element pairs. A candidate is
        evaluated only when its own lower bound ``|q - c_j| - rho_j`` is below the best distance so far, and
        the nearest centre is evaluated first so that bound bites early.
        """
        best = _Best(query, exact, max_distance, self)
        for tree, ids, h in self.buckets:
            _search_bucket(best, tree, ids, h, k0, workers)
        return best.p, best.d2, best.i


class _Best:
    """The best element found so far for each query, and the two ways of evaluating candidates."""

    def __init__(self, query: np.ndarray, exact: Callable, max_distance: float, index: BallIndex) -> None:
        m = query.shape[0]
        self.query, self.exact, self.md, self.index = query, exact, max_distance, index
        self.d2 = np.full(m, np.inf)
        self.i = np.full(m, -1, dtype=np.int64)
        self.p = np.full((m, 3), np.nan)

    def bound(self, qi: np.ndarray) -> np.ndarray:
        """min(d*, max_distance) of queries ``qi``: a candidate whose lower bound is not below it cannot win."""
        return np.minimum(np.sqrt(self.d2[qi]), self.md)

    def grid(self, qi, elem, lb, mask) -> None:
        """Exact distances for the candidate grid (queries qi (m,), elements elem (m, kk)) where mask holds and
        the bound lb (m, kk) can still win; update the best per query."""
        keep = mask & (lb < self.bound(qi)[:, None])
        rows, cols = np.nonzero(keep)
        if rows.size == 0:
            return
        qr = qi[rows]
        pts = self.exact(self.query[qr], elem[rows, cols])
        diff = pts - self.query[qr]
        d2 = np.full(keep.shape, np.inf)
        d2[rows, cols] = _dot(diff, diff)
        j = np.argmin(d2, axis=1)
        dmin = d2[np.arange(keep.shape[0]), j]
        better = np.flatnonzero(dmin < self.d2[qi])
        if better.size == 0:
            return
        slot = np.full(keep.shape, -1, dtype=np.int64)
        slot[rows, cols] = np.arange(rows.size)
        qb = qi[better]
        self.d2[qb] = dmin[better]
        self.i[qb] = elem[better, j[better]]
        self.p[qb] = pts[slot[better, j[better]]]

    def flat(self, qr, elem) -> None:
        """Exact distances for flat pairs (query qr (K,), element elem (K,)), grouped by query; update best."""
        lb = np.linalg.norm(self.query[qr] - self.index.centres[elem], axis=1) - self.index.radii[elem]
        keep = lb < self.bound(qr)
        qr, elem = qr[keep], elem[keep]
        if qr.size == 0:
            return
        pts = self.exact(self.query[qr], elem)
        diff = pts - self.query[qr]
        d2 = _dot(diff, diff)
        order = np.lexsort((d2, qr))  # by query, then distance: the first of each query is its best
        qs = qr[order]
        first = np.ones(qs.size, dtype=bool)
        first[1:] = qs[1:] != qs[:-1]
        sel = order[first]
        better = sel[d2[sel] < self.d2[qr[sel]]]
        self.d2[qr[better]] = d2[better]
        self.i[qr[better]] = elem[better]
        self.p[qr[better]] = pts[better]


def _search_bucket(best: _Best, tree, ids: np.ndarray, h: float, k0: int, workers: int) -> None:
    """One radius bucket: k nearest centres, doubling k for the queries not yet resolved (module docstring)."""
    m, nb = best.query.shape[0], len(ids)
    ub = best.md + h if np.isfinite(best.md) else np.inf
    todo = np.arange(m)
    # r_prev: per query, the k-th centre distance of the previous round. Every centre strictly
    # nearer was returned then (whatever the order among ties), so only dc >= r_prev is new.
    r_prev = np.full(m, -np.inf)
    k_prev, k = 0, min(k0, nb)
    while todo.size:
        step = max(1, _PAIR_CHUNK // k)
        still = [_knn_round(best, tree, ids, h, todo[s:s + step], k, k_prev, ub, r_prev, workers)
                 for s in range(0, todo.size, step)]
        todo = np.concatenate(still) if still else np.empty(0, dtype=np.int64)
        k_prev, k = k, min(2 * k, nb)
        if todo.size and k > _BALL_SWITCH_K and k < nb:
            # Far queries need many candidates: fetch, in one ball query, every centre within
            # min(d*, max_distance) + H -- by the bound above, the complete candidate set.
            _ball_round(best, tree, ids, h, todo, workers)
            return


def _knn_round(best: _Best, tree, ids, h, qi, k, k_prev, ub, r_prev, workers) -> np.ndarray:
    """Evaluate the ``k`` nearest centres of queries ``qi`` (the new ones since ``k_prev``); return the queries
    still open."""
    nb = len(ids)
    dc, ic = tree.query(best.query[qi], k=k, distance_upper_bound=ub, workers=workers)
    dc = np.asarray(dc).reshape(len(qi), k)
    ic = np.asarray(ic).reshape(len(qi), k)
    valid = ic < nb
    new = valid & (dc >= r_prev[qi][:, None])
    elem = ids[np.where(valid, ic, 0)]
    lb = dc - best.index.radii[elem]
    # The nearest centre first (a good d* for the bounds), then the other new columns.
    for cols in (slice(0, k_prev + 1), slice(k_prev + 1, k)):
        if cols.start < cols.stop:
            best.grid(qi, elem[:, cols], lb[:, cols], new[:, cols])
    r_prev[qi] = dc[:, -1]
    # Resolved: all elements seen, fewer than k within ub, or the k-th centre is too far for any unseen
    # element to beat d* or max_distance.
    if k >= nb:
        return np.empty(0, dtype=np.int64)
    lower = dc[:, -1] - h
    done = (~valid[:, -1]) | (lower >= np.sqrt(best.d2[qi])) | (lower >= best.md)
    return qi[~done]


def _ball_round(best: _Best, tree, ids, h, todo, workers) -> None:
    step = max(1, _PAIR_CHUNK // (4 * _BALL_SWITCH_K))
    for s in range(0, todo.size, step):
        qi = todo[s:s + step]
        lists = tree.query_ball_point(best.query[qi], best.bound(qi) + h, workers=workers, return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        if counts.sum() == 0:
            continue
        local = np.fromiter((j for x in lists for j in x), dtype=np.int64, count=int(counts.sum()))
        best.flat(np.repeat(qi, counts), ids[local])
