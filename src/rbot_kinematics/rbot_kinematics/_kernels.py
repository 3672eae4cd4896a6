"""Every numba-compiled loop of the kinematics core, behind the one ``import numba`` guard.

Each ``<name>_loop`` below is plain Python over arrays; with numba installed it is compiled once per machine
(``cache=True``) and published as ``<name>``, else ``<name>`` is None and the caller runs its numpy twin
(``tests/kinematics/test_kin_compiled.py`` switches these off and holds the twins to the compiled answers).
Callers look the compiled name up on this module at call time (``_kernels.tree_fk``), so a test can switch
one off with ``monkeypatch.setattr``.  numba itself is imported at that first look-up, not when the package is
imported: ``import rbot_kinematics`` (and rbot_msgs_py.geometry, which uses its rotations) must not pay for it.

The loops return the count of non-finite joint values they met, so that the caller raises JointError
without a separate pass over q.
"""
from __future__ import annotations

import math

import numpy as np

# Published by _load() at the first look-up of one of these (module __getattr__): numba and the compiled loops.
_HELPERS = ("_start", "_advance", "_tree_walk", "_chain_walk", "_jacobian_walk", "_shepperd")
_COMPILED = _HELPERS + ("tree_fk", "tree_local", "tree_poses", "chain_fk", "chain_poses", "chain_jacobian",
                        "chain_jacobian_body")
# Helpers, compiled before the loops that call them.
_start = _advance = _tree_walk = _chain_walk = _jacobian_walk = _shepperd = None


#: Columns of a tree plan row (rbot_kinematics.tree._TreePlan.packed): parent, variable, multiplier, offset,
#: kind (0 fixed, 1 revolute, 2 prismatic), then the top rows (3, 4) of O, O·A, O·B, O·C.
TREE_PARENT, TREE_VAR, TREE_MULT, TREE_OFFSET, TREE_KIND, TREE_COEFS = 0, 1, 2, 3, 4, 5


def _tree_walk_loop(q, packed, out, compose):
    """Every frame's local transform into ``out[b, i]``, times its parent's pose when ``compose`` (frames in tree
    order, parents first).  ``T_parent_i = O + sin θ O·A + (1 - cos θ) O·B`` (revolute), ``O + θ O·C``
    (prismatic) or ``O`` (fixed), ``θ = multiplier · q[b, variable] + offset``.  Returns the count of non-finite q.
    One body, no per-frame calls: a call per frame costs as much as the frame."""
    N, F, n = out.shape[0], out.shape[1], q.shape[1]
    bad = 0
    for b in range(N):
        for k in range(n):
            if not math.isfinite(q[b, k]):
                bad += 1
        for i in range(F):
            kind = packed[i, TREE_KIND]
            th = s = c1 = 0.0
            if kind != 0.0:
                th = packed[i, TREE_MULT] * q[b, int(packed[i, TREE_VAR])] + packed[i, TREE_OFFSET]
                if kind == 1.0:
                    s, c1 = math.sin(th), 1.0 - math.cos(th)
            for r in range(3):
                for c in range(4):
                    e = TREE_COEFS + 4 * r + c
                    out[b, i, r, c] = (packed[i, e] + s * packed[i, e + 12] + c1 * packed[i, e + 24]
                                       + th * packed[i, e + 36])
            out[b, i, 3, 0], out[b, i, 3, 1], out[b, i, 3, 2], out[b, i, 3, 3] = 0.0, 0.0, 0.0, 1.0
            p = int(packed[i, TREE_PARENT])
            if not compose or p < 0:
                continue
            for c in range(4):  # parent @ local, one column at a time (column c is read before it is written)
                a0, a1, a2 = out[b, i, 0, c], out[b, i, 1, c], out[b, i, 2, c]
                for r in range(3):
                    val = out[b, p, r, 0] * a0 + out[b, p, r, 1] * a1 + out[b, p, r, 2] * a2
                    out[b, i, r, c] = val + out[b, p, r, 3] if c == 3 else val
    return bad


def tree_local_loop(q, packed, out):
    """``out[b, i] = T_parent_i`` for every frame (robot_state_publisher's per-joint transforms).

    q (N, n); packed (F, 53) rows as described above; out (N, F, 4, 4).  Returns the count of non-finite q.
    """
    return _tree_walk(q, packed, out, False)


