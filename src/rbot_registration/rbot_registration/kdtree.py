"""Exact nearest-neighbour search over a fixed point set, for ICP matching and normal estimation.

Backends, in order of preference (all exact, so the choice changes speed only, never an answer beyond ties
between equidistant points):

1. with numba installed, our compiled kd-tree (:mod:`rbot_registration._kdtree_numba`; the fastest of the
   three on ICP's k=1 and k=2 queries, as ``benchmarks/bench_registration.py`` prints);
2. ``pykdtree`` (C, OpenMP);
3. ``scipy.spatial.cKDTree``.

With numba installed, the certificate test of :class:`TrackedNearest` also runs as one compiled pass
(``_kernels.certify_loop``), else in numpy.

:func:`single_threaded_blas` keeps numpy's BLAS on one thread while ICP runs. The kd-tree query owns the
cores; OpenBLAS worker threads keep spinning for a while after each matrix product, and on a 2-core machine
they then steal the cores from the next query (it then runs several times slower, and so does a (N, 3) @
(3, 3) product). The small products of an ICP iteration do not need more than one thread.
"""
from __future__ import annotations

import contextlib
import os

import numpy as np

from . import _kernels

try:  # pragma: no cover - which branch runs depends on the environment
    from pykdtree.kdtree import KDTree as _PyKDTree
except ImportError:  # pragma: no cover
    _PyKDTree = None
from .errors import NonFiniteError, RegistrationError
from .preprocess import as_points, finite_rows

_compiled = None
if _kernels.numba is not None:  # pragma: no cover - which branch runs depends on the environment
    from . import _kdtree_numba as _compiled

__all__ = ["KdTree", "TrackedNearest", "BACKEND", "single_threaded_blas"]

_controller = None
_NO_DISTANCES = np.empty((0, 0))  # query_own_rows' unused distance output


def single_threaded_blas():
    """Context manager: numpy/scipy BLAS limited to one thread inside (a no-op without threadpoolctl, and where
    ``OPENBLAS_NUM_THREADS=1`` is set, as ``rbot-register`` sets it before numpy loads OpenBLAS: threadpoolctl is
    then not imported, ~20 ms of CPU at a process's start)."""
    global _controller
    if os.environ.get("OPENBLAS_NUM_THREADS") == "1":
        return contextlib.nullcontext()
    if _controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover
            return contextlib.nullcontext()
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")

BACKEND = "numba" if _compiled is not None else "pykdtree" if _PyKDTree is not None else "scipy.cKDTree"


