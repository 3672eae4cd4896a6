"""Product-of-exponentials forward kinematics, Jacobians and end-effector twists (RBOT101 §5.3.2, 5.7).

Space form (RBOT101 eq. 5.3.15, Brockett):   ``T_base_tip(q) = e^{[S_1] q_1} ... e^{[S_n] q_n} M``
Body form:                                ``T_base_tip(q) = M e^{[B_1] q_1} ... e^{[B_n] q_n}``, ``B_i = Ad(M⁻¹) S_i``
Every link frame ``i``:                   ``T_base_i(q) = e^{[S_1] q_1} ... e^{[S_c] q_c} M_i``, ``c`` joints upstream.

Screw axes and twists are ``[ω; v]``.  Space Jacobian column ``i`` is
``Ad(e^{[S_1] q_1} ... e^{[S_{i-1}] q_{i-1}}) S_i``,
body Jacobian ``J_b = Ad(T⁻¹) J_s``; ``V_s = J_s q̇`` and ``V_b = J_b q̇`` are the spatial and body twists of the tip
(RBOT101 eqs. 5.7.9-5.7.13: ``[V_s] = Ṫ T⁻¹``, ``[V_b] = T⁻¹ Ṫ``, ``V_s = Ad(T) V_b``).

Speed: for a model the exponentials are written as ``e^{[S] θ} = I + sin θ A + (1 - cos θ) B + θ C`` with the
(4, 4) matrices A, B, C precomputed per joint from S (valid for |ω| = 1 of any pitch, and for ω = 0), so a whole
batch ``(N, n)`` of joint vectors costs one sin, one cos and one small matrix product, then n - 1 stacked 4x4
matmuls; batches run in blocks of 256 configurations so the temporaries stay in cache.  Batched calls accept any
leading shape ``(..., n)``.
"""
from __future__ import annotations

import math

import numpy as np

from rbot_geometry import rotations, so3
from rbot_geometry.errors import ShapeError

from . import _kernels
from .errors import JointError
from .model import RobotModel

__all__ = [
    "fk_space",
    "fk_body",
    "fk_all",
    "poses_all",
    "jacobian_space",
    "jacobian_body",
    "ee_twists",
    "manipulability",
]


# ---------------------------------------------------------------------------------------------- helpers
def _exp_basis(S: np.ndarray) -> np.ndarray:
    """(n, 3, 4, 4) matrices [A, B, C] with e^{[S_i] θ} = I + sin θ A_i + (1 - cos θ) B_i + θ C_i.

    For |ω| = 1, K = hat(ω): R = I + sin θ K + (1 - cos θ) K², and (RBOT101 eq. 5.3.12, MR eq. 3.88)
    p = (I θ + (1 - cos θ) K + (θ - sin θ) K²) v, so A = [[K, -K² v]], B = [[K², K v]], C = [[0, (I + K²) v]].
    For ω = 0 (prismatic, infinite pitch) A = B = 0 and C = [[0, v]].
    """
    S = np.asarray(S, dtype=np.float64)
    n = S.shape[1]
    basis = np.zeros((n, 3, 4, 4))
    for i in range(n):
        w, v = S[:3, i], S[3:, i]
        nw = np.linalg.norm(w)
        if nw < 1e-12:
            basis[i, 2, :3, 3] = v
            continue
        if abs(nw - 1.0) > 1e-9:
            raise ShapeError(f"screw axis {i}: |ω| must be 1 or 0 for joint screws, got {nw:.6g}")
        K = so3.hat(w)
        K2 = K @ K
        basis[i, 0, :3, :3] = K
        basis[i, 0, :3, 3] = -K2 @ v
        basis[i, 1, :3, :3] = K2
        basis[i, 1, :3, 3] = K @ v
        basis[i, 2, :3, 3] = v + K2 @ v
    return basis


