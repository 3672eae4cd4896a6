"""Exact nearest-neighbour search over a fixed point set, for ICP matching and normal estimation.

Uses ``pykdtree`` (OpenMP-parallel queries; about 1.5x faster than scipy's ``cKDTree`` on a 271k-point
Kinect frame here) when it is installed, else ``scipy.spatial.cKDTree``. Both are exact, so the choice
changes speed only, never an answer beyond ties between equidistant points.

:func:`single_threaded_blas` keeps numpy's BLAS on one thread while ICP runs. The kd-tree query owns the
cores; OpenBLAS worker threads keep spinning for a while after each matrix product, and on a 2-core machine
they then steal the cores from the next query (measured: the query took 2x as long, a (N, 3) @ (3, 3)
product 20x). The small products of an ICP iteration do not need more than one thread.
"""
from __future__ import annotations

import contextlib

import numpy as np

try:  # pragma: no cover - which branch runs depends on the environment
    from pykdtree.kdtree import KDTree as _PyKDTree
except ImportError:  # pragma: no cover
    _PyKDTree = None
from scipy.spatial import cKDTree

try:  # pragma: no cover
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None

__all__ = ["KdTree", "TrackedNearest", "BACKEND", "single_threaded_blas"]

_controller = None


def single_threaded_blas():
    """Context manager: numpy/scipy BLAS limited to one thread inside (a no-op without threadpoolctl)."""
    global _controller
    if ThreadpoolController is None:
        return contextlib.nullcontext()
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")

BACKEND = "pykdtree" if _PyKDTree is not None else "scipy.cKDTree"


class KdTree:
    """A kd-tree over ``points`` (N, 3) float64 (kept by reference: do not modify them afterwards).

    Args:
        points: (N, 3) finite float64, C-contiguous preferred.
        leafsize: points per leaf.
    """

    def __init__(self, points: np.ndarray, leafsize: int = 16) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.n = self.points.shape[0]
        if _PyKDTree is not None:
            self._tree = _PyKDTree(self.points, leafsize=leafsize)
            self._scipy = None
        else:
            self._tree = None
            self._scipy = cKDTree(self.points, leafsize=leafsize, balanced_tree=False, compact_nodes=False)

    def query(self, query: np.ndarray, k: int = 1, max_distance: float = np.inf, squared: bool = False):
        """The ``k`` nearest points of each query within ``max_distance``.

        Args:
            query: (M, 3) float64.
            k: neighbours per query.
            max_distance: ignore points farther than this (metres); ``inf`` = no bound.
            squared: return squared distances (saves a square root).

        Returns:
            ``(dist, index)``: (M,) or (M, k) float64 distances (``inf`` for a miss) and int64 indices
            (``self.n`` for a miss), as ``cKDTree.query`` gives them.
        """
        q = np.ascontiguousarray(query, dtype=np.float64)
        if q.shape[0] == 0:
            shape = (0,) if k == 1 else (0, k)
            return np.empty(shape), np.empty(shape, dtype=np.int64)
        if self._tree is not None:
            bound = None if not np.isfinite(max_distance) else float(max_distance)
            dist, idx = self._tree.query(q, k=k, distance_upper_bound=bound, sqr_dists=squared)
            return dist, idx.astype(np.int64)
        dist, idx = self._scipy.query(q, k=k, distance_upper_bound=max_distance, workers=-1)
        if squared:
            dist = dist * dist
        return dist, np.asarray(idx, dtype=np.int64)


class TrackedNearest:
    """Exact nearest neighbours of a moving point set, re-searching only the points whose neighbour may
    have changed (ICP moves the source a little at each iteration).

    After a kd-tree search for the two nearest points (within ``max_distance + margin``) we know, for each
    query ``p``, its nearest target point ``j`` and a lower bound ``L`` on the distance from ``p`` to every
    *other* target point (the second-nearest distance, or the search bound). When ``p`` then moves by
    ``δ``, the triangle inequality keeps ``L - δ`` a lower bound for the other points; so if the distance to
    ``j`` is still below it, ``j`` is still the nearest point — exactly, not approximately — and that query
    needs no search. Only the others are searched again. Misses (nothing within the bound) stay misses
    while the accumulated motion is below ``margin``.

    Args:
        tree: the :class:`KdTree` of the target.
        max_distance: the gate (metres; ``inf`` allowed): results farther than this are misses.
    """

    def __init__(self, tree: KdTree, max_distance: float = np.inf) -> None:
        self.tree = tree
        self.max_distance = float(max_distance)
        finite = np.isfinite(self.max_distance)
        self._bound = self.max_distance * 1.25 if finite else np.inf
        self._prev = None  # points at the last call
        self.searched = 0  # queries searched in the tree, for diagnostics
        self.calls = 0

    def _search(self, p: np.ndarray):
        dist, idx = self.tree.query(p, k=2, max_distance=self._bound)
        n = self.tree.n
        j = idx[:, 0].copy()
        lower = np.where(idx[:, 1] < n, dist[:, 1], self._bound)
        lower = np.where(j < n, lower, self._bound)
        d2 = dist[:, 0] * dist[:, 0]
        self.searched += p.shape[0]
        return j, lower, d2

    def query(self, points: np.ndarray):
        """Nearest target point of each row of ``points`` (M, 3): ``(d2 (M,) squared distance, index (M,))``,
        index ``tree.n`` and ``d2 = inf`` where nothing lies within ``max_distance``. The same answer as
        ``tree.query(points, 1, max_distance)`` (up to ties between equidistant points)."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        self.calls += 1
        n = self.tree.n
        if self._prev is None or self._prev.shape != p.shape:
            self._j, self._lower, d2 = self._search(p)
        else:
            step = p - self._prev
            self._lower -= np.sqrt(np.einsum("ij,ij->i", step, step))
            j = self._j
            hit = j < n
            q = np.take(self.tree.points, np.where(hit, j, 0), axis=0)
            e = p - q
            d2 = np.where(hit, np.einsum("ij,ij->i", e, e), np.inf)
            lower = self._lower
            ok = np.where(hit, (lower > 0) & (d2 < lower * lower), lower > self.max_distance)
            redo = np.flatnonzero(~ok)
            if redo.size:
                jr, lr, d2r = self._search(p[redo])
                self._j[redo], self._lower[redo], d2[redo] = jr, lr, d2r
        self._prev = p.copy()
        idx = self._j.copy()
        gated = ~(d2 <= self.max_distance * self.max_distance) if np.isfinite(self.max_distance) else idx >= n
        if gated.any():
            idx[gated] = n
            d2 = np.where(gated, np.inf, d2)
        return d2, idx