def tree_fk_loop(q, packed, out):
    """``out[b, i] = out[b, parent_i] @ T_parent_i`` = ``T_root_i``, frames in tree order (parents first).

    q (N, n); packed (F, 53) rows as described above; out (N, F, 4, 4).  Returns the count of non-finite q.
    """
    return _tree_walk(q, packed, out, True)


#: Columns of a pose plan row (rbot_kinematics.tree._TreePlan.packed_pose): variable, multiplier, offset, kind,
#: the origin's quaternion (w, x, y, z) and translation, and the joint's direction (see tree.local_poses).
POSE_VAR, POSE_MULT, POSE_OFFSET, POSE_KIND, POSE_QUAT, POSE_XYZ, POSE_DIR = 0, 1, 2, 3, 4, 8, 11


def tree_poses_loop(q, packed, xyz, quat):
    """Every frame's ``T_parent_i`` as translation and quaternion (w >= 0): revolute ``q_origin ⊗ (cos θ/2,
    sin θ/2 a)``, prismatic translation ``p_origin + (R_origin a) θ``.  q (N, n); packed (F, 14); xyz (N, F, 3);
    quat (N, F, 4).  Returns the count of non-finite q."""
    bad = 0
    for b in range(xyz.shape[0]):
        for k in range(q.shape[1]):
            if not math.isfinite(q[b, k]):
                bad += 1
        for i in range(xyz.shape[1]):
            kind = packed[i, POSE_KIND]
            th = 0.0
            if kind != 0.0:
                th = packed[i, POSE_MULT] * q[b, int(packed[i, POSE_VAR])] + packed[i, POSE_OFFSET]
            w, x = packed[i, POSE_QUAT], packed[i, POSE_QUAT + 1]
            y, z = packed[i, POSE_QUAT + 2], packed[i, POSE_QUAT + 3]
            dx, dy, dz = packed[i, POSE_DIR], packed[i, POSE_DIR + 1], packed[i, POSE_DIR + 2]
            t = th if kind == 2.0 else 0.0
            xyz[b, i, 0] = packed[i, POSE_XYZ] + t * dx
            xyz[b, i, 1] = packed[i, POSE_XYZ + 1] + t * dy
            xyz[b, i, 2] = packed[i, POSE_XYZ + 2] + t * dz
            if kind == 1.0:
                c, s = math.cos(0.5 * th), math.sin(0.5 * th)
                jx, jy, jz = s * dx, s * dy, s * dz
                w, x, y, z = (w * c - x * jx - y * jy - z * jz, w * jx + c * x + y * jz - z * jy,
                              w * jy + c * y + z * jx - x * jz, w * jz + c * z + x * jy - y * jx)
            sign = -1.0 if w < 0.0 else 1.0
            quat[b, i, 0], quat[b, i, 1], quat[b, i, 2], quat[b, i, 3] = sign * w, sign * x, sign * y, sign * z
    return bad


def _advance_loop(P, D, coefs, j, theta):
    """``P <- P @ e^{[S_j] θ}`` in place, P (3, 4) the top rows of a rigid transform.

    ``e^{[S_j] θ} = I + D`` with ``D = sin θ A_j + (1 - cos θ) B_j + θ C_j`` (coefs (n, 3, 3, 4): the top rows of
    A, B, C; D's last row is zero), so ``P <- P + P[:, :3] @ D``.  D (3, 4) is scratch.
    """
    s, c1 = math.sin(theta), 1.0 - math.cos(theta)
    for r in range(3):
        for c in range(4):
            D[r, c] = s * coefs[j, 0, r, c] + c1 * coefs[j, 1, r, c] + theta * coefs[j, 2, r, c]
    for r in range(3):
        p0, p1, p2 = P[r, 0], P[r, 1], P[r, 2]
        for c in range(4):
            P[r, c] += p0 * D[0, c] + p1 * D[1, c] + p2 * D[2, c]


def _start_loop(P):
    """P <- the top rows of the identity."""
    for r in range(3):
        for c in range(4):
            P[r, c] = 1.0 if r == c else 0.0


