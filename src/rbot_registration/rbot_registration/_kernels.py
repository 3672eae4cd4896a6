"""Every numba-compiled loop of the registration core, behind the one ``import numba`` guard.

Each ``<name>_loop`` below is plain Python over arrays; with numba installed it is compiled once per machine
(``cache=True``) and published as ``<name>``, else ``<name>`` is None and the caller runs its numpy twin,
which computes the same sums (``tests/registration`` switches these off and holds the twins to the compiled
answers). Callers look the compiled name up on this module at call time (``_kernels.plane_rows``), so a test
can switch one off with ``monkeypatch.setattr``. The compiled kd-tree lives in :mod:`._kdtree_numba`, which is
imported only when :data:`numba` is not None.

``python -m rbot_registration.warmup`` compiles all of them into numba's cache at setup.
"""
from __future__ import annotations

import math
import types

import numpy as np

from ._numba_start import import_numba

numba = import_numba()  # None without numba; imported without a scipy.linalg import (_numba_start)

__all__ = ["numba", "transform_points", "gather_matches", "plane_rows", "cross_covariance", "plane_normal_equations",
           "certify", "normals", "voxel_groups", "cell_scores"]

prange = numba.prange if numba is not None else range


def transform_points_loop(src, T, out):
    """``out = R src + t`` row by row (one pass, no (N, 4) product)."""
    for i in range(src.shape[0]):
        x, y, z = src[i, 0], src[i, 1], src[i, 2]
        for a in range(3):
            out[i, a] = T[a, 0] * x + T[a, 1] * y + T[a, 2] * z + T[a, 3]


def gather_matches_loop(idx, d2, n, points):
    """The found neighbours (``idx < n``) in one pass: their source rows, target indices, squared distances
    and (k, 3) target points, in source order."""
    m = idx.size
    k = 0
    for i in range(m):
        if idx[i] < n:
            k += 1
    sel = np.empty(k, dtype=np.int64)
    feature = np.empty(k, dtype=np.int64)
    d2k = np.empty(k)
    q = np.empty((k, 3))
    k = 0
    for i in range(m):
        j = idx[i]
        if j < n:
            sel[k] = i
            feature[k] = j
            d2k[k] = d2[i]
            q[k, 0], q[k, 1], q[k, 2] = points[j, 0], points[j, 1], points[j, 2]
            k += 1
    return sel, feature, d2k, q


def plane_rows_loop(P, feature, sel, normals, points, with_q):
    """Point-to-plane work rows of the matches in one pass: ``rows`` (9, n) = [p - q; n; q] (the layout of
    :mod:`rbot_registration.matching`; (6, n) without the target points ``q`` unless ``with_q``), ``pT`` (3, n)
    the moved source points, ``r`` (n,) = n · (p - q). ``normals`` and ``points`` are the target's (M, 3);
    ``sel`` the source rows of the matches, or empty for all of them in order. The same numbers as the numpy
    twin (gather, difference, dot in axis order)."""
    m = feature.size
    rows = np.empty((9 if with_q else 6, m))
    pT = np.empty((3, m))
    r = np.empty(m)
    all_rows = sel.size == 0
    for i in range(m):
        s = i if all_rows else sel[i]
        j = feature[i]
        acc = 0.0
        for a in range(3):
            nv = normals[j, a]
            q = points[j, a]
            p = P[s, a]
            e = p - q
            rows[a, i] = e
            rows[a + 3, i] = nv
            if with_q:
                rows[a + 6, i] = q
            pT[a, i] = p
            acc += e * nv
        r[i] = acc
    return rows, pT, r


def cross_covariance_loop(src, sel, q):
    """Centroids ``p̄``, ``q̄`` and ``C = Σ (pᵢ - p̄)(qᵢ - q̄)ᵀ`` of the matched source rows ``src[sel]`` (all
    rows, in order, when ``sel`` is empty) and their matches ``q``, in two passes, centred in the second, so
    no cancellation for clouds far from the origin."""
    m = q.shape[0]
    all_rows = sel.size == 0
    pc = np.zeros(3)
    qc = np.zeros(3)
    for i in range(m):
        s = i if all_rows else sel[i]
        for a in range(3):
            pc[a] += src[s, a]
            qc[a] += q[i, a]
    pc /= m
    qc /= m
    C = np.zeros((3, 3))
    for i in range(m):
        s = i if all_rows else sel[i]
        p0, p1, p2 = src[s, 0] - pc[0], src[s, 1] - pc[1], src[s, 2] - pc[2]
        for b in range(3):
            qb = q[i, b] - qc[b]
            C[0, b] += p0 * qb
            C[1, b] += p1 * qb
            C[2, b] += p2 * qb
    return pc, qc, C


