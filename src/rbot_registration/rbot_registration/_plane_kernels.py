"""The compiled loops of :mod:`rbot_registration.icp_plane`: kd-tree point-to-plane ICP without per-match arrays.

Each loop reads the matches straight from the matcher's per-source-point buffers (``j``: nearest target index,
``n`` for none; ``d2``: its squared distance), moves each source point by ``T`` where it reads it (no (N, 3) moved
copy is stored), reads the target's points and normals, and keeps a match when
``j < n``, ``d2 <= gate2`` and its normal is usable (finite, non-zero): the rule of
:func:`rbot_registration.matching.match` for point-to-plane without a kernel, trimming or noise model. Nothing
of size n (matches) is allocated: the sums of the normal equations and of the quality figures are made in the
loop. ``tests/registration/test_icp_plane.py`` holds them to the array path of :mod:`.matching`,
:mod:`.solvers` and :mod:`.quality` (whose numpy twins are held to Open3D and finite differences).

Compiled with numba when it is installed (``compiled``; :mod:`.icp_plane` is used only then), else None.
"""
from __future__ import annotations

import math

import numpy as np

from ._kernels import compiled

__all__ = ["certify_moved", "plane_system", "plane_quality_sums", "plane_cell_scores"]


def certify_moved_loop(src, T, D, j, lower, d2, points, n, max_distance, redo):
    """The certificate of :class:`rbot_registration.kdtree.TrackedNearest` when the points move rigidly: each
    source point ``src[i]`` moved from ``T_prev src[i]`` to ``T src[i]``, so its motion is ``|D src[i] + D[:, 3]|``
    with ``D = (T - T_prev)[:3]`` (3, 4), and neither position is stored. Lowers ``lower`` by the motion (and by a
    rounding margin; stored rounded down, so a float32 ``lower`` stays a lower bound), writes ``d2[i]`` (the squared
    distance to the kept neighbour ``j[i]``, ``inf`` for a miss) and the rows whose certificate fails into
    ``redo``; returns their count."""
    k = 0
    for i in range(src.shape[0]):
        s0, s1, s2 = src[i, 0], src[i, 1], src[i, 2]
        m0 = D[0, 0] * s0 + D[0, 1] * s1 + D[0, 2] * s2 + D[0, 3]
        m1 = D[1, 0] * s0 + D[1, 1] * s1 + D[1, 2] * s2 + D[1, 3]
        m2 = D[2, 0] * s0 + D[2, 1] * s1 + D[2, 2] * s2 + D[2, 3]
        p0, p1, p2 = _moved(src, T, i)
        # the motion is computed, not read off the two positions: allow for rounding at the points' magnitude
        slack = 1e-12 + 1e-14 * (abs(p0) + abs(p1) + abs(p2) + abs(s0) + abs(s1) + abs(s2))
        lo = lower[i] - math.sqrt(m0 * m0 + m1 * m1 + m2 * m2) - slack
        lower[i] = lo - abs(lo) * 2.5e-7  # float32's rounding (2^-24 relative) cannot lift it above lo
        ji = j[i]
        if ji < n:
            e0, e1, e2 = p0 - points[ji, 0], p1 - points[ji, 1], p2 - points[ji, 2]
            dd = e0 * e0 + e1 * e1 + e2 * e2
            d2[i] = dd
            ok = lo > 0.0 and dd < lo * lo
        else:
            d2[i] = np.inf
            ok = lo > max_distance
        if not ok:
            redo[k] = i
            k += 1
    return k


def _moved(src, T, i):
    """``T src[i]``: the moved source point, made where it is read (the same sums as ``transform_points``)."""
    s0, s1, s2 = src[i, 0], src[i, 1], src[i, 2]
    return (T[0, 0] * s0 + T[0, 1] * s1 + T[0, 2] * s2 + T[0, 3], T[1, 0] * s0 + T[1, 1] * s1 + T[1, 2] * s2 + T[1, 3],
            T[2, 0] * s0 + T[2, 1] * s1 + T[2, 2] * s2 + T[2, 3])


def _usable(normals, jj):
    """A target normal point-to-plane can use: finite and not zero."""
    a, b, c = normals[jj, 0], normals[jj, 1], normals[jj, 2]
    return math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and abs(a) + abs(b) + abs(c) > 0.0