class _Plan:
    """Per-chain precomputation shared by FK and Jacobians (built once per model and cached).

    Layout: batch axes first, then joints.  ``E`` (..., n, 4, 4) holds the joint exponentials and ``P``
    (..., n+1, 4, 4) the cumulative products ``P_0 = I, P_j = P_{j-1} E_j``; the same code serves a single
    q (n,) and a block (B, n) of a batch.
    """

    def __init__(self, S: np.ndarray, frames_home: np.ndarray, counts: tuple[int, ...]):
        n = S.shape[1]
        self.n = n
        self.S = np.ascontiguousarray(S)
        basis = _exp_basis(S)  # (n, 3, 4, 4)
        # E_flat (n*16,) = [sin q, 1 - cos q, q] @ BflatT + I: one small matrix product for a whole batch.
        Bflat = np.zeros((n, 16, 3, n))
        for i in range(n):
            Bflat[i, :, :, i] = basis[i].reshape(3, 16).T
        self.BflatT = np.ascontiguousarray(Bflat.reshape(16 * n, 3 * n).T)  # (3n, 16n)
        self.eye_n = np.tile(np.eye(4).reshape(16), n)
        self.frames_home = np.ascontiguousarray(frames_home)
        self.counts = np.asarray(counts, dtype=np.intp)
        self.counts_list = [int(c) for c in counts]
        # Jacobian columns: a screw [ω; v] with |ω| = 1 is the line through q = ω × v with direction ω and
        # pitch h = ω·v; moved by P it becomes ω' = R ω, v' = q' × ω' + h ω'.  A prismatic joint (ω = 0) is
        # a direction only: v' = R v.  G holds the homogeneous direction (w = 0) and point (w = 1).
        w, v = self.S[:3].T, self.S[3:].T
        rev = np.linalg.norm(w, axis=1) > 1e-12
        self.G = np.zeros((n, 4, 2))
        self.G[:, :3, 0] = np.where(rev[:, None], w, v)
        self.G[:, :3, 1] = np.where(rev[:, None], np.cross(w, v), 0.0)
        self.G[:, 3, 1] = 1.0
        self.rev = rev.astype(float)[:, None]
        self.dir_coef = np.where(rev, np.einsum("ij,ij->i", w, v), 1.0)[:, None]
        # For the compiled loops (rbot_kinematics._kernels): top rows of A, B, C and the frame bookkeeping.
        self.coefs = np.ascontiguousarray(basis[:, :, :3, :])
        self.counts64 = np.ascontiguousarray(self.counts, dtype=np.int64)
        self.k = len(self.counts_list)
        self.M = np.ascontiguousarray(frames_home[-1])  # the tip's home pose (the last frame is the tip)


_HAT_INDEX = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0])
_HAT_SIGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0])
# Batches are processed in blocks of this many configurations so the temporaries stay in cache
# (one (10000, 96) float64 temporary is ~8 MB, larger than a core's cache).
_BLOCK = 256


def _plan_for(model: RobotModel) -> _Plan:
    """The plan of a model, built on first use and kept on the (immutable) model itself."""
    plan = model.__dict__.get("_poe_plan")
    if plan is None:
        plan = _Plan(model.screw_axes, model.link_frames_home, model.frame_joint_count)
        object.__setattr__(model, "_poe_plan", plan)
    return plan


def _joints(q, n: int, name: str = "q") -> np.ndarray:
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n:
        raise JointError(f"{name}: expected shape (n,) or (N, n) with n = {n} joints, got {a.shape}")
    if not np.isfinite(a).all():
        raise JointError(f"{name}: contains NaN or inf")
    return a


def _blocked(fn, tail: tuple[int, ...], *qs: np.ndarray) -> np.ndarray:
    """Apply ``fn`` (one (n,) or (B, n) array per argument -> (..., *tail)) over any batch shape, in blocks."""
    q0 = qs[0]
    if q0.ndim == 1:
        return fn(*qs)
    lead = q0.shape[:-1]
    flat = [q.reshape(-1, q.shape[-1]) for q in qs]
    N = flat[0].shape[0]
    out = np.empty((N,) + tail)
    for s in range(0, N, _BLOCK):
        out[s : s + _BLOCK] = fn(*(f[s : s + _BLOCK] for f in flat))
    return out.reshape(lead + tail)