def chain_fk_loop(q, coefs, counts, homes, out):
    """See :func:`_chain_walk_loop`."""
    return _chain_walk(q, coefs, counts, homes, out)


def _chain_walk_loop(q, coefs, counts, homes, out):
    """Every frame ``out[b, f] = e^{[S_1] q_1} ... e^{[S_c] q_c} homes[f]``, ``c = counts[f]`` (non-decreasing).

    q (N, n); coefs (n, 3, 3, 4); counts (k,); homes (k, 4, 4); out (N, k, 4, 4).  Returns the count of
    non-finite q.
    """
    N, k, n = out.shape[0], out.shape[1], q.shape[1]
    P, D = np.empty((3, 4)), np.empty((3, 4))
    bad = 0
    for b in range(N):
        _start(P)
        j = 0
        for f in range(k):
            while j < counts[f]:
                if not math.isfinite(q[b, j]):
                    bad += 1
                _advance(P, D, coefs, j, q[b, j])
                j += 1
            for r in range(3):
                for c in range(4):
                    out[b, f, r, c] = (P[r, 0] * homes[f, 0, c] + P[r, 1] * homes[f, 1, c]
                                       + P[r, 2] * homes[f, 2, c] + (P[r, 3] if c == 3 else 0.0))
            out[b, f, 3, 0], out[b, f, 3, 1], out[b, f, 3, 2], out[b, f, 3, 3] = 0.0, 0.0, 0.0, 1.0
        for jj in range(j, n):
            if not math.isfinite(q[b, jj]):
                bad += 1
    return bad


def _shepperd_loop(T, quat):
    """``quat (4,) <- (w, x, y, z)`` of the rotation in T's top-left 3x3, w >= 0: Shepperd's method, the loop twin
    of :func:`rbot_geometry.rotations.quaternion_from_matrix` (same row choice, same sign rule)."""
    r00, r01, r02 = T[0, 0], T[0, 1], T[0, 2]
    r10, r11, r12 = T[1, 0], T[1, 1], T[1, 2]
    r20, r21, r22 = T[2, 0], T[2, 1], T[2, 2]
    d = (1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22)
    k = 0
    for i in range(1, 4):  # the first largest, as numpy's argmax
        if d[i] > d[k]:
            k = i
    if k == 0:
        w, x, y, z = d[0], r21 - r12, r02 - r20, r10 - r01
    elif k == 1:
        w, x, y, z = r21 - r12, d[1], r10 + r01, r02 + r20
    elif k == 2:
        w, x, y, z = r02 - r20, r10 + r01, d[2], r21 + r12
    else:
        w, x, y, z = r10 - r01, r02 + r20, r21 + r12, d[3]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(w / norm) > 1e-15:
        sign = 1.0 if w > 0.0 else -1.0
    else:  # a half turn: the first non-zero of x, y, z positive
        first = x if abs(x / norm) > 1e-15 else (y if abs(y / norm) > 1e-15 else z)
        sign = -1.0 if first < 0.0 else 1.0
    sign /= norm
    quat[0], quat[1], quat[2], quat[3] = sign * w, sign * x, sign * y, sign * z


def chain_poses_loop(q, coefs, counts, homes, xyz, quat):
    """:func:`chain_fk_loop`'s frames as translation xyz (N, k, 3) and quaternion (w, x, y, z) quat (N, k, 4).
    Returns the count of non-finite q."""
    N, k = xyz.shape[0], xyz.shape[1]
    T = np.empty((N, k, 4, 4))
    bad = _chain_walk(q, coefs, counts, homes, T)
    for b in range(N):
        for f in range(k):
            xyz[b, f, 0], xyz[b, f, 1], xyz[b, f, 2] = T[b, f, 0, 3], T[b, f, 1, 3], T[b, f, 2, 3]
            _shepperd(T[b, f], quat[b, f])
    return bad


