"""An exact kd-tree compiled by numba: the backend of :class:`rbot_registration.kdtree.KdTree` when numba is
installed (imported only then).

Why our own: ICP's matching is nearest-neighbour search over a whole frame at every iteration, and on the
271k-point Kinect frame this tree answers k=1 and k=2 query sets faster than pykdtree (C, OpenMP), with the
same exact answers (``benchmarks/bench_registration.py`` and
``tests/registration/test_kdtree.py`` check both). What makes the difference is its layout, not a cleverer
search:

- **Balanced, in heap order.** Each node splits its points at the median of its widest coordinate, so the
  tree's shape depends only on the point count: node ``i``'s children are ``2i+1`` and ``2i+2``, and no
  child pointers are stored or chased. A node is a leaf when it holds at most ``leafsize`` points (or all
  its points coincide).
- **Leaf points stored in leaf order** (a permuted copy of the points), so a leaf is one contiguous run of
  memory; ``perm`` maps back to the caller's indices.
- **Built level by level in parallel** (``prange`` over the nodes of a level), queries in parallel over
  chunks of consecutive queries (a scan's consecutive points are neighbours, so a chunk's tree walks share
  the cache).

The search is the textbook one (Friedman, Bentley & Finkel 1977): descend to the query's leaf, keeping the
far child of each split whose plane is nearer than the current k-th best; visit those nearest-last, and
skip any whose plane distance is no longer below it. A point counts only if strictly nearer than
``max_distance``.
"""
from __future__ import annotations

import numpy as np

from ._kernels import numba

njit, prange = numba.njit, numba.prange

_CHUNK = 512  # consecutive queries per parallel task