def _batch(plan: _Plan, q) -> tuple[np.ndarray, tuple[int, ...]]:
    """q (..., n) as float64 (N, n) for a compiled loop, and its leading shape."""
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != plan.n:
        raise JointError(f"q: expected shape (n,) or (N, n) with n = {plan.n} joints, got {a.shape}")
    return a.reshape((math.prod(a.shape[:-1]), plan.n)), a.shape[:-1]


def _compiled(kernel, plan: _Plan, q, tail: tuple[int, ...], *args) -> np.ndarray:
    """Run a compiled loop of :mod:`._kernels` over q (..., n) -> (..., *tail); it checks finiteness itself."""
    a, lead = _batch(plan, q)
    out = np.empty(lead + tail)
    if kernel(a, *args, out.reshape((-1,) + tail)):
        raise JointError("q: contains NaN or inf")
    return out


def _exponentials(plan: _Plan, q: np.ndarray) -> np.ndarray:
    """(..., n, 4, 4) e^{[S_i] q_i} for q (..., n)."""
    coef = np.concatenate((np.sin(q), 1.0 - np.cos(q), q), axis=-1)  # (..., 3n)
    E = coef @ plan.BflatT
    E += plan.eye_n
    return E.reshape(q.shape[:-1] + (plan.n, 4, 4))


_EYE4 = np.eye(4)
_EYE4.setflags(write=False)


def _prefix_list(E: np.ndarray) -> list[np.ndarray]:
    """One configuration: [P_0 = I, P_1, ..., P_n], P_j = P_{j-1} E_j, as a list of (4, 4) arrays.

    A plain Python loop of ``a @ b`` is the cheapest way to chain six 4x4 products in numpy (per-call overhead
    dominates; preallocating and writing with ``out=`` is about twice as slow here).
    """
    a = E[0]
    P = [_EYE4, a]
    for j in range(1, E.shape[0]):
        a = a @ E[j]
        P.append(a)
    return P


def _cumulative(E: np.ndarray) -> np.ndarray:
    """(..., n+1, 4, 4): P_0 = I, P_j = P_{j-1} E_j, for E (n, 4, 4) or (B, n, 4, 4)."""
    if E.ndim == 3:
        return np.array(_prefix_list(E))
    n = E.shape[-3]
    P = np.empty(E.shape[:-3] + (n + 1, 4, 4))
    P[:, 0] = _EYE4
    P[:, 1] = E[:, 0]
    for j in range(1, n):
        np.matmul(P[:, j], E[:, j], out=P[:, j + 1])
    return P


# ---------------------------------------------------------------------------------------------- FK
def fk_all(model: RobotModel, q) -> np.ndarray:
    """Pose of every frame of ``model.frame_names`` in the base frame, ``T_base_frame(q)`` (RBOT101 eq. 5.3.15).

    Frame ``i`` is ``e^{[S_1] q_1} ... e^{[S_c] q_c} link_frames_home[i]`` with ``c = frame_joint_count[i]``;
    index 0 is the base frame (identity) and index -1 the tip (``fk_all(model, q)[-1] == fk_space(S, M, q)``).
    q: (n,) or (N, n) float64 (rad / m) -> (k, 4, 4) or (N, k, 4, 4) float64, k = len(model.frame_names).
    """
    plan = _plan_for(model)
    if _kernels.chain_fk is not None:
        return _compiled(_kernels.chain_fk, plan, q, (plan.k, 4, 4), plan.coefs, plan.counts64, plan.frames_home)

    def run(q):
        if q.ndim == 1:
            P = _prefix_list(_exponentials(plan, q))
            return np.array([P[c] for c in plan.counts_list]) @ plan.frames_home
        return _cumulative(_exponentials(plan, q))[:, plan.counts] @ plan.frames_home

    return _blocked(run, (len(plan.counts), 4, 4), _joints(q, plan.n))