def _matched(src, T, j, d2, n, gate2, normals, points, i):
    """``(kept, p, n, r)`` of source row ``i``: kept by the module docstring's rule; then ``p = T src[i]``, its
    target normal and the point-to-plane residual ``r = n · (p - q)`` (float64; zeros when not kept)."""
    jj = j[i]
    if not (jj < n and d2[i] <= gate2 and _usable(normals, jj)):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    n0, n1, n2 = float(normals[jj, 0]), float(normals[jj, 1]), float(normals[jj, 2])
    p0, p1, p2 = _moved(src, T, i)
    ri = (p0 - points[jj, 0]) * n0 + (p1 - points[jj, 1]) * n1 + (p2 - points[jj, 2]) * n2
    return True, p0, p1, p2, n0, n1, n2, float(ri)


def plane_system_loop(src, T, j, d2, n, gate2, normals, points):
    """The point-to-plane normal equations of the matches in one pass, about the first matched point ``ref``:
    ``H' = Σ J' J'ᵀ`` and ``g' = Σ J' r`` with ``J' = [(p - ref) × n; n]`` and ``r = n · (p - q)``. Returns
    ``(ref, sx, H', g', stats)``: ``sx = Σ (p - ref)`` and ``stats = [matches, Σ r², Σ d2]``.
    :func:`rbot_registration.icp_plane.about_centroid` moves them to the centroid, where the array path
    (:func:`rbot_registration._kernels.plane_normal_equations_loop`) makes them in two passes: the same sums, each
    target point and normal read once instead of twice."""
    H = np.zeros((6, 6))
    g = np.zeros(6)
    stats = np.zeros(3)
    ref = np.zeros(3)
    sx = np.zeros(3)
    J = np.empty(6)
    count = 0
    r2 = dd2 = 0.0
    f0 = f1 = f2 = 0.0
    for i in range(src.shape[0]):
        kept, p0, p1, p2, n0, n1, n2, ri = _matched(src, T, j, d2, n, gate2, normals, points, i)
        if not kept:
            continue
        if count == 0:
            f0, f1, f2 = p0, p1, p2
        x0, x1, x2 = p0 - f0, p1 - f1, p2 - f2
        J[0], J[1], J[2] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
        J[3], J[4], J[5] = n0, n1, n2
        for a in range(6):
            g[a] += J[a] * ri
            for b in range(a, 6):
                H[a, b] += J[a] * J[b]
        sx[0] += x0
        sx[1] += x1
        sx[2] += x2
        r2 += ri * ri
        dd2 += d2[i]
        count += 1
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    ref[0], ref[1], ref[2] = f0, f1, f2
    stats[0], stats[1], stats[2] = count, r2, dd2
    return ref, sx, H, g, stats


def plane_quality_sums_loop(src, T, j, d2, n, gate2, normals, points):
    """The sums :func:`rbot_registration.quality.quality` makes of point-to-plane matches, without their arrays:
    ``H = Σ J Jᵀ`` and ``B = Σ (J r)(J r)ᵀ`` with ``J = [p × n; n]`` about the target origin, and ``sums`` =
    ``[matches, Σ r², Σ d2, Σ |p - ref|², Σ p (3), ref (3)]``, ``ref`` the first matched point."""
    H = np.zeros((6, 6))
    B = np.zeros((6, 6))
    sums = np.zeros(10)
    J = np.empty(6)
    first = True
    f0 = f1 = f2 = 0.0
    for i in range(src.shape[0]):
        kept, p0, p1, p2, n0, n1, n2, ri = _matched(src, T, j, d2, n, gate2, normals, points, i)
        if not kept:
            continue
        if first:
            f0, f1, f2, first = p0, p1, p2, False
        J[0], J[1], J[2] = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0
        J[3], J[4], J[5] = n0, n1, n2
        for a in range(6):
            for b in range(a, 6):
                H[a, b] += J[a] * J[b]
                B[a, b] += J[a] * J[b] * ri * ri
        e0, e1, e2 = p0 - f0, p1 - f1, p2 - f2
        sums[0] += 1.0
        sums[1] += ri * ri
        sums[2] += d2[i]
        sums[3] += e0 * e0 + e1 * e1 + e2 * e2
        sums[4] += p0
        sums[5] += p1
        sums[6] += p2
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
            B[a, b] = B[b, a]
    sums[7], sums[8], sums[9] = f0, f1, f2
    return H, B, sums