def plane_normal_equations_loop(pT, rows, r):
    """The point-to-plane normal equations of :func:`rbot_registration.solvers.gauss_newton_step` with unit
    weights, in two passes: the centroid ``c`` of the (3, n) points ``pT``, then ``H = Σ J Jᵀ`` and
    ``g = Σ J r`` with ``J = [(p - c) × n; n]`` (twist order ``[ω; v]``; normals in ``rows[3:6]``)."""
    m = pT.shape[1]
    c0 = c1 = c2 = 0.0
    for i in range(m):
        c0 += pT[0, i]
        c1 += pT[1, i]
        c2 += pT[2, i]
    c0, c1, c2 = c0 / m, c1 / m, c2 / m
    H = np.zeros((6, 6))
    g = np.zeros(6)
    J = np.empty(6)
    for i in range(m):
        n0, n1, n2 = rows[3, i], rows[4, i], rows[5, i]
        x0, x1, x2 = pT[0, i] - c0, pT[1, i] - c1, pT[2, i] - c2
        J[0], J[1], J[2] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
        J[3], J[4], J[5] = n0, n1, n2
        ri = r[i]
        for a in range(6):
            g[a] += J[a] * ri
            for b in range(a, 6):
                H[a, b] += J[a] * J[b]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    c = np.empty(3)
    c[0], c[1], c[2] = c0, c1, c2
    return c, H, g


def certify_loop(p, prev, j, lower, points, n, max_distance):
    """The certificate of :class:`TrackedNearest` in one pass: lowers
    ``lower`` in place by each point's motion since ``prev``, and returns the squared distance of each point
    to its kept neighbour ``j`` (``inf`` for a miss, ``j == n``) and the rows whose certificate fails."""
    m = p.shape[0]
    d2 = np.empty(m)
    redo = np.empty(m, dtype=np.int64)
    k = 0
    for i in range(m):
        s0, s1, s2 = p[i, 0] - prev[i, 0], p[i, 1] - prev[i, 1], p[i, 2] - prev[i, 2]
        lo = lower[i] - np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        lower[i] = lo
        ji = j[i]
        if ji < n:
            e0, e1, e2 = p[i, 0] - points[ji, 0], p[i, 1] - points[ji, 1], p[i, 2] - points[ji, 2]
            dd = e0 * e0 + e1 * e1 + e2 * e2
            d2[i] = dd
            ok = lo > 0.0 and dd < lo * lo
        else:
            d2[i] = np.inf
            ok = lo > max_distance
        if not ok:
            redo[k] = i
            k += 1
    return d2, redo[:k]