def poses_all(model: RobotModel, q) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fk_all` as ``(translation (..., k, 3), quaternion (w, x, y, z), w >= 0 (..., k, 4))``, what a
    PoseStamped or TransformStamped holds; compiled in one pass when numba is there."""
    plan = _plan_for(model)
    if _kernels.chain_poses is None:
        T = fk_all(model, q)
        return T[..., :3, 3], rotations.quaternion_from_matrix(T[..., :3, :3])
    a, lead = _batch(plan, q)
    xyz, quat = np.empty(lead + (plan.k, 3)), np.empty(lead + (plan.k, 4))
    if _kernels.chain_poses(a, plan.coefs, plan.counts64, plan.frames_home, xyz.reshape((-1, plan.k, 3)),
                            quat.reshape((-1, plan.k, 4))):
        raise JointError("q: contains NaN or inf")
    return xyz, quat


def fk_space(S, M, q) -> np.ndarray:
    """``T(q) = e^{[S_1] q_1} ... e^{[S_n] q_n} M`` (RBOT101 eq. 5.3.15, space form).

    S: (6, n) space-frame screw axes [ω; v] (|ω| = 1, or ω = 0); M: (4, 4) home pose;
    q: (n,) or (N, n) -> (4, 4) or (N, 4, 4).
    """
    S = _screws(S)
    Mm = _transform(M, "M")
    plan = _Plan(S, Mm[None], (S.shape[1],))
    return _blocked(lambda q: _cumulative(_exponentials(plan, q))[..., -1, :, :] @ Mm, (4, 4), _joints(q, plan.n))


def fk_body(B, M, q) -> np.ndarray:
    """``T(q) = M e^{[B_1] q_1} ... e^{[B_n] q_n}`` (body form; ``B_i = Ad(M⁻¹) S_i``).

    B: (6, n) body-frame screw axes [ω; v]; M: (4, 4); q: (n,) or (N, n) -> (4, 4) or (N, 4, 4).
    """
    B = _screws(B)
    Mm = _transform(M, "M")
    plan = _Plan(B, Mm[None], (B.shape[1],))
    return _blocked(lambda q: Mm @ _cumulative(_exponentials(plan, q))[..., -1, :, :], (4, 4), _joints(q, plan.n))


def _screws(S) -> np.ndarray:
    a = np.asarray(S, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != 6:
        raise ShapeError(f"screw axes: expected shape (6, n), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError("screw axes: contain NaN or inf")
    return a


def _transform(T, name: str) -> np.ndarray:
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ShapeError(f"{name}: expected shape (4, 4), got {a.shape}")
    return a


# ---------------------------------------------------------------------------------------------- Jacobians
def _space_jacobian_from(P: np.ndarray, plan: _Plan) -> np.ndarray:
    """J_s columns Ad(P_{i-1}) S_i from the cumulative products P (..., n+1, 4, 4) -> (..., 6, n)."""
    X = P[..., :-1, :, :] @ plan.G  # (..., n, 4, 2): moved direction and point of each joint axis
    d, p = X[..., :3, 0], X[..., :3, 1]
    hat_p = (p[..., _HAT_INDEX] * _HAT_SIGN).reshape(p.shape + (3,))
    cross = (hat_p @ d[..., None])[..., 0]  # p × d
    J = np.concatenate((plan.rev * d, plan.rev * cross + plan.dir_coef * d), axis=-1)  # (..., n, 6)
    return np.swapaxes(J, -1, -2)


def jacobian_space(model_or_S, q) -> np.ndarray:
    """Space Jacobian ``J_s(q)`` (6, n): ``V_s = J_s q̇``; column i = ``Ad(e^{[S_1]q_1}...e^{[S_{i-1}]q_{i-1}}) S_i``.

    model_or_S: a :class:`RobotModel` or (6, n) space screw axes; q: (n,) or (N, n) -> (6, n) or (N, 6, n).
    """
    if isinstance(model_or_S, RobotModel):
        plan = _plan_for(model_or_S)
        if _kernels.chain_jacobian is not None:
            return _compiled(_kernels.chain_jacobian, plan, q, (6, plan.n), plan.coefs, plan.S)
    else:
        S = _screws(model_or_S)
        plan = _Plan(S, np.eye(4)[None], (S.shape[1],))
    run = lambda q: _space_jacobian_from(_cumulative(_exponentials(plan, q)), plan)  # noqa: E731
    return _blocked(run, (6, plan.n), _joints(q, plan.n))


def _inverse_adjoint_apply(T: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Ad(T⁻¹) J for T (..., 4, 4), J (..., 6, m): [Rᵀ ω; Rᵀ (v - p × ω)]."""
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    p = T[..., :3, 3]
    w, v = J[..., :3, :], J[..., 3:, :]
    hat_p = (p[..., _HAT_INDEX] * _HAT_SIGN).reshape(p.shape + (3,))
    return np.concatenate((Rt @ w, Rt @ (v - hat_p @ w)), axis=-2)


def jacobian_body(model_or_B, q) -> np.ndarray:
    """Body Jacobian ``J_b(q)`` (6, n) in the tip frame: ``V_b = J_b q̇``, ``J_b = Ad(T_base_tip(q)⁻¹) J_s``.

    model_or_B: a :class:`RobotModel`, or (6, n) body screw axes ``B`` (column i is then
    ``Ad(e^{-[B_n]q_n} ... e^{-[B_{i+1}]q_{i+1}}) B_i``, Modern Robotics' JacobianBody);
    q: (n,) or (N, n) -> (6, n) or (N, 6, n).
    """
    if isinstance(model_or_B, RobotModel):
        plan = _plan_for(model_or_B)
        M = model_or_B.M
        if _kernels.chain_jacobian_body is not None:
            return _compiled(_kernels.chain_jacobian_body, plan, q, (6, plan.n), plan.coefs, plan.S, plan.M)

        def run(q):
            P = _cumulative(_exponentials(plan, q))
            return _inverse_adjoint_apply(P[..., -1, :, :] @ M, _space_jacobian_from(P, plan))

        return _blocked(run, (6, plan.n), _joints(q, plan.n))
    B = _screws(model_or_B)
    n = B.shape[1]
    # The body Jacobian of B at q is the space Jacobian of the reversed chain -B[::-1] at q[::-1], reversed.
    plan = _Plan(-B[:, ::-1], np.eye(4)[None], (n,))
    run = lambda q: -_space_jacobian_from(_cumulative(_exponentials(plan, q[..., ::-1])), plan)[..., ::-1]  # noqa: E731
    return _blocked(run, (6, n), _joints(q, n))


def ee_twists(model: RobotModel, q, qdot) -> tuple[np.ndarray, np.ndarray]:
    """Spatial and body twists of the tip from joint velocities (RBOT101 eqs. 5.7.9-5.7.13).

    ``V_s = J_s(q) q̇`` with ``[V_s] = Ṫ T⁻¹``, and ``V_b = J_b(q) q̇`` with ``[V_b] = T⁻¹ Ṫ``; ``V_s = Ad(T) V_b``.
    (RBOT101's eqs. 5.7.11-5.7.13 misprint the body twist and the map between them: see docs/ERRATA.md.)
    q, qdot: (n,) or (N, n) -> (V_s, V_b), each (6,) or (N, 6), ordered [ω; v].
    """
    plan = _plan_for(model)
    qa = _joints(q, plan.n)
    qd = _joints(qdot, plan.n, "qdot")
    if qa.shape != qd.shape:
        raise JointError(f"q and qdot must have the same shape, got {qa.shape} and {qd.shape}")

    def run(q, qd):
        P = _cumulative(_exponentials(plan, q))
        Vs = (_space_jacobian_from(P, plan) @ qd[..., None])  # (..., 6, 1)
        Vb = _inverse_adjoint_apply(P[..., -1, :, :] @ model.M, Vs)
        return np.concatenate((Vs, Vb), axis=-1)  # (..., 6, 2)

    both = _blocked(run, (6, 2), qa, qd)
    return both[..., 0], both[..., 1]


def manipulability(J) -> np.ndarray:
    """Yoshikawa's manipulability ``sqrt(det(J Jᵀ))``: the product of J's singular values (0 at a singularity).

    J: (..., 6, n) -> (...).  For n < 6 it is ``sqrt(det(Jᵀ J))`` (product of the n singular values); that is
    what the SVD computes in both cases.  Note the measure mixes rad and m units (see Lynch & Park 5.4).
    """
    a = np.asarray(J, dtype=np.float64)
    if a.ndim < 2:
        raise ShapeError(f"J: expected shape (..., m, n), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError("J: contains NaN or inf")
    return np.prod(np.linalg.svd(a, compute_uv=False), axis=-1)