def _cell_slot(keys, used, cap, k0, k1, k2):
    """The slot of cell ``(k0, k1, k2)`` in the open-addressing table ``keys``/``used`` of size ``cap`` (a power of
    two): where it is, or the empty slot where it goes."""
    h = ((k0 * np.int64(73856093)) ^ (k1 * np.int64(19349663)) ^ (k2 * np.int64(83492791))) & (cap - 1)
    while used[h] and not (keys[h, 0] == k0 and keys[h, 1] == k1 and keys[h, 2] == k2):
        h = (h + 1) & (cap - 1)
    return h


def plane_cell_scores_loop(src, T, j, d2, n, gate2, normals, points, cell):
    """The scores ``J r`` (``J = [p × n; n]``) of the matches summed per cubic cell ``floor(p / cell)``, in order of
    the cells' first appearance: :func:`rbot_registration._kernels.cell_scores_loop` of the array path, with each
    match's ``J r`` made in the loop. Returns ``(cells, 6)``."""
    cap = 1024
    keys = np.empty((cap, 3), dtype=np.int64)
    used = np.zeros(cap, dtype=np.bool_)
    ids = np.empty(cap, dtype=np.int64)
    out = np.zeros((cap // 2, 6))
    m = 0
    for i in range(src.shape[0]):
        jj = j[i]
        if not (jj < n and d2[i] <= gate2 and _usable(normals, jj)):
            continue
        p0, p1, p2 = _moved(src, T, i)
        k0, k1, k2 = np.int64(math.floor(p0 / cell)), np.int64(math.floor(p1 / cell)), np.int64(math.floor(p2 / cell))
        h = _cell_slot(keys, used, cap, k0, k1, k2)
        if not used[h]:
            used[h] = True
            keys[h, 0], keys[h, 1], keys[h, 2] = k0, k1, k2
            ids[h] = m
            m += 1
            if 2 * m > cap:  # half full: rehash into a table twice the size
                cap *= 2
                nkeys = np.empty((cap, 3), dtype=np.int64)
                nused = np.zeros(cap, dtype=np.bool_)
                nids = np.empty(cap, dtype=np.int64)
                for s in range(cap // 2):
                    if used[s]:
                        g = _cell_slot(nkeys, nused, cap, keys[s, 0], keys[s, 1], keys[s, 2])
                        nused[g] = True
                        nkeys[g, 0], nkeys[g, 1], nkeys[g, 2] = keys[s, 0], keys[s, 1], keys[s, 2]
                        nids[g] = ids[s]
                keys, used, ids = nkeys, nused, nids
                grown = np.zeros((cap // 2, 6))
                grown[: out.shape[0]] = out
                out = grown
                h = _cell_slot(keys, used, cap, k0, k1, k2)
        n0, n1, n2 = normals[jj, 0], normals[jj, 1], normals[jj, 2]
        ri = (p0 - points[jj, 0]) * n0 + (p1 - points[jj, 1]) * n1 + (p2 - points[jj, 2]) * n2
        c = ids[h]
        out[c, 0] += (p1 * n2 - p2 * n1) * ri
        out[c, 1] += (p2 * n0 - p0 * n2) * ri
        out[c, 2] += (p0 * n1 - p1 * n0) * ri
        out[c, 3] += n0 * ri
        out[c, 4] += n1 * ri
        out[c, 5] += n2 * ri
    return out[:m]


_moved = compiled(_moved) or _moved  # called from the loops below: compiled first
_usable = compiled(_usable) or _usable
_matched = compiled(_matched) or _matched
_cell_slot = compiled(_cell_slot) or _cell_slot
certify_moved = compiled(certify_moved_loop)
plane_system = compiled(plane_system_loop)
plane_quality_sums = compiled(plane_quality_sums_loop)
plane_cell_scores = compiled(plane_cell_scores_loop)