def _jacobian_walk_loop(q, coefs, S, M, body, out):
    """Space Jacobian ``out[b, :, i] = Ad(e^{[S_1] q_1} ... e^{[S_{i-1}] q_{i-1}}) S_i`` (RBOT101 eq. 5.7.9), or,
    when ``body``, the body Jacobian ``Ad(T⁻¹) J_s`` with ``T = e^{[S_1] q_1} ... e^{[S_n] q_n} M``.

    For P = (R, p): ``ω' = R ω``, ``v' = R v + p × ω'``; for T = (R, p): ``Ad(T⁻¹) [ω; v] = [Rᵀ ω; Rᵀ (v - p × ω)]``.
    q (N, n); coefs (n, 3, 3, 4); S (6, n) ``[ω; v]``; M (4, 4); out (N, 6, n).  Returns the count of non-finite q.
    """
    N, n = q.shape[0], q.shape[1]
    P, D = np.empty((3, 4)), np.empty((3, 4))
    bad = 0
    for b in range(N):
        _start(P)
        for i in range(n):
            if not math.isfinite(q[b, i]):
                bad += 1
            w0 = P[0, 0] * S[0, i] + P[0, 1] * S[1, i] + P[0, 2] * S[2, i]
            w1 = P[1, 0] * S[0, i] + P[1, 1] * S[1, i] + P[1, 2] * S[2, i]
            w2 = P[2, 0] * S[0, i] + P[2, 1] * S[1, i] + P[2, 2] * S[2, i]
            v0 = P[0, 0] * S[3, i] + P[0, 1] * S[4, i] + P[0, 2] * S[5, i]
            v1 = P[1, 0] * S[3, i] + P[1, 1] * S[4, i] + P[1, 2] * S[5, i]
            v2 = P[2, 0] * S[3, i] + P[2, 1] * S[4, i] + P[2, 2] * S[5, i]
            px, py, pz = P[0, 3], P[1, 3], P[2, 3]
            out[b, 0, i], out[b, 1, i], out[b, 2, i] = w0, w1, w2
            out[b, 3, i] = v0 + py * w2 - pz * w1
            out[b, 4, i] = v1 + pz * w0 - px * w2
            out[b, 5, i] = v2 + px * w1 - py * w0
            if i + 1 < n or body:
                _advance(P, D, coefs, i, q[b, i])
        if not body:
            continue
        for r in range(3):  # D <- T = P @ M (top rows)
            for c in range(4):
                D[r, c] = P[r, 0] * M[0, c] + P[r, 1] * M[1, c] + P[r, 2] * M[2, c] + (P[r, 3] if c == 3 else 0.0)
        px, py, pz = D[0, 3], D[1, 3], D[2, 3]
        for i in range(n):
            w0, w1, w2 = out[b, 0, i], out[b, 1, i], out[b, 2, i]
            u0 = out[b, 3, i] - (py * w2 - pz * w1)
            u1 = out[b, 4, i] - (pz * w0 - px * w2)
            u2 = out[b, 5, i] - (px * w1 - py * w0)
            for r in range(3):  # Rᵀ: column r of R
                out[b, r, i] = D[0, r] * w0 + D[1, r] * w1 + D[2, r] * w2
                out[b, 3 + r, i] = D[0, r] * u0 + D[1, r] * u1 + D[2, r] * u2
    return bad


def chain_jacobian_loop(q, coefs, S, out):
    """Space Jacobian (see :func:`_jacobian_walk_loop`).  q (N, n); S (6, n); out (N, 6, n)."""
    return _jacobian_walk(q, coefs, S, S, False, out)


def chain_jacobian_body_loop(q, coefs, S, M, out):
    """Body Jacobian ``Ad(T⁻¹) J_s`` (see :func:`_jacobian_walk_loop`).  q (N, n); M (4, 4); out (N, 6, n)."""
    return _jacobian_walk(q, coefs, S, M, True, out)


def _load() -> None:
    """Import numba (once) and publish the compiled loops, or None for each when numba is not installed."""
    try:  # pragma: no cover - which branch runs depends on the environment
        import numba
    except ImportError:  # pragma: no cover
        numba = None
    g = globals()
    g["numba"] = numba
    for name in _COMPILED:
        loop = g[name + "_loop"]
        g[name] = numba.njit(cache=True, nogil=True)(loop) if numba is not None else None  # in _COMPILED order


def __getattr__(name: str):
    if name == "numba" or name in _COMPILED[len(_HELPERS):]:
        _load()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
