"""The compiled loops of GICP (:mod:`rbot_registration.gicp`), behind :mod:`._kernels`' one ``import numba`` guard.

As there, each ``<name>_loop`` is plain Python over arrays, published compiled as ``<name>`` (parallel) and
``<name>_serial`` (None without numba, then :mod:`.gicp` runs its numpy twins, which
``tests/registration/test_gicp.py`` holds to these); :mod:`.gicp` takes the serial one below
:data:`PARALLEL_FROM` matches.

The symmetric 3x3 information matrices ``M = C⁻¹`` are stored as rows of 6: ``[m00, m01, m02, m11, m12, m22]``.
"""
from __future__ import annotations

import math

import numpy as np

from ._kernels import compiled, prange

__all__ = ["gicp_terms", "gicp_system", "gicp_terms_serial", "gicp_system_serial"]

PARALLEL_FROM = 50_000  # matches; below, one thread finishes before a parallel region's start-up and barrier pay
# (on a loaded 2-core machine a barrier can wait a whole scheduler slice)


def gicp_terms_loop(P, R, src_normals, sel, feature, normals, points, eps, e, M, r2):
    """For match ``i`` (source row ``sel[i]``, target point ``feature[i]``): ``e[i] = P[s] − q``, the inverse of
    ``C = Σ_q + R Σ_p Rᵀ`` with ``Σ = I − (1 − eps) n nᵀ`` (a non-finite normal gives ``Σ = I``) into ``M[i]``, and
    ``r2[i] = eᵀ M e``. ``normals`` and ``points`` are the target's (M, 3). Parallel over matches."""
    a = 1.0 - eps
    for i in prange(sel.size):
        s = sel[i]
        j = feature[i]
        c00 = c11 = c22 = 2.0
        c01 = c02 = c12 = 0.0
        n0, n1, n2 = normals[j, 0], normals[j, 1], normals[j, 2]
        if math.isfinite(n0 + n1 + n2):
            c00 -= a * n0 * n0
            c01 -= a * n0 * n1
            c02 -= a * n0 * n2
            c11 -= a * n1 * n1
            c12 -= a * n1 * n2
            c22 -= a * n2 * n2
        u0, u1, u2 = src_normals[s, 0], src_normals[s, 1], src_normals[s, 2]
        if math.isfinite(u0 + u1 + u2):
            m0 = R[0, 0] * u0 + R[0, 1] * u1 + R[0, 2] * u2
            m1 = R[1, 0] * u0 + R[1, 1] * u1 + R[1, 2] * u2
            m2 = R[2, 0] * u0 + R[2, 1] * u1 + R[2, 2] * u2
            c00 -= a * m0 * m0
            c01 -= a * m0 * m1
            c02 -= a * m0 * m2
            c11 -= a * m1 * m1
            c12 -= a * m1 * m2
            c22 -= a * m2 * m2
        # the inverse by the adjugate (C is symmetric positive definite: its eigenvalues are >= 2 eps)
        i00 = c11 * c22 - c12 * c12
        i01 = c02 * c12 - c01 * c22
        i02 = c01 * c12 - c02 * c11
        det = c00 * i00 + c01 * i01 + c02 * i02
        inv = 1.0 / det
        i00 *= inv
        i01 *= inv
        i02 *= inv
        i11 = (c00 * c22 - c02 * c02) * inv
        i12 = (c01 * c02 - c00 * c12) * inv
        i22 = (c00 * c11 - c01 * c01) * inv
        e0, e1, e2 = P[s, 0] - points[j, 0], P[s, 1] - points[j, 1], P[s, 2] - points[j, 2]
        e[i, 0], e[i, 1], e[i, 2] = e0, e1, e2
        M[i, 0], M[i, 1], M[i, 2], M[i, 3], M[i, 4], M[i, 5] = i00, i01, i02, i11, i12, i22
        r2[i] = (i00 * e0 * e0 + i11 * e1 * e1 + i22 * e2 * e2
                 + 2.0 * (i01 * e0 * e1 + i02 * e0 * e2 + i12 * e1 * e2))


def gicp_system_loop(P, sel, e, M, w, c, chunks, scores):
    """``H = Σ wᵢ Jᵢᵀ Mᵢ Jᵢ`` and ``g = Σ wᵢ Jᵢᵀ Mᵢ eᵢ`` with ``Jᵢ = [−[pᵢ − c]×, I]`` (twist ``[ω; v]``, the
    derivative of ``exp(ξ^) p`` linearised about ``c``), ``pᵢ = P[sel[i]]``; ``w`` empty = unit weights. When
    ``scores`` is (n, 6), it also gets each ``wᵢ Jᵢᵀ Mᵢ eᵢ``. Summed in ``chunks`` parallel parts, then added."""
    n = sel.size
    Hs = np.zeros((chunks, 6, 6))
    gs = np.zeros((chunks, 6))
    size = (n + chunks - 1) // chunks
    keep = scores.shape[0] == n
    unit = w.size == 0
    for ch in prange(chunks):
        J = np.zeros((3, 6))
        MJ = np.empty((3, 6))
        J[0, 3] = J[1, 4] = J[2, 5] = 1.0
        for i in range(ch * size, min(n, (ch + 1) * size)):
            s = sel[i]
            x0, x1, x2 = P[s, 0] - c[0], P[s, 1] - c[1], P[s, 2] - c[2]
            J[0, 1], J[0, 2] = x2, -x1  # −[x]× = [[0, x2, −x1], [−x2, 0, x0], [x1, −x0, 0]]
            J[1, 0], J[1, 2] = -x2, x0
            J[2, 0], J[2, 1] = x1, -x0
            m00, m01, m02, m11, m12, m22 = M[i, 0], M[i, 1], M[i, 2], M[i, 3], M[i, 4], M[i, 5]
            wi = 1.0 if unit else w[i]
            for b in range(6):
                MJ[0, b] = m00 * J[0, b] + m01 * J[1, b] + m02 * J[2, b]
                MJ[1, b] = m01 * J[0, b] + m11 * J[1, b] + m12 * J[2, b]
                MJ[2, b] = m02 * J[0, b] + m12 * J[1, b] + m22 * J[2, b]
            e0, e1, e2 = e[i, 0], e[i, 1], e[i, 2]
            for a in range(6):
                ga = wi * (MJ[0, a] * e0 + MJ[1, a] * e1 + MJ[2, a] * e2)  # (J^T M e)_a, M symmetric
                gs[ch, a] += ga
                if keep:
                    scores[i, a] = ga
                ja0, ja1, ja2 = J[0, a], J[1, a], J[2, a]
                for b in range(a, 6):
                    Hs[ch, a, b] += wi * (ja0 * MJ[0, b] + ja1 * MJ[1, b] + ja2 * MJ[2, b])
    H = np.zeros((6, 6))
    g = np.zeros(6)
    for ch in range(chunks):
        H += Hs[ch]
        g += gs[ch]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g


gicp_terms = compiled(gicp_terms_loop, parallel=True)
gicp_system = compiled(gicp_system_loop, parallel=True)
gicp_terms_serial = compiled(gicp_terms_loop, variant="serial")  # prange runs as range
gicp_system_serial = compiled(gicp_system_loop, variant="serial")