@njit(cache=True, nogil=True)
def _select(tp, perm, d, lo, hi, k):
    """Reorder rows ``lo..hi-1`` of ``tp`` (and ``perm`` with them) so that row ``k`` holds the ``k``-th
    smallest coordinate ``d``, with smaller-or-equal ones before it and greater-or-equal ones after (Hoare's
    selection, median-of-three pivot)."""
    left, right = lo, hi - 1
    while right > left:
        a, b, c = tp[left, d], tp[(left + right) // 2, d], tp[right, d]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = left, right
        while i <= j:
            while tp[i, d] < pivot:
                i += 1
            while tp[j, d] > pivot:
                j -= 1
            if i <= j:
                for e in range(3):
                    x = tp[i, e]
                    tp[i, e] = tp[j, e]
                    tp[j, e] = x
                t = perm[i]
                perm[i] = perm[j]
                perm[j] = t
                i += 1
                j -= 1
        if k <= j:
            right = j
        elif k >= i:
            left = i
        else:
            break


@njit(parallel=True, cache=True, nogil=True)
def build(points, leafsize):
    """The tree over ``points`` (N, 3) float64, N >= 1.

    Returns ``(tp, perm, dim, val, start, end, depth)``: the points in leaf order (N, 3) and their original
    indices ``perm`` (N,); per node (heap order) the split coordinate ``dim`` (-1 for a leaf and for unused
    slots), the split value ``val`` and the node's rows ``start:end`` of ``tp``; and the number of levels
    below the root.
    """
    n = points.shape[0]
    depth = 0
    size = n
    while size > leafsize:
        size = (size + 1) // 2
        depth += 1
    cap = 2 ** (depth + 1) - 1
    tp = points.copy()
    perm = np.arange(n)
    dim = np.full(cap, -1, np.int64)
    val = np.zeros(cap)
    start = np.zeros(cap, np.int64)
    end = np.zeros(cap, np.int64)
    live = np.zeros(cap, np.bool_)
    end[0] = n
    live[0] = True
    for level in range(depth):
        first = 2 ** level - 1
        for a in prange(2 ** level):
            node = first + a
            lo, hi = start[node], end[node]
            if not live[node] or hi - lo <= leafsize:
                continue
            mn0 = mn1 = mn2 = np.inf
            mx0 = mx1 = mx2 = -np.inf
            for i in range(lo, hi):
                x, y, z = tp[i, 0], tp[i, 1], tp[i, 2]
                mn0, mx0 = min(mn0, x), max(mx0, x)
                mn1, mx1 = min(mn1, y), max(mx1, y)
                mn2, mx2 = min(mn2, z), max(mx2, z)
            s0, s1, s2 = mx0 - mn0, mx1 - mn1, mx2 - mn2
            if max(s0, max(s1, s2)) == 0.0:  # all one point: a leaf, however many copies
                continue
            d = 0 if (s0 >= s1 and s0 >= s2) else (1 if s1 >= s2 else 2)
            m = (lo + hi) // 2
            _select(tp, perm, d, lo, hi, m)
            dim[node], val[node] = d, tp[m, d]
            c = 2 * node + 1
            start[c], end[c], start[c + 1], end[c + 1] = lo, m, m, hi
            live[c] = live[c + 1] = True
    return tp, perm, dim, val, start, end, depth


@njit(cache=True, nogil=True, inline="always")
def _descend(dim, val, node, lb, bound, q0, q1, q2, s_node, s_lb, sp):
    """From ``node`` (whose points are at least ``sqrt(lb)`` from the query) down to the query's leaf, pushing
    each far child whose splitting plane is nearer than ``sqrt(bound)`` (it may hold a nearer point: visited
    later, with that plane distance as its lower bound). Returns the leaf and the new stack size."""
    while dim[node] >= 0:
        d = dim[node]
        diff = (q0 if d == 0 else (q1 if d == 1 else q2)) - val[node]
        near = 2 * node + 1 + (diff >= 0)
        dd = diff * diff
        if dd < bound:
            s_node[sp] = 4 * node + 3 - near
            s_lb[sp] = max(dd, lb)
            sp += 1
        node = near
    return node, sp


@njit(parallel=True, cache=True, nogil=True)
def query1(tp, perm, dim, val, start, end, depth, q, max_d2, out_d2, out_j):
    """Nearest neighbour of each row of ``q`` (M, 3): fills ``out_d2`` (M,) with its squared distance and
    ``out_j`` (M,) with its index (``inf`` and N where nothing lies strictly within ``sqrt(max_d2)``)."""
    m, n = q.shape[0], tp.shape[0]
    for c in prange((m + _CHUNK - 1) // _CHUNK):
        s_node = np.empty(depth + 1, np.int64)
        s_lb = np.empty(depth + 1)
        for i in range(c * _CHUNK, min(m, (c + 1) * _CHUNK)):
            q0, q1, q2 = q[i, 0], q[i, 1], q[i, 2]
            best, row = max_d2, -1
            s_node[0], s_lb[0], sp = 0, 0.0, 1
            while sp > 0:
                sp -= 1
                lb = s_lb[sp]
                if lb >= best:
                    continue
                node, sp = _descend(dim, val, s_node[sp], lb, best, q0, q1, q2, s_node, s_lb, sp)
                for r in range(start[node], end[node]):
                    e0, e1, e2 = tp[r, 0] - q0, tp[r, 1] - q1, tp[r, 2] - q2
                    d2 = e0 * e0 + e1 * e1 + e2 * e2
                    if d2 < best:
                        best, row = d2, r
            if row >= 0:
                out_d2[i], out_j[i] = best, perm[row]
            else:
                out_d2[i], out_j[i] = np.inf, n


@njit(cache=True, nogil=True, inline="always")
def _k_nearest(tp, dim, val, start, end, q0, q1, q2, k, max_d2, s_node, s_lb, bd, br):
    """The ``k`` nearest rows of ``tp`` to ``(q0, q1, q2)`` strictly within ``sqrt(max_d2)``, nearest first, into
    ``bd`` (squared distances) and ``br`` (rows of ``tp``); returns how many were found. Ties keep the order in
    which the search met them. While fewer than ``k`` are held, a new one is inserted from the end of those
    held, not from the end of ``bd`` (the same sorted result, without shifting the empty slots)."""
    last = k - 1
    bd[last] = max_d2
    count = 0
    s_node[0], s_lb[0], sp = 0, 0.0, 1
    while sp > 0:
        sp -= 1
        lb = s_lb[sp]
        if lb >= bd[last]:
            continue
        node, sp = _descend(dim, val, s_node[sp], lb, bd[last], q0, q1, q2, s_node, s_lb, sp)
        for r in range(start[node], end[node]):
            e0, e1, e2 = tp[r, 0] - q0, tp[r, 1] - q1, tp[r, 2] - q2
            d2 = e0 * e0 + e1 * e1 + e2 * e2
            if d2 < bd[last]:  # insert, keeping bd[:count] sorted
                pos = count if count < k else last
                count = min(count + 1, k)
                while pos > 0 and bd[pos - 1] > d2:
                    bd[pos] = bd[pos - 1]
                    br[pos] = br[pos - 1]
                    pos -= 1
                bd[pos] = d2
                br[pos] = r
                if count < k:  # not full yet: the bound stays the search's own
                    bd[last] = max_d2
    return count


@njit(parallel=True, cache=True, nogil=True)
def query_k(tp, perm, dim, val, start, end, depth, q, k, max_d2, out_d2, out_j, leaf_rows):
    """The ``k`` nearest neighbours of each row of ``q`` (M, 3), nearest first: fills ``out_d2`` (M, k) with
    squared distances and ``out_j`` (M, k) with indices (``inf`` and N past the neighbours found strictly
    within ``sqrt(max_d2)``).

    ``leaf_rows=True`` (normal estimation over the tree's own points, ``q = tp[lo:hi]``): ``out_j`` gets the
    neighbours as rows of ``tp`` (leaf order) instead of the caller's indices, and ``out_d2`` is not written (it
    may be empty). One kernel for both uses, so a process loads one compiled search from numba's cache, not two.
    """
    m, n = q.shape[0], tp.shape[0]
    for c in prange((m + _CHUNK - 1) // _CHUNK):
        s_node = np.empty(depth + 1, np.int64)
        s_lb = np.empty(depth + 1)
        bd = np.empty(k)
        br = np.empty(k, np.int64)
        for i in range(c * _CHUNK, min(m, (c + 1) * _CHUNK)):
            count = _k_nearest(tp, dim, val, start, end, q[i, 0], q[i, 1], q[i, 2], k, max_d2, s_node, s_lb, bd, br)
            if leaf_rows:
                for a in range(k):
                    out_j[i, a] = br[a] if a < count else n
                continue
            for a in range(k):
                if a < count:
                    out_d2[i, a], out_j[i, a] = bd[a], perm[br[a]]
                else:
                    out_d2[i, a], out_j[i, a] = np.inf, n


@njit(parallel=True, cache=True, nogil=True)
def query_rows(tp, perm, dim, val, start, end, depth, src, T, rows, k, max_d2, out_j, out_lower, out_d2):
    """In place, for the rows ``rows`` of the moved points ``T src`` (``src`` (M, 3), ``T`` (4, 4); every row when
    ``rows`` is empty; the points are moved here, never stored), the nearest neighbour strictly within
    ``sqrt(max_d2)`` into ``out_j`` (M,) (the caller's index, N for none) and ``out_d2`` (M,) (its squared
    distance, ``inf`` for none); with ``k = 2`` also ``out_lower`` (M,): the distance to the second nearest, or
    ``sqrt(max_d2)`` when there is none, rounded down to ``out_lower``'s precision (float32 allowed: it stays a
    lower bound on the distance to every other point, the certificate of
    :class:`rbot_registration.icp_plane.PlaneMatcher`). Other rows are left as they are. The buffers are the
    caller's, reused from one ICP iteration to the next: no per-call arrays."""
    n = tp.shape[0]
    every = rows.size == 0
    m = src.shape[0] if every else rows.size
    bound = np.sqrt(max_d2)
    for c in prange((m + _CHUNK - 1) // _CHUNK):
        s_node = np.empty(depth + 1, np.int64)
        s_lb = np.empty(depth + 1)
        bd = np.empty(k)
        br = np.empty(k, np.int64)
        for a in range(c * _CHUNK, min(m, (c + 1) * _CHUNK)):
            i = a if every else rows[a]
            s0, s1, s2 = src[i, 0], src[i, 1], src[i, 2]
            q0 = T[0, 0] * s0 + T[0, 1] * s1 + T[0, 2] * s2 + T[0, 3]
            q1 = T[1, 0] * s0 + T[1, 1] * s1 + T[1, 2] * s2 + T[1, 3]
            q2 = T[2, 0] * s0 + T[2, 1] * s1 + T[2, 2] * s2 + T[2, 3]
            count = _k_nearest(tp, dim, val, start, end, q0, q1, q2, k, max_d2, s_node, s_lb, bd, br)
            if count >= 1:
                out_j[i], out_d2[i] = perm[br[0]], bd[0]
            else:
                out_j[i], out_d2[i] = n, np.inf
            if k == 2:  # 2.5e-7 below: float32's rounding (2^-24 relative) cannot lift it above the bound
                out_lower[i] = (np.sqrt(bd[1]) if count == 2 else bound) * (1.0 - 2.5e-7)
