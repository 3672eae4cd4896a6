"""The compiled loops of projective data association (:mod:`rbot_registration.projective`), behind
:mod:`._kernels`' one ``import numba`` guard; ``<name>_loop`` is plain Python, ``<name>`` its compiled form (None
without numba: :mod:`.projective` then runs the same loops uncompiled, which is correct and slow).

Pinhole projection of a camera-frame point ``(x, y, z)``, ``z > 0``: pixel ``(u, v) = (fx x / z + cx,
fy y / z + cy)`` rounded to the nearest integer; image index ``v · width + u``.
"""
from __future__ import annotations

import numpy as np

from ._kernels import compiled, prange

__all__ = ["splat", "associate", "associate_serial"]


def splat_loop(points, T, fx, fy, cx, cy, width, height, depth, index, image):
    """Render the model ``points`` (M, 3) into the camera ``T`` (4, 4, camera ← model): for each pixel the nearest
    model point in front of the camera (a z-buffer: ``depth`` (H·W,) and ``index`` (H·W,), set here to inf and
    -1 first), and in ``image`` (H·W, 3) that point itself where ``index >= 0`` (the rendered model points in pixel
    order: the association then reads neighbouring pixels from neighbouring memory; written as each point is
    read, rather than gathered afterwards). Serial: two points may fall in one pixel."""
    depth[:] = np.inf
    index[:] = -1
    for j in range(points.shape[0]):
        p0, p1, p2 = points[j, 0], points[j, 1], points[j, 2]
        z = T[2, 0] * p0 + T[2, 1] * p1 + T[2, 2] * p2 + T[2, 3]
        if not z > 0.0:
            continue
        x = T[0, 0] * p0 + T[0, 1] * p1 + T[0, 2] * p2 + T[0, 3]
        y = T[1, 0] * p0 + T[1, 1] * p1 + T[1, 2] * p2 + T[1, 3]
        u = int(np.floor(fx * x / z + cx + 0.5))
        v = int(np.floor(fy * y / z + cy + 0.5))
        if 0 <= u < width and 0 <= v < height:
            k = v * width + u
            if z < depth[k]:
                depth[k] = z
                index[k] = j
                image[k, 0], image[k, 1], image[k, 2] = p0, p1, p2


def associate_loop(src, T, Tr, fx, fy, cx, cy, width, height, index, image, normals, gate2, radius, c, chunks,
                   feature, dist2):
    """Projective association and the point-to-plane normal equations in one pass.

    For each scan point ``p`` (``src`` (n, 3), scan frame): ``p_m = T p`` (model frame), ``p_r = Tr p`` (the
    frame the model was rendered in); the candidates are the model points rendered at the pixels within
    ``radius`` of ``p_r``'s projection; the match is the nearest of them to ``p_m`` within ``√gate2`` with a finite
    normal. Sums over the matches ``H = Σ J Jᵀ``, ``g = Σ J r`` with ``J = [(p_m − c) × n; n]``,
    ``r = n · (p_m − q)`` (twist ``[ω; v]``), and the count, ``Σ r²`` and ``Σ |p_m − q|²``. ``image`` holds the
    rendered model points by pixel (:func:`splat_loop`), ``normals`` (M, 3) the model's. When ``feature`` and
    ``dist2`` are (n,), they get each match (M for none) and its squared distance ``|p_m − q|²`` (0 for none).
    Parallel over ``chunks`` parts."""
    n = src.shape[0]
    M = normals.shape[0]
    keep = feature.shape[0] == n and dist2.shape[0] == n
    Hs = np.zeros((chunks, 6, 6))
    gs = np.zeros((chunks, 6))
    sums = np.zeros((chunks, 3))
    size = (n + chunks - 1) // chunks
    for ch in prange(chunks):
        J = np.empty(6)
        for i in range(ch * size, min(n, (ch + 1) * size)):
            s0, s1, s2 = src[i, 0], src[i, 1], src[i, 2]
            best = -1
            z = Tr[2, 0] * s0 + Tr[2, 1] * s1 + Tr[2, 2] * s2 + Tr[2, 3]
            if z > 0.0:
                x = Tr[0, 0] * s0 + Tr[0, 1] * s1 + Tr[0, 2] * s2 + Tr[0, 3]
                y = Tr[1, 0] * s0 + Tr[1, 1] * s1 + Tr[1, 2] * s2 + Tr[1, 3]
                u = int(np.floor(fx * x / z + cx + 0.5))
                v = int(np.floor(fy * y / z + cy + 0.5))
                m0 = T[0, 0] * s0 + T[0, 1] * s1 + T[0, 2] * s2 + T[0, 3]
                m1 = T[1, 0] * s0 + T[1, 1] * s1 + T[1, 2] * s2 + T[1, 3]
                m2 = T[2, 0] * s0 + T[2, 1] * s1 + T[2, 2] * s2 + T[2, 3]
                bd = gate2
                for vv in range(max(v - radius, 0), min(v + radius + 1, height)):
                    for uu in range(max(u - radius, 0), min(u + radius + 1, width)):
                        px = vv * width + uu
                        if index[px] >= 0:
                            e0, e1, e2 = m0 - image[px, 0], m1 - image[px, 1], m2 - image[px, 2]
                            d = e0 * e0 + e1 * e1 + e2 * e2
                            if d < bd:
                                bd = d
                                best = px
            q0 = q1 = q2 = 0.0
            if best >= 0:
                q0, q1, q2 = image[best, 0], image[best, 1], image[best, 2]
                best = index[best]
                if not np.isfinite(normals[best, 0]):
                    best = -1
            e0, e1, e2 = m0 - q0, m1 - q1, m2 - q2
            if keep:
                feature[i] = best if best >= 0 else M
                dist2[i] = e0 * e0 + e1 * e1 + e2 * e2 if best >= 0 else 0.0
            if best < 0:
                continue
            n0, n1, n2 = normals[best, 0], normals[best, 1], normals[best, 2]
            r = n0 * e0 + n1 * e1 + n2 * e2
            x0, x1, x2 = m0 - c[0], m1 - c[1], m2 - c[2]
            J[0], J[1], J[2] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
            J[3], J[4], J[5] = n0, n1, n2
            for a in range(6):
                gs[ch, a] += J[a] * r
                for b in range(a, 6):
                    Hs[ch, a, b] += J[a] * J[b]
            sums[ch, 0] += 1.0
            sums[ch, 1] += r * r
            sums[ch, 2] += e0 * e0 + e1 * e1 + e2 * e2
    H = np.zeros((6, 6))
    g = np.zeros(6)
    tot = np.zeros(3)
    for ch in range(chunks):
        H += Hs[ch]
        g += gs[ch]
        tot += sums[ch]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g, tot


splat = compiled(splat_loop)
associate = compiled(associate_loop, parallel=True)
associate_serial = compiled(associate_loop, variant="serial")