class KdTree:
    """A kd-tree over ``points`` (N, 3) float64 (kept by reference: do not modify them afterwards).

    Args:
        points: (N, 3) finite float64, C-contiguous preferred; N = 0 gives a tree where every query misses.
            Non-finite rows raise :class:`~rbot_registration.errors.NonFiniteError`.
        leafsize: at most this many points per leaf.
        backend: ``"numba"``, ``"pykdtree"`` or ``"scipy.cKDTree"``; ``None`` = the fastest installed
            (:data:`BACKEND`).
    """

    def __init__(self, points: np.ndarray, leafsize: int | None = None, backend: str | None = None) -> None:
        self.points = np.ascontiguousarray(as_points(points, "kd-tree points"))
        finite = finite_rows(self.points)
        if not finite.all():
            raise NonFiniteError(f"kd-tree points must be finite; {int((~finite).sum())} of {self.points.shape[0]}"
                                 " rows are not (call remove_nonfinite first)")
        self.n = self.points.shape[0]
        self.backend = BACKEND if backend is None else backend
        available = {"numba": _compiled is not None, "pykdtree": _PyKDTree is not None, "scipy.cKDTree": True}
        if not available.get(self.backend, False):
            raise RegistrationError(f"kd-tree backend {self.backend!r} is not installed here; installed: "
                                    f"{[name for name, ok in available.items() if ok]}")
        if leafsize is not None and (int(leafsize) != leafsize or leafsize < 1):
            raise RegistrationError(f"leafsize must be an integer >= 1, got {leafsize!r}")
        self._tree = self._scipy = self._compiled = None
        if self.n == 0:
            return
        if self.backend == "numba":  # leaves of 16-32 points: the fastest ICP matching on a Kinect frame
            self._compiled = _compiled.build(self.points, 32 if leafsize is None else leafsize)
        elif self.backend == "pykdtree":
            self._tree = _PyKDTree(self.points, leafsize=16 if leafsize is None else leafsize)
        else:
            from scipy.spatial import cKDTree  # the last resort: imported only when it is used

            self._scipy = cKDTree(self.points, leafsize=16 if leafsize is None else leafsize,
                                  balanced_tree=False, compact_nodes=False)

    @property
    def leaf_order(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The compiled tree's copy of the points in leaf order and ``perm``: row ``r`` is ``points[perm[r]]``
        (bitwise). None for the other backends and for an empty tree."""
        return None if self._compiled is None else self._compiled[:2]

    def query_own_rows(self, lo: int, hi: int, k: int, max_distance: float, out: np.ndarray) -> None:
        """The ``k`` nearest neighbours of the tree's own points, rows ``lo:hi`` of :attr:`leaf_order` (compiled
        backend only): ``out[r - lo]`` (``(hi - lo, k)`` int64, C-contiguous) gets them as leaf-order rows, nearest
        first, ``n`` past those strictly within ``max_distance``. The same neighbours as :meth:`query` of those
        points (numbered in leaf order, where consecutive queries are neighbours in space and share the cache)."""
        tp = self._compiled[0]
        _compiled.query_k(*self._compiled, tp[lo:hi], k, float(max_distance) ** 2, _NO_DISTANCES, out, True)

    def query(self, query: np.ndarray, k: int = 1, max_distance: float = np.inf, squared: bool = False):
        """The ``k`` nearest points of each query within ``max_distance``, nearest first.

        Args:
            query: (M, 3) float64.
            k: neighbours per query (>= 1).
            max_distance: ignore points this far or farther (metres); ``inf`` = no bound.
            squared: return squared distances (saves a square root).

        Returns:
            ``(dist, index)``: (M,) or (M, k) float64 distances (``inf`` for a miss) and int64 indices
            (``self.n`` for a miss), as ``cKDTree.query`` gives them.
        """
        q = np.ascontiguousarray(as_points(query, "kd-tree query"))
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise RegistrationError(f"k must be an integer >= 1 neighbours, got {k!r}")
        k = int(k)
        shape = (q.shape[0],) if k == 1 else (q.shape[0], k)
        if q.shape[0] == 0 or self.n == 0:
            return np.full(shape, np.inf), np.full(shape, self.n, dtype=np.int64)
        if self._compiled is not None:
            dist, idx = np.empty(shape), np.empty(shape, dtype=np.int64)
            max_d2 = float(max_distance) ** 2
            if k == 1:
                _compiled.query1(*self._compiled, q, max_d2, dist, idx)
            else:
                _compiled.query_k(*self._compiled, q, k, max_d2, dist, idx, False)
            return (dist if squared else np.sqrt(dist, out=dist)), idx
        if self._tree is not None:
            bound = None if not np.isfinite(max_distance) else float(max_distance)
            dist, idx = self._tree.query(q, k=k, distance_upper_bound=bound, sqr_dists=squared)
            idx = idx.astype(np.int64)
            miss = idx >= self.n  # pykdtree 1.4 marks a missing k-th neighbour (k > n) by 2**32 - 1 and 1e154
            if miss.any():
                idx[miss], dist[miss] = self.n, np.inf
            return dist, idx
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

    Searching two neighbours costs more than searching one (about 1.3-1.6x, depending on the backend), so
    while the points still move a lot (early ICP iterations) a plain one-neighbour search is cheaper: the
    certificate is switched on when, on a sample of up to ``sample`` points (runs of consecutive rows), it would
    have passed for more than ``min_pass + 0.1`` of them over the last step, and off again when fewer than
    ``min_pass`` of the queries pass (with a re-search at 1.3-1.6x and ~10 % bookkeeping, it pays from about
    35-40 % passing). This choice changes the speed only; every answer is the exact nearest neighbour.

    Args:
        tree: the :class:`KdTree` of the target.
        max_distance: the gate (metres; ``inf`` allowed): results farther than this are misses.
    """

    def __init__(self, tree: KdTree, max_distance: float = np.inf, sample: int = 2000,
                 min_pass: float = 0.45) -> None:
        self.tree = tree
        self.max_distance = float(max_distance)
        self._bound = self.max_distance * 1.25 if np.isfinite(self.max_distance) else np.inf
        self._sample = sample
        self._min_pass = min_pass
        self._prev = None  # points at the last call
        self._j = None  # certificate state: nearest index and lower bound to every other point
        self._lower = None
        self.searched = 0  # queries searched in the tree (diagnostics)
        self.calls = 0

    def _search2(self, p: np.ndarray):
        dist, idx = self.tree.query(p, k=2, max_distance=self._bound)
        n = self.tree.n
        j = idx[:, 0].copy()
        lower = np.where((idx[:, 1] < n) & (j < n), dist[:, 1], self._bound)
        self.searched += p.shape[0]
        return j, lower, dist[:, 0] * dist[:, 0]

    def _worth_tracking(self, p: np.ndarray) -> bool:
        """Would the certificate have passed for most points over the last step? (Checked on a sample: its
        two neighbours at the previous positions, the certificate at the current ones.)"""
        if self._prev is None or self._prev.shape != p.shape:
            return False
        size = min(self._sample, max(200, p.shape[0] // 50), p.shape[0])  # a few % of a search's cost
        # Runs of consecutive rows (neighbours in a scan, so the tree walks share cache), spread over the set.
        run = max(1, min(50, size // 20))
        starts = np.linspace(0, p.shape[0] - run, max(1, size // run)).astype(np.int64)
        take = (starts[:, None] + np.arange(run)).ravel()
        j, lower, _ = self._search2(self._prev[take])
        self.searched -= size  # a probe, not a search of these queries
        now = p[take]
        lower = lower - np.linalg.norm(now - self._prev[take], axis=1)
        hit = j < self.tree.n
        d2 = np.where(hit, np.sum((now - self.tree.points[np.where(hit, j, 0)]) ** 2, axis=1), np.inf)
        passed = np.where(hit, (lower > 0) & (d2 < lower * lower), lower > self.max_distance)
        return float(np.mean(passed)) > self._min_pass + 0.1  # below, the bookkeeping costs more than it saves

    def query(self, points: np.ndarray, final: bool = False):
        """Nearest target point of each row of ``points`` (M, 3): ``(d2 (M,) squared distance, index (M,))``,
        index ``tree.n`` and ``d2 = inf`` where nothing lies within ``max_distance``. The same answer as
        ``tree.query(points, 1, max_distance)`` (up to ties between equidistant points).

        ``final=True`` says no call is expected to follow (ICP's last match, or the one it guesses is last): the
        certificate is still used if it is on, but nothing is searched or stored for a next call (re-searches
        are one-neighbour searches), so a call that does follow is answered by a plain search."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        self.calls += 1
        n = self.tree.n
        gate = True
        tracking = self._j is not None and self._prev is not None and self._prev.shape == p.shape
        if tracking:
            j, lower = self._j, self._lower
        if tracking and _kernels.certify is not None:
            d2, redo = _kernels.certify(p, self._prev, j, lower, self.tree.points, n, self.max_distance)
        elif tracking:
            d2, redo = _certify_numpy(p, self._prev, j, lower, self.tree.points, n, self.max_distance)
        if tracking:
            if redo.size and final:
                d2r, jr = self.tree.query(p[redo], k=1, max_distance=self.max_distance, squared=True)
                j[redo], d2[redo] = jr, d2r
                self.searched += redo.size
            elif redo.size:
                jr, lr, d2r = self._search2(p[redo])
                j[redo], lower[redo], d2[redo] = jr, lr, d2r
            idx = j if final else j.copy()
            if redo.size > (1.0 - self._min_pass) * p.shape[0]:
                self._j = self._lower = None  # mostly failing: plain searches until the motion settles
        elif not final and self._worth_tracking(p):
            self._j, self._lower, d2 = self._search2(p)
            idx = self._j.copy()
        else:
            self._j = self._lower = None
            d2, idx = self.tree.query(p, k=1, max_distance=self.max_distance, squared=True)
            self.searched += p.shape[0]
            gate = False  # the search was bounded by max_distance itself
        if final:
            self._prev = self._j = self._lower = None
        elif self._prev is not None and self._prev.shape == p.shape:
            np.copyto(self._prev, p)
        else:
            self._prev = p.copy()
        if gate and np.isfinite(self.max_distance):
            gated = ~(d2 <= self.max_distance * self.max_distance)
            if gated.any():
                idx[gated] = n
                d2 = np.where(gated, np.inf, d2)
        return d2, idx


def _certify_numpy(p, prev, j, lower, points, n, max_distance):
    """The numpy twin of :func:`rbot_registration._kernels.certify_loop` (same arguments, same answer)."""
    step = p - prev
    lower -= np.sqrt(np.einsum("ij,ij->i", step, step))
    hit = j < n
    all_hit = bool(hit.all())
    e = np.take(points, j if all_hit else np.where(hit, j, 0), axis=0)
    np.subtract(p, e, out=e)
    d2 = np.einsum("ij,ij->i", e, e)
    if all_hit:  # lower <= 0 certifies nothing: clamp it to 0, and d2 < 0 is never true
        bound2 = np.maximum(lower, 0.0)
        ok = d2 < np.multiply(bound2, bound2, out=bound2)
    else:
        d2[~hit] = np.inf
        ok = np.where(hit, (lower > 0) & (d2 < lower * lower), lower > max_distance)
    return d2, np.flatnonzero(~ok)