def normals_loop(pts, idx, n, normals, curvature):
    """Normals of a chunk in one pass (parallel over rows): for row ``i``, the neighbours
    ``idx[i]`` (entries ``n`` are misses), their mean and scatter matrix (two passes, centred in the second),
    and its smallest eigenpair by the closed form of :func:`smallest_eigenpairs` (same formulas, per matrix).
    Writes ``normals[i]`` (NaN where fewer than 3 neighbours or no unique normal) and ``curvature[i]``."""
    m, k = idx.shape
    for i in prange(m):
        c = 0
        s0 = s1 = s2 = 0.0
        for a in range(k):
            j = idx[i, a]
            if j < n:
                s0 += pts[j, 0]
                s1 += pts[j, 1]
                s2 += pts[j, 2]
                c += 1
        normals[i, 0] = normals[i, 1] = normals[i, 2] = curvature[i] = np.nan
        if c < 3:
            continue
        m0, m1, m2 = s0 / c, s1 / c, s2 / c
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        for a in range(k):
            j = idx[i, a]
            if j < n:
                d0, d1, d2 = pts[j, 0] - m0, pts[j, 1] - m1, pts[j, 2] - m2
                a00 += d0 * d0
                a01 += d0 * d1
                a02 += d0 * d2
                a11 += d1 * d1
                a12 += d1 * d2
                a22 += d2 * d2
        q = (a00 + a11 + a22) / 3.0
        b00, b11, b22 = a00 - q, a11 - q, a22 - q
        p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
        p = math.sqrt(p2)
        if not p > 0.0:
            continue
        det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
        r = min(1.0, max(-1.0, det / (2.0 * p2 * p)))
        phi = math.acos(r) / 3.0
        lam = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
        mid = q + 2.0 * p * math.cos(phi - 2.0 * math.pi / 3.0)
        if not mid - lam > 1e-12 * max(abs(q) * 3.0, 2.2250738585072014e-308):
            continue
        # rows of A - lam I; the eigenvector is their largest cross product
        r00, r11, r22 = a00 - lam, a11 - lam, a22 - lam
        x0, x1, x2 = a01 * a12 - a02 * r11, a02 * a01 - r00 * a12, r00 * r11 - a01 * a01  # row0 x row1
        y0, y1, y2 = a01 * r22 - a02 * a12, a02 * a02 - r00 * r22, r00 * a12 - a01 * a02  # row0 x row2
        z0, z1, z2 = r11 * r22 - a12 * a12, a12 * a02 - a01 * r22, a01 * a12 - r11 * a02  # row1 x row2
        nx, ny, nz = x0 * x0 + x1 * x1 + x2 * x2, y0 * y0 + y1 * y1 + y2 * y2, z0 * z0 + z1 * z1 + z2 * z2
        if nx >= ny and nx >= nz:
            v0, v1, v2, size = x0, x1, x2, nx
        elif ny >= nz:
            v0, v1, v2, size = y0, y1, y2, ny
        else:
            v0, v1, v2, size = z0, z1, z2, nz
        if not size > 0.0:
            continue
        size = math.sqrt(size)
        normals[i, 0], normals[i, 1], normals[i, 2] = v0 / size, v1 / size, v2 / size
        curvature[i] = lam / (a00 + a11 + a22)


