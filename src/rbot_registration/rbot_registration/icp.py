"""Iterative Closest Point (RBOT101 §3.3, Algorithm 1), point-to-point and point-to-plane.

``T_target_source`` maps source points into the target frame: ``x_target = R x_source + t`` and
``T_a_b @ T_b_c == T_a_c`` (CONVENTIONS.md). The loop is RBOT101's Algorithm 1:

1. closest points ``Y_k = C(P_k, X)`` (eq. 3.3.2) — a kd-tree for point clouds, the exact closest point on a
   triangle mesh or segment set (RBOT101 §3.1). For point clouds the search is re-done only for the source points
   whose nearest neighbour may have changed since the last iteration (an exact triangle-inequality
   certificate, :class:`~rbot_registration.kdtree.TrackedNearest`), so late iterations, which move the source
   little, cost little;
2. the registration ``(q_k, d_k) = Q(P_0, Y_k)`` (eq. 3.3.3): point-to-point solves it in closed form
   (weighted Kabsch from the *initial* data ``P_0``, so the result is the complete transformation);
   point-to-plane takes one Gauss–Newton step on ``Σ w_i (n_i · (p_i - y_i))²`` (Chen & Medioni);
3. apply it, ``P_{k+1} = q_k(P_0)``, and repeat.

Stopping. RBOT101 prints the loop as ``while τ > d_k − d_{k+1}``, which would stop at once; the intended
test (Besl & McKay 1992) is the other way round: iterate *while* the mean-square error still drops by more
than ``τ``. We stop when ``|d_k − d_{k+1}| < tolerance`` (the absolute value, because a distance gate,
trimming or a kernel can change which points count, so the error need not fall monotonically), or when the
update itself is smaller than ``transform_epsilon`` (norm of its twist ``[ω (rad); v (m)]``, as KISS-ICP
does), or after ``max_iterations`` (then ``converged`` is False).

Correspondences: a source point is matched when its closest target point lies within
``max_correspondence_distance``; of those, ``trim_fraction`` keeps the best (smallest residual) fraction
(trimmed ICP, Chetverikov et al. 2002); a robust kernel (Huber or Tukey) then weights them (IRLS).
With ``kernel_scale=None`` the kernel scale follows the residuals at each iteration:
``c = k·1.4826·median|r|`` with the textbook ``k = 1.345`` (Huber) or ``4.685`` (Tukey).

Speed: with numba installed, the per-point loops of point-cloud matching (gathers, point-to-plane rows, the
normal equations, the cross-covariance, moving the source) run as compiled ``*_loop`` functions (``cache=True``:
compiled once per machine, loaded in ~0.2 s per process); without it, the same sums run in numpy. Both give
the same answer up to rounding.

Quality figures at the solution: ``fitness`` = matched (non-zero-weight) source points / source points
used; ``inlier_rmse`` = RMS point-to-point distance of those matches (Open3D's definition, whatever the
method); the Gauss–Newton ``hessian`` of the point-to-surface cost, its ``covariance`` ``σ²·H⁻¹`` and a
:class:`~rbot_registration.degeneracy.DegeneracyReport` (RBOT101 ch. 2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

try:  # pragma: no cover - which branch runs depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

from .closest import SegmentSet, TriangleMesh
from .degeneracy import DegeneracyReport, degeneracy_report
from .errors import ConvergenceError, EmptyInputError, NonFiniteError, RegistrationError
from .kdtree import KdTree, TrackedNearest, single_threaded_blas
from .normals import estimate_normals
from .preprocess import as_points, finite_rows, remove_nonfinite, voxel_downsample

__all__ = ["IcpSettings", "IcpIteration", "IcpResult", "Target", "prepare_target", "icp", "METHODS", "KERNELS"]

METHODS = ("point_to_point", "point_to_plane")
KERNELS = ("none", "huber", "tukey")
_KERNEL_K = {"huber": 1.345, "tukey": 4.685}


# --------------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class IcpSettings:
    """How ICP runs. The defaults register two overlapping scans of one object from a rough start.

    Attributes:
        method: ``"point_to_point"`` (Besl–McKay) or ``"point_to_plane"`` (needs target normals; estimated
            by kd-tree PCA when the target has none).
        max_correspondence_distance: matches farther than this (metres) are ignored; ``inf`` keeps all.
        max_iterations: at most this many updates (>= 1).
        tolerance: RBOT101's ``τ``: stop when the mean-square residual changes by less than this (m²); 0 = off.
        transform_epsilon: stop when the update's twist norm ``|[ω; v]|`` is below this (rad, m); 0 = off.
        trim_fraction: keep this best fraction of the matches, in (0, 1]; 1.0 = no trimming.
        kernel: robust kernel on the residual: ``"none"``, ``"huber"`` or ``"tukey"``.
        kernel_scale: the kernel's threshold ``c`` in metres; ``None`` = adapt it from the residuals (MAD).
        voxel_size: voxel edge (metres) to downsample the source to before matching; 0 = off.
        downsample_target: also downsample the target (point clouds only) at ``voxel_size``.
        normal_k: neighbours for normal estimation (>= 3).
        normal_radius: only neighbours within this distance (metres) for normals; ``None`` = k nearest only.
        degeneracy_threshold: relative eigenvalue below which a motion counts as unconstrained, in (0, 1).
    """

    method: str = "point_to_point"
    max_correspondence_distance: float = math.inf
    max_iterations: int = 50
    tolerance: float = 1e-12
    transform_epsilon: float = 1e-6
    trim_fraction: float = 1.0
    kernel: str = "none"
    kernel_scale: float | None = None
    voxel_size: float = 0.0
    downsample_target: bool = False
    normal_k: int = 30
    normal_radius: float | None = None
    degeneracy_threshold: float = 1e-3

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise RegistrationError(f"method must be one of {METHODS}, got {self.method!r}")
        d = self.max_correspondence_distance
        if not (isinstance(d, (int, float)) and not math.isnan(d) and d > 0):
            raise RegistrationError(f"max_correspondence_distance must be > 0 metres (inf allowed), got {d!r}")
        if isinstance(self.max_iterations, bool) or int(self.max_iterations) != self.max_iterations \
                or self.max_iterations < 1:
            raise RegistrationError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        for name in ("tolerance", "transform_epsilon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise RegistrationError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (0.0 < self.trim_fraction <= 1.0):
            raise RegistrationError(f"trim_fraction must be in (0, 1], got {self.trim_fraction!r}")
        if self.kernel not in KERNELS:
            raise RegistrationError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.kernel_scale is not None and not (math.isfinite(self.kernel_scale) and self.kernel_scale > 0):
            raise RegistrationError(f"kernel_scale must be > 0 metres or None, got {self.kernel_scale!r}")
        if not (math.isfinite(self.voxel_size) and self.voxel_size >= 0):
            raise RegistrationError(f"voxel_size must be >= 0 metres (0 = off), got {self.voxel_size!r}")
        if isinstance(self.normal_k, bool) or int(self.normal_k) != self.normal_k or self.normal_k < 3:
            raise RegistrationError(f"normal_k must be an integer >= 3, got {self.normal_k!r}")
        if self.normal_radius is not None and not (math.isfinite(self.normal_radius) and self.normal_radius > 0):
            raise RegistrationError(f"normal_radius must be > 0 metres or None, got {self.normal_radius!r}")
        if not (0.0 < self.degeneracy_threshold < 1.0):
            raise RegistrationError(f"degeneracy_threshold must be in (0, 1), got {self.degeneracy_threshold!r}")


# --------------------------------------------------------------------------------------------------- target
@dataclass(frozen=True, eq=False)
class Target:
    """An ICP model built once and reused across calls (e.g. every frame of a tracker). Make it with
    :func:`prepare_target`.

    Attributes:
        kind: ``"points"``, ``"mesh"`` or ``"segments"``.
        points: (M, 3) float64 target points (mesh vertices, segment start points for a segment set).
        normals: (M, 3) unit normals of the points, (F, 3) face normals of a mesh, or None. NaN rows (too few
            neighbours) are never matched by point-to-plane.
        tree: :class:`~rbot_registration.kdtree.KdTree` over ``points`` (point clouds only).
        surface: the :class:`TriangleMesh` or :class:`SegmentSet` (surface targets only).
        directions: (S, 3) unit segment directions (segment sets only).
    """

    kind: str
    points: np.ndarray
    normals: np.ndarray | None = None
    tree: KdTree | None = field(default=None, repr=False)
    surface: TriangleMesh | SegmentSet | None = field(default=None, repr=False)
    directions: np.ndarray | None = field(default=None, repr=False)
    # (6, M) rows [points; normals] (transposed), so one gather fetches both as contiguous rows (the
    # point-to-plane arithmetic then runs on whole rows, ~3x faster than on the columns of an (n, 3) array);
    # and whether every normal is usable.
    stacked: np.ndarray | None = field(default=None, repr=False)
    normals_all_valid: bool = field(default=False, repr=False)

    @property
    def has_normals(self) -> bool:
        return self.normals is not None


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def prepare_target(model, normals=None, settings: IcpSettings = IcpSettings()) -> Target:
    """Build the reusable ICP model: drop non-finite points, optionally downsample, estimate normals when
    point-to-plane needs them, build the kd-tree.

    Args:
        model: (M, 3) point cloud, a :class:`TriangleMesh` (point-to-plane uses its face normals) or a
            :class:`SegmentSet` (point-to-point only).
        normals: (M, 3) normals for a point cloud (row for row; need not be unit), or None to estimate them
            (only when ``settings.method == "point_to_plane"``; with ``normal_k`` / ``normal_radius``, oriented
            towards the origin).
        settings: uses ``method``, ``voxel_size`` with ``downsample_target``, ``normal_k``, ``normal_radius``.

    Raises:
        EmptyInputError: no finite target points.
        RegistrationError: bad shapes, normals that do not match the points.
    """
    if isinstance(model, TriangleMesh):
        return Target(kind="mesh", points=model.vertices, normals=model.face_normals, surface=model)
    if isinstance(model, SegmentSet):
        d = model.b - model.a
        ln = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.divide(d, ln, out=np.zeros_like(d), where=ln > 0)
        return Target(kind="segments", points=model.a, surface=model, directions=_readonly(d))
    pts = as_points(model, "target")
    finite = finite_rows(pts)
    all_finite = bool(finite.all())
    nrm = None
    if normals is not None:
        nrm = as_points(normals, "target normals")
        if nrm.shape != pts.shape:
            raise RegistrationError(f"target normals must match the points: normals {nrm.shape} vs points {pts.shape}")
        nrm = nrm if all_finite else nrm[finite]  # normalised into a new array below
    pts = pts.copy() if all_finite else pts[finite]  # a copy: the caller's array is never referenced
    if pts.shape[0] == 0:
        raise EmptyInputError(f"target has no finite points (received {finite.size}, all non-finite or none)")
    if settings.downsample_target and settings.voxel_size > 0:
        pts, inverse = voxel_downsample(pts, settings.voxel_size, return_inverse=True)
        if nrm is not None:
            nrm = np.stack([np.bincount(inverse, weights=nrm[:, j], minlength=pts.shape[0]) for j in range(3)], 1)
    pts = np.ascontiguousarray(pts)
    tree = KdTree(pts)
    if nrm is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            nrm = nrm * (1.0 / np.sqrt(np.einsum("ij,ij->i", nrm, nrm)))[:, None]
    elif settings.method == "point_to_plane":
        nrm = estimate_normals(pts, k=settings.normal_k, radius=settings.normal_radius, tree=tree)
    if nrm is None:
        return Target(kind="points", points=_readonly(pts), tree=tree)
    stacked = np.empty((6, pts.shape[0]))
    stacked[:3], stacked[3:] = pts.T, nrm.T
    stacked = _readonly(stacked)
    return Target(kind="points", points=_readonly(pts), normals=_readonly(nrm), tree=tree, stacked=stacked,
                  normals_all_valid=bool(np.isfinite(nrm).all()))


# --------------------------------------------------------------------------------------------------- result
class IcpIteration(NamedTuple):
    """One ICP iteration, measured after its update: mean-square residual (m², of the method's residual over
    the matches), fitness (matched fraction of the source) and delta (the update's twist norm, rad/m)."""

    mse: float
    fitness: float
    delta: float


@dataclass(frozen=True)
class IcpResult:
    """What ICP found, and how far to trust it.

    Attributes:
        T_target_source: (4, 4) float64, maps source points into the target frame.
        converged: a stopping test (tolerance or transform_epsilon) was met before ``max_iterations``.
        iterations: number of updates made.
        stop_reason: ``"tolerance"``, ``"transform_epsilon"`` or ``"max_iterations"``.
        fitness: matched (non-zero weight) source points / source points used (after dropping non-finite
            points and voxel downsampling).
        inlier_rmse: RMS point-to-point distance of the matches at the solution, metres.
        num_inliers: number of those matches.
        num_source_points: source points used.
        history: one :class:`IcpIteration` per update.
        hessian: (6, 6) Gauss–Newton Hessian ``Σ wᵢ Jᵢᵀ Aᵢ Jᵢ`` at the solution for a left perturbation
            ``T ← exp(ξ^) T``, ``ξ = [ω; v]`` in the target frame about its origin (units: m² for ω-ω, m for
            ω-v, dimensionless for v-v). ``Aᵢ`` is the point-to-surface information of each match: ``n nᵀ``
            when the target has normals (point clouds with normals, meshes), ``I − d dᵀ`` for segments,
            ``I`` for a point cloud without normals (point-to-point: such a Hessian cannot see sliding).
        covariance: (6, 6) ``σ² H⁻¹`` in the same ``[ω; v]`` order (rad², rad·m, m²), ``σ²`` the residual
            variance; the pseudo-inverse over the constrained directions when degenerate (the unconstrained
            ones, listed in ``degeneracy``, get zero, not infinite, variance: read them there).
        degeneracy: classification of ``hessian`` (RBOT101 ch. 2).
        sigma2: ``σ²``, the residual variance per degree of freedom (m²).
    """

    T_target_source: np.ndarray
    converged: bool
    iterations: int
    stop_reason: str
    fitness: float
    inlier_rmse: float
    num_inliers: int
    num_source_points: int
    history: tuple[IcpIteration, ...]
    hessian: np.ndarray
    covariance: np.ndarray
    degeneracy: DegeneracyReport
    sigma2: float


# --------------------------------------------------------------------------------------------------- internals
class _Matches(NamedTuple):
    sel: np.ndarray | None  # indices into the source of the matches (None = all, in order)
    q: np.ndarray  # (n, 3) closest target points
    n: np.ndarray | None  # (n, 3) target normals at the matches (point-to-plane, meshes)
    r: np.ndarray  # (n,) residual of the method (distance, or signed point-to-plane distance)
    d2: np.ndarray  # (n,) squared point-to-point distance
    w: np.ndarray | None  # (n,) kernel weights, None = all ones
    feature: np.ndarray  # (n,) index of the target point / face / segment
    mse: float
    fitness: float
    pT: np.ndarray | None = None  # (3, n) rows of the moved matched source points (point-to-plane)
    # (9, n) point-to-plane work rows: q (0-2), normals (3-5), then three scratch rows that the Gauss-Newton
    # step fills with p × n, so that rows 3-8 are its Jacobian [n; p × n] without a copy.
    rows: np.ndarray | None = None


def _check_init(init) -> np.ndarray:
    T = np.asarray(init, dtype=np.float64)
    if T.shape != (4, 4):
        raise RegistrationError(f"init must be a (4, 4) homogeneous transform, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise NonFiniteError("init holds NaN or infinity")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise RegistrationError("init must be rigid: orthonormal rotation with det +1 and last row [0, 0, 0, 1]")
    return T.copy()


def _exp_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * (K @ K)


def _log_so3_norm(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    if c > 1.0 - 1e-10:  # small angle: |ω| ≈ |vee(R - Rᵀ)| / 2, accurate where arccos is not
        return float(np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0)
    return float(math.acos(max(-1.0, min(1.0, c))))


def _cross_rows(p: np.ndarray, n: np.ndarray, out: np.ndarray) -> None:
    """``out = p × n`` column by column, for (3, n) rows (contiguous rows: ~3x faster than on (n, 3))."""
    tmp = np.empty(p.shape[1])
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(p[j], n[k], out=out[i])
        np.multiply(p[k], n[j], out=tmp)
        out[i] -= tmp


def _kernel_weights(r: np.ndarray, settings: IcpSettings) -> np.ndarray | None:
    if settings.kernel == "none":
        return None
    a = np.abs(r)
    if settings.kernel_scale is not None:
        c = settings.kernel_scale
    else:
        c = _KERNEL_K[settings.kernel] * 1.4826 * float(np.median(a))
        c = max(c, 1e-12)
    if settings.kernel == "huber":
        return np.minimum(1.0, c / np.maximum(a, 1e-300))
    u = a / c
    return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)


def _plane_rows_loop(P, feature, sel, stacked):
    """Point-to-plane work rows of the matches in one pass (compiled by numba when installed): ``rows`` (9, n)
    = [q; n; p - q], ``pT`` (3, n) the moved source points, ``r`` (n,) = n · (p - q). ``sel`` are the source
    rows of the matches, or empty for all of them in order. The same numbers as the numpy path of
    :func:`_match` (the gather, the difference, then the dot product summed in axis order)."""
    m = feature.size
    rows = np.empty((9, m))
    pT = np.empty((3, m))
    r = np.empty(m)
    all_rows = sel.size == 0
    for i in range(m):
        s = i if all_rows else sel[i]
        j = feature[i]
        acc = 0.0
        for a in range(3):
            q = stacked[a, j]
            nv = stacked[a + 3, j]
            p = P[s, a]
            e = p - q
            rows[a, i] = q
            rows[a + 3, i] = nv
            rows[a + 6, i] = e
            pT[a, i] = p
            acc += e * nv
        r[i] = acc
    return rows, pT, r


_plane_rows = _numba.njit(cache=True, nogil=True)(_plane_rows_loop) if _numba is not None else None
_NO_SEL = np.empty(0, dtype=np.int64)


def _cross_covariance_loop(src, sel, q):
    """Centroids ``p̄``, ``q̄`` and ``C = Σ (pᵢ - p̄)(qᵢ - q̄)ᵀ`` of the matched source rows ``src[sel]`` (all
    rows, in order, when ``sel`` is empty) and their matches ``q`` (compiled by numba when installed; two
    passes, centred in the second, so no cancellation for clouds far from the origin)."""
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


_cross_covariance = _numba.njit(cache=True, nogil=True)(_cross_covariance_loop) if _numba is not None else None


def _gather_matches_loop(idx, d2, n, points):
    """The found neighbours (``idx < n``) in one pass (compiled by numba when installed): their source rows,
    target indices, squared distances and (k, 3) target points, in source order."""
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


_gather_matches = _numba.njit(cache=True, nogil=True)(_gather_matches_loop) if _numba is not None else None


def _plane_normal_equations_loop(pT, rows, r):
    """The Gauss–Newton normal equations of :func:`_gauss_newton_step` with unit weights, in two passes
    (compiled by numba when installed): the centroid ``c`` of the (3, n) points ``pT``, then ``H = Σ J Jᵀ``
    and ``g = Σ J r`` with ``J = [n; (p - c) × n]`` (normals in ``rows[3:6]``) accumulated point by point."""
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
        J[0], J[1], J[2] = n0, n1, n2
        J[3], J[4], J[5] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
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


_plane_normal_equations = _numba.njit(cache=True, nogil=True)(_plane_normal_equations_loop) \
    if _numba is not None else None


def _transform_points_loop(src, T, out):
    """``out = R src + t`` row by row (compiled by numba when installed; one pass, no (N, 4) product)."""
    for i in range(src.shape[0]):
        x, y, z = src[i, 0], src[i, 1], src[i, 2]
        for a in range(3):
            out[i, a] = T[a, 0] * x + T[a, 1] * y + T[a, 2] * z + T[a, 3]


_transform_points = _numba.njit(cache=True, nogil=True)(_transform_points_loop) if _numba is not None else None


def _match(P: np.ndarray, tgt: Target, settings: IcpSettings, point_to_plane: bool,
           nearest: TrackedNearest | None = None, final: bool = False) -> _Matches:
    """Correspondences of the moved source ``P`` (n, 3). ``final``: no later iteration is expected to match
    again (the neighbour tracker then skips the bookkeeping that only pays off at a next call; the answer is
    the same either way)."""
    n_src = P.shape[0]
    maxd = settings.max_correspondence_distance
    rows = pT = None
    if tgt.kind == "points":
        if nearest is not None:
            d2, idx = nearest.query(P, final=final)
        else:
            d2, idx = tgt.tree.query(P, k=1, max_distance=maxd, squared=True)
        if not point_to_plane and _gather_matches is not None:  # compiled: one pass
            sel, feature, d2, q = _gather_matches(idx, d2, tgt.tree.n, tgt.points)
            sel = None if sel.size == idx.size else sel
        else:
            found = idx < tgt.tree.n
            if found.all():
                sel, feature = None, idx
            else:
                sel = np.flatnonzero(found)
                feature = idx[sel]
                d2 = d2[sel]
            if point_to_plane and _plane_rows is not None and tgt.normals_all_valid:
                rows, pT, r = _plane_rows(P, feature, _NO_SEL if sel is None else sel, tgt.stacked)
            elif point_to_plane:
                rows = np.empty((9, feature.size))
                np.take(tgt.stacked, feature, axis=1, out=rows[:6], mode="clip")  # q, n ("clip": no buffer)
            else:
                q = np.take(tgt.points, feature, axis=0)
    else:
        res = tgt.surface.closest(P, max_distance=maxd)
        sel = np.flatnonzero(res.index >= 0)
        feature = res.index[sel]
        q = res.points[sel]
        d2 = res.distances[sel] ** 2
        if point_to_plane:
            rows = np.empty((9, feature.size))
            rows[:3], rows[3:6] = q.T, tgt.normals[feature].T
    if point_to_plane and pT is not None:  # done by the compiled kernel
        r2 = None
    elif point_to_plane:
        ok = None if tgt.normals_all_valid else np.isfinite(rows[3]) & (np.abs(rows[3:6]).sum(axis=0) > 0)
        if ok is not None and not ok.all():
            keep = np.flatnonzero(ok)
            sel = keep if sel is None else sel[keep]
            feature, rows, d2 = feature[keep], rows[:, keep], d2[keep]
        pT = np.ascontiguousarray((P if sel is None else P[sel]).T)  # (3, n) rows
        e = np.subtract(pT, rows[:3], out=rows[6:])  # scratch rows
        r = np.einsum("ij,ij->j", e, rows[3:6])
        r2 = None  # r * r, formed only when needed
    else:
        r2 = d2
        r = None
    if r2 is None and (settings.trim_fraction < 1.0 or settings.kernel != "none"):
        r2 = r * r
    if settings.trim_fraction < 1.0 and r2.size:
        keep_n = max(1, int(math.ceil(settings.trim_fraction * r2.size)))
        if keep_n < r2.size:
            keep = np.argpartition(r2, keep_n - 1)[:keep_n]
            keep.sort()
            sel = keep if sel is None else sel[keep]
            feature, d2, r2 = feature[keep], d2[keep], r2[keep]
            if point_to_plane:
                rows, pT, r = rows[:, keep], pT[:, keep], r[keep]
            else:
                q = q[keep]
    if r is None:
        r = np.sqrt(r2)
    w = _kernel_weights(r, settings)
    if w is not None and not (w > 0).all():
        keep = np.flatnonzero(w > 0)
        sel = keep if sel is None else sel[keep]
        feature, d2, r2, r, w = feature[keep], d2[keep], r2[keep], r[keep], w[keep]
        if point_to_plane:
            rows, pT = rows[:, keep], pT[:, keep]
        else:
            q = q[keep]
    if point_to_plane:
        q = rows[:3].T
    need = 6 if point_to_plane else 3
    if r.size < need:
        raise ConvergenceError(
            f"ICP found {r.size} correspondences (need >= {need}) among {n_src} source points within "
            f"max_correspondence_distance={maxd} m: the initial guess is too far off or the distance too small")
    mse = float(r2.mean()) if r2 is not None else float(np.dot(r, r)) / r.size
    return _Matches(sel, q, None if rows is None else rows[3:6].T, r, d2, w, feature, mse, r.size / n_src, pT, rows)


def _mean_rows(a: np.ndarray) -> np.ndarray:
    """Mean of the rows of an (n, 3) array (a BLAS product: ~10x faster than ``a.mean(axis=0)``)."""
    return np.ones(a.shape[0]) @ a / a.shape[0]


def _kabsch_step(src: np.ndarray, m: _Matches, src_centred: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Weighted closed-form (Kabsch/Umeyama, RBOT101 §3.2.1) from the initial source points to their matches.

    ``src_centred``: ``(centroid, src - centroid)`` of the whole source, reused across iterations when every
    point is matched with unit weight."""
    q = m.q
    if m.w is None and _cross_covariance is not None:
        pc, qc, C = _cross_covariance(src, _NO_SEL if m.sel is None else m.sel, q)
    elif m.w is None:
        p = src if m.sel is None else src[m.sel]
        # Centred first: no cancellation for clouds far from the origin. Σ (pᵢ - p̄)(qᵢ - q̄)ᵀ =
        # Σ (pᵢ - p̄) qᵢᵀ - (Σ (pᵢ - p̄)) q̄ᵀ, and the last sum is ~0 (kept: it removes the rounding).
        if m.sel is None and src_centred is not None:
            pc, pcen = src_centred
        else:
            pc = _mean_rows(p)
            pcen = p - pc
        qc = _mean_rows(q)
        C = pcen.T @ q - np.outer(np.ones(pcen.shape[0]) @ pcen, qc)
    else:
        p = src if m.sel is None else src[m.sel]
        wsum = float(m.w.sum())
        pc, qc = m.w @ p / wsum, m.w @ q / wsum
        C = ((p - pc) * m.w[:, None]).T @ (q - qc)
    U, _, Vt = np.linalg.svd(C)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = qc - R @ pc
    return T


def _plane_jacobian(pT: np.ndarray, nT: np.ndarray) -> np.ndarray:
    """(6, n) point-to-plane Jacobian rows ``[p × n; n]`` from (3, n) rows of points and normals."""
    J = np.empty((6, pT.shape[1]))
    _cross_rows(pT, nT, J[:3])
    J[3:] = nT
    return J


def _solve_psd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Minimum-norm solution of ``H x = g`` for a symmetric PSD ``H`` (degenerate directions get no step)."""
    evals, evecs = np.linalg.eigh(H)
    keep = evals > evals[-1] * 1e-12
    return evecs[:, keep] @ ((evecs[:, keep].T @ g) / evals[keep])


def _gauss_newton_step(P: np.ndarray, m: _Matches) -> np.ndarray:
    """One Gauss–Newton step of point-to-plane, as the 4x4 left update ``U`` (``T ← U T``).

    Linearised about the matched points' centroid ``c`` (well conditioned however far the cloud is from the
    origin): ``p' ≈ p + ω × (p - c) + v``, rows ``[(p - c) × n; n]``, residuals ``n · (p - y)``; then
    ``U = (R(ω), c - R c + v)``, i.e. the rotation taken about ``c``. Uses the matches' (3, n) rows ``m.pT``
    of the moved source points (``P`` is the whole moved source, for the signature's sake).
    """
    pT, rows = m.pT, m.rows
    if m.w is None and _plane_normal_equations is not None:
        c, H, g = _plane_normal_equations(pT, rows, m.r)
    else:
        c = pT.sum(axis=1) / pT.shape[1]
        _cross_rows(pT - c[:, None], rows[3:6], rows[6:])
        J = rows[3:]  # [n; (p - c) × n]: the Jacobian with v first, so the twist comes out as [v; ω]
        Jw = J if m.w is None else J * m.w
        H = Jw @ J.T
        g = Jw @ m.r
    xi = -_solve_psd(H, g)[_V_LAST]
    R = _exp_so3(xi[:3])
    U = np.eye(4)
    U[:3, :3] = R
    U[:3, 3] = c - R @ c + xi[3:]
    return U


def _skew(c: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])


def _p2p_hessian(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``Σ wᵢ Jᵢᵀ Jᵢ`` with ``Jᵢ = [−[pᵢ]×, I]`` (the derivative of ``exp(ξ^) pᵢ`` at ξ = 0)."""
    ws = float(w.sum())
    s = w @ p
    S2 = (p * w[:, None]).T @ p if w.min() != w.max() else w[0] * (p.T @ p)  # unit weights: no (n, 3) product
    H = np.zeros((6, 6))
    H[:3, :3] = np.trace(S2) * np.eye(3) - S2
    H[:3, 3:] = _skew(s)
    H[3:, :3] = _skew(s).T
    H[3:, 3:] = ws * np.eye(3)
    return H


_V_LAST = [3, 4, 5, 0, 1, 2]  # reorders a [v; ω] quantity to [ω; v]


def _quality(P: np.ndarray, m: _Matches, tgt: Target, settings: IcpSettings):
    """Hessian (origin twists), covariance, σ² and the degeneracy report at the solution."""
    p = P if m.sel is None else P[m.sel]
    w = np.ones(p.shape[0]) if m.w is None else m.w
    wsum = float(w.sum())
    centroid = w @ p / wsum
    e = p - centroid
    length = math.sqrt(max(float(w @ np.einsum("ij,ij->i", e, e)) / wsum, 1e-24))
    n_match = p.shape[0]
    if m.n is not None or (tgt.kind in ("points", "mesh") and tgt.normals is not None):
        if m.rows is not None:  # point-to-plane matches: finite normals, residuals at hand
            _cross_rows(m.pT, m.rows[3:6], m.rows[6:])
            J = m.rows[3:]  # [n; p × n], v first
            H = ((J if m.w is None else J * w) @ J.T)[np.ix_(_V_LAST, _V_LAST)]
            r = m.r
        else:
            nT = np.ascontiguousarray(tgt.normals[m.feature].T)
            if not np.isfinite(nT).all():
                nT = np.where(np.isfinite(nT), nT, 0.0)
            pT = np.ascontiguousarray(p.T)
            J = _plane_jacobian(pT, nT)
            H = (J if m.w is None else J * w) @ J.T
            r = np.einsum("ij,ij->j", pT - m.q.T, nT)
        dof = n_match - 6
        basis = "point-to-plane"
    elif tgt.kind == "segments":
        d = tgt.directions[m.feature]
        u = _plane_jacobian(np.ascontiguousarray(p.T), np.ascontiguousarray(d.T))  # Jᵢᵀ d = [p × d; d]
        H = _p2p_hessian(p, w) - (u * w) @ u.T
        e = p - m.q
        r = np.sqrt(np.maximum((e * e).sum(axis=1) - np.einsum("ij,ij->i", e, d) ** 2, 0.0))
        dof = 2 * n_match - 6
        basis = "point-to-line"
    else:
        H = _p2p_hessian(p, w)
        r = np.sqrt(m.d2)
        dof = 3 * n_match - 6
        basis = "point-to-point (target without normals: sliding along a surface is not seen)"
    H = 0.5 * (H + H.T)
    sigma2 = float(np.dot(r, r) if m.w is None else w @ (r * r)) / max(dof, 1) * (n_match / wsum)
    report = degeneracy_report(H, centroid, length, wsum, settings.degeneracy_threshold, basis)
    # Covariance σ² H⁺, inverting only the constrained eigen-directions of the normalised Hessian.
    keep = report.eigenvalues > settings.degeneracy_threshold * report.eigenvalues[-1]
    V = report.eigenvectors[:, keep]
    hn_pinv = (V / report.eigenvalues[keep]) @ V.T
    a_inv = np.eye(6)
    a_inv[3:, :3] = _skew(centroid)
    s = np.diag([1.0 / length] * 3 + [1.0] * 3)
    M = a_inv @ s
    cov = sigma2 * (M @ hn_pinv @ M.T) / wsum
    return H, 0.5 * (cov + cov.T), sigma2, report


def _prepare_source(source, settings: IcpSettings) -> np.ndarray:
    src = remove_nonfinite(source)
    if src.shape[0] == 0:
        raise EmptyInputError(f"source has no finite points (received {np.shape(source)})")
    if settings.voxel_size > 0:
        src = voxel_downsample(src, settings.voxel_size)
    return src


# --------------------------------------------------------------------------------------------------- icp
def icp(source, target, settings: IcpSettings = IcpSettings(), init=np.eye(4),
        progress: Callable[[int, IcpIteration], None] | None = None) -> IcpResult:
    """Register ``source`` onto ``target`` by ICP (RBOT101 §3.3, Algorithm 1).

    Args:
        source: (N, 3) points; non-finite rows are dropped first, then ``settings.voxel_size`` applies.
        target: (M, 3) points, a :class:`Target` from :func:`prepare_target` (reuse it across frames), a
            :class:`TriangleMesh` (exact point-to-triangle matches; point-to-plane uses face normals) or a
            :class:`SegmentSet` (point-to-point only).
        settings: :class:`IcpSettings`.
        init: (4, 4) initial ``T_target_source`` (rigid).
        progress: called as ``progress(iteration, IcpIteration)`` after each update.

    Returns:
        :class:`IcpResult` (``converged`` is False if ``max_iterations`` ran out).

    Raises:
        EmptyInputError: no finite source or target points.
        ConvergenceError: too few correspondences (< 3, point-to-plane < 6) within the distance at some
            iteration — no result is invented.
        RegistrationError: bad shapes, settings or init; point-to-plane against a target without normals.
    """
    if not isinstance(settings, IcpSettings):
        raise RegistrationError(f"settings must be an IcpSettings, got {type(settings).__name__}")
    with single_threaded_blas():
        return _icp(source, target, settings, init, progress)


def _icp(source, target, settings: IcpSettings, init, progress) -> IcpResult:
    T = _check_init(init)
    src = _prepare_source(source, settings)
    tgt = target if isinstance(target, Target) else prepare_target(target, settings=settings)
    p2plane = settings.method == "point_to_plane"
    if p2plane and tgt.normals is None:
        raise RegistrationError(
            f"point_to_plane needs target normals; this {tgt.kind} target has none (build it with "
            "prepare_target(points, normals, IcpSettings(method='point_to_plane')) or use a mesh)")
    P = np.empty_like(src)
    if _transform_points is None:
        src_h = np.empty((src.shape[0], 4))  # [src | 1]: one product applies R and t
        src_h[:, :3], src_h[:, 3] = src, 1.0

    def move(T_: np.ndarray) -> None:
        if _transform_points is not None:
            _transform_points(src, T_, P)
        else:
            np.dot(src_h, T_[:3].T, out=P)

    move(T)
    src_centred = None
    if not p2plane:
        c = _mean_rows(src)
        src_centred = (c, src - c)
    nearest = TrackedNearest(tgt.tree, settings.max_correspondence_distance) if tgt.kind == "points" else None
    m = _match(P, tgt, settings, p2plane, nearest)
    mse0 = m.mse
    history: list[IcpIteration] = []
    stop_reason = "max_iterations"
    for it in range(1, settings.max_iterations + 1):
        if p2plane:
            U = _gauss_newton_step(P, m)
            T_new = U @ T
        else:
            T_new = _kabsch_step(src, m, src_centred)
            U = T_new @ np.linalg.inv(T)
        delta = math.hypot(_log_so3_norm(U[:3, :3]), float(np.linalg.norm(U[:3, 3])))
        T = T_new
        move(T)
        # Is this match the last? Certain for the transform test and the cap; for the tolerance test, a guess
        # from the geometric decay of the last two changes of the error (a wrong guess costs speed only).
        final = delta < settings.transform_epsilon or it == settings.max_iterations
        if not final and settings.tolerance > 0 and len(history) >= 2:
            c1 = abs(history[-2].mse - history[-1].mse)
            c0 = abs((history[-3].mse if len(history) >= 3 else mse0) - history[-2].mse)
            final = c0 > 0 and c1 * c1 / c0 < settings.tolerance
        m_new = _match(P, tgt, settings, p2plane, nearest, final=final)
        record = IcpIteration(m_new.mse, m_new.fitness, delta)
        history.append(record)
        if progress is not None:
            progress(it, record)
        if delta < settings.transform_epsilon:
            stop_reason = "transform_epsilon"
        elif abs(m.mse - m_new.mse) < settings.tolerance:
            stop_reason = "tolerance"
        m = m_new
        if stop_reason != "max_iterations":
            break
    H, cov, sigma2, report = _quality(P, m, tgt, settings)
    n_in = int(m.r.size)
    return IcpResult(
        T_target_source=_readonly(T),
        converged=stop_reason != "max_iterations",
        iterations=len(history),
        stop_reason=stop_reason,
        fitness=n_in / src.shape[0],
        inlier_rmse=math.sqrt(float(m.d2.mean())),
        num_inliers=n_in,
        num_source_points=int(src.shape[0]),
        history=tuple(history),
        hessian=_readonly(H),
        covariance=_readonly(cov),
        degeneracy=report,
        sigma2=sigma2,
    )
