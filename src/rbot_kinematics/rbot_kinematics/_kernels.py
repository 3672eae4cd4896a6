"""Every numba-compiled loop of the kinematics core, behind the one ``import numba`` guard.

Each ``<name>_loop`` below is plain Python over arrays; with numba installed it is compiled once per machine
(``cache=True``) and published as ``<name>``, else ``<name>`` is None and the caller runs its numpy twin
(``tests/kinematics/test_kin_compiled.py`` switches these off and holds the twins to the compiled answers).
Callers look the compiled name up on this module at call time (``_kernels.tree_fk``), so a test can switch
one off with ``monkeypatch.setattr``.

The loops return the count of non-finite joint values they met, so that the caller raises JointError
without a separate pass over q.
"""
from __future__ import annotations

import math

try:  # pragma: no cover - which branch runs depends on the environment
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["numba", "tree_fk", "chain_fk", "chain_jacobian"]


def tree_fk_loop(q, coefs, index, scale, out):
    """``out[b, i] = out[b, parent_i] @ (O_i + sin θ OA_i + (1 - cos θ) OB_i + θ OC_i)``, frames in tree order.

    q (N, n); coefs (F, 4, 3, 4) top rows of O, OA, OB, OC; index (F, 2) parent (-1: root) and variable
    (-1: none); scale (F, 2) multiplier and offset; out (N, F, 4, 4).  Returns the count of non-finite q.
    """
    N, F, n = out.shape[0], out.shape[1], q.shape[1]
    bad = 0
    for b in range(N):
        for k in range(n):
            if not math.isfinite(q[b, k]):
                bad += 1
        for i in range(F):
            v = index[i, 1]
            th, s, c1 = 0.0, 0.0, 0.0
            if v >= 0:
                th = scale[i, 0] * q[b, v] + scale[i, 1]
                s, c1 = math.sin(th), 1.0 - math.cos(th)
            for r in range(3):  # the local transform's top rows, written in place
                for c in range(4):
                    out[b, i, r, c] = (coefs[i, 0, r, c] + s * coefs[i, 1, r, c] + c1 * coefs[i, 2, r, c]
                                       + th * coefs[i, 3, r, c])
            out[b, i, 3, 0], out[b, i, 3, 1], out[b, i, 3, 2], out[b, i, 3, 3] = 0.0, 0.0, 0.0, 1.0
            p = index[i, 0]
            if p < 0:
                continue
            for c in range(4):  # parent @ local, one column at a time (column c is read before it is written)
                a0, a1, a2 = out[b, i, 0, c], out[b, i, 1, c], out[b, i, 2, c]
                for r in range(3):
                    val = out[b, p, r, 0] * a0 + out[b, p, r, 1] * a1 + out[b, p, r, 2] * a2
                    out[b, i, r, c] = val + out[b, p, r, 3] if c == 3 else val
    return bad


def _compile(fn):
    return numba.njit(cache=True, fastmath=False, nogil=True)(fn) if numba is not None else None


tree_fk = _compile(tree_fk_loop)
chain_fk = None
chain_jacobian = None