def voxel_groups_loop(arr, origin, voxel_size, dims):
    """The voxel grouping in one pass: integer cell of each point,
    its voxel found in an open-addressing hash table of the packed cell keys, then the voxels numbered in key
    order and the centroids summed point by point (the same sums in the same order as ``np.bincount``)."""
    n = arr.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = size - 1
    table_key = np.full(size, -1, dtype=np.int64)
    table_id = np.empty(size, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    unique_keys = np.empty(n, dtype=np.int64)
    m = 0
    last_key, last_id = np.int64(-1), np.int64(0)
    for i in range(n):
        c0 = np.int64((arr[i, 0] - origin[0]) / voxel_size)
        c1 = np.int64((arr[i, 1] - origin[1]) / voxel_size)
        c2 = np.int64((arr[i, 2] - origin[2]) / voxel_size)
        key = (c0 * dims[1] + c1) * dims[2] + c2
        if key == last_key:  # neighbours in a scan share voxels: skip the table
            first[i] = last_id
            continue
        h = (key * np.int64(-7046029254386353131)) >> np.int64(20)  # Fibonacci hashing
        slot = h & mask
        while table_key[slot] != -1 and table_key[slot] != key:
            slot = (slot + 1) & mask
        if table_key[slot] == -1:
            table_key[slot] = key
            table_id[slot] = m
            unique_keys[m] = key
            m += 1
        last_key, last_id = key, table_id[slot]
        first[i] = last_id
    order = np.argsort(unique_keys[:m])
    rank = np.empty(m, dtype=np.int64)
    for j in range(m):
        rank[order[j]] = j
    inverse = np.empty(n, dtype=np.int64)
    sums = np.zeros((m, 3))
    counts = np.zeros(m)
    for i in range(n):
        v = rank[first[i]]
        inverse[i] = v
        sums[v, 0] += arr[i, 0]
        sums[v, 1] += arr[i, 1]
        sums[v, 2] += arr[i, 2]
        counts[v] += 1.0
    for j in range(m):
        sums[j, 0] /= counts[j]
        sums[j, 1] /= counts[j]
        sums[j, 2] /= counts[j]
    return sums, inverse



def cell_scores_loop(p, cell, J, wr):
    """The scores ``J[:, i] · wr[i]`` summed per cubic cell ``floor(p[i] / cell)`` (the clusters of
    :func:`rbot_registration.quality._sandwich`) in one pass, the cells found in an open-addressing hash table
    of their integer coordinates that doubles when half full: no per-match array at all. Returns
    ``(clusters, 6)`` in order of first appearance (the order of the clusters does not change ``Σ g gᵀ``)."""
    cap = 1024
    keys = np.empty((cap, 3), dtype=np.int64)
    used = np.zeros(cap, dtype=np.bool_)
    ids = np.empty(cap, dtype=np.int64)
    out = np.zeros((cap // 2, 6))
    m = 0
    for i in range(wr.size):
        k0 = np.int64(math.floor(p[i, 0] / cell))
        k1 = np.int64(math.floor(p[i, 1] / cell))
        k2 = np.int64(math.floor(p[i, 2] / cell))
        h = ((k0 * np.int64(73856093)) ^ (k1 * np.int64(19349663)) ^ (k2 * np.int64(83492791))) & (cap - 1)
        while used[h] and not (keys[h, 0] == k0 and keys[h, 1] == k1 and keys[h, 2] == k2):
            h = (h + 1) & (cap - 1)
        if not used[h]:
            used[h] = True
            keys[h, 0], keys[h, 1], keys[h, 2] = k0, k1, k2
            ids[h] = m
            m += 1
            if 2 * m > cap:  # grow: rehash into a table twice the size
                cap *= 2
                nkeys = np.empty((cap, 3), dtype=np.int64)
                nused = np.zeros(cap, dtype=np.bool_)
                nids = np.empty(cap, dtype=np.int64)
                for s in range(cap // 2):
                    if used[s]:
                        g = ((keys[s, 0] * np.int64(73856093)) ^ (keys[s, 1] * np.int64(19349663))
                             ^ (keys[s, 2] * np.int64(83492791))) & (cap - 1)
                        while nused[g]:
                            g = (g + 1) & (cap - 1)
                        nused[g] = True
                        nkeys[g, 0], nkeys[g, 1], nkeys[g, 2] = keys[s, 0], keys[s, 1], keys[s, 2]
                        nids[g] = ids[s]
                keys, used, ids = nkeys, nused, nids
                grown = np.zeros((cap // 2, 6))
                grown[: out.shape[0]] = out
                out = grown
                h = ((k0 * np.int64(73856093)) ^ (k1 * np.int64(19349663)) ^ (k2 * np.int64(83492791))) & (cap - 1)
                while not (keys[h, 0] == k0 and keys[h, 1] == k1 and keys[h, 2] == k2):
                    h = (h + 1) & (cap - 1)
        c = ids[h]
        for a in range(6):
            out[c, a] += J[a, i] * wr[i]
    return out[:m]


def compiled(loop, parallel: bool = False, variant: str = ""):
    """``loop`` compiled by numba (cached on disk), or None without numba. A second compilation of the same loop
    with other options needs its own ``variant`` name: numba's cache files are named after the function's
    qualified name and first line alone, so a serial and a parallel build of one loop would share one file, and
    each process would load whichever build wrote it last, possibly for the other's signature (seen: the
    projective tracker's serial association ran the parallel build's code after setup's warm-up, and stopped
    converging)."""
    if numba is None:
        return None
    if variant:
        loop = types.FunctionType(loop.__code__, loop.__globals__, f"{loop.__name__}_{variant}", loop.__defaults__,
                                  loop.__closure__)
        loop.__qualname__ = loop.__name__
    return numba.njit(cache=True, nogil=True, parallel=parallel)(loop)


transform_points = compiled(transform_points_loop)
gather_matches = compiled(gather_matches_loop)
plane_rows = compiled(plane_rows_loop)
cross_covariance = compiled(cross_covariance_loop)
plane_normal_equations = compiled(plane_normal_equations_loop)
certify = compiled(certify_loop)
normals = compiled(normals_loop, parallel=True)
voxel_groups = compiled(voxel_groups_loop)
cell_scores = compiled(cell_scores_loop)
