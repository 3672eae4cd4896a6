"""Iterative Closest Point (RBOT101 §3.3, Algorithm 1), point-to-point, point-to-plane and GICP.

``T_target_source`` maps source points into the target frame: ``x_target = R x_source + t`` and
``T_a_b @ T_b_c == T_a_c`` (CONVENTIONS.md). The loop is RBOT101's Algorithm 1, one module per step:

1. closest points ``Y_k = C(P_k, X)`` (eq. 3.3.2), gated, trimmed and weighed: :mod:`.matching`. For point
   clouds the search is re-done only for the source points whose nearest neighbour may have changed since the
   last iteration (an exact certificate, :class:`~rbot_registration.kdtree.TrackedNearest`);
2. the registration ``(q_k, d_k) = Q(P_0, Y_k)`` (eq. 3.3.3): :mod:`.solvers` (closed-form Kabsch for
   point-to-point, one Gauss–Newton step for point-to-plane); GICP (plane-to-plane, Segal et al. 2009) has
   its own matcher and step in :mod:`.gicp`;
3. apply it, ``P_{k+1} = q_k(P_0)``, and repeat;

and at the solution, the quality figures: :mod:`.quality`. Settings are :class:`IcpSettings`
(:mod:`.settings`); a reusable model is a :class:`Target` (:mod:`.target`).

Stopping (RBOT101's Algorithm 1 prints the test the wrong way round; see docs/ERRATA.md): iterate while the
mean-square error still drops by more than ``τ`` (Besl & McKay 1992). We stop when
``|d_k − d_{k+1}| < tolerance`` (the absolute value, because a distance gate, trimming or a kernel can change
which points count, so the error need not fall monotonically), or when the update itself is smaller than
``transform_epsilon`` (norm of its twist ``[ω (rad); v (m)]``, as KISS-ICP does), or after ``max_iterations``
(then ``converged`` is False).

With numba installed, the per-point loops (gathers, point-to-plane rows, normal equations, cross-covariance,
moving the source) run compiled (:mod:`._kernels`); without it, their numpy twins give the same answer up to
rounding. Plain point-to-plane against a point cloud (no kernel, trimming, noise model or matching both ways)
then takes :mod:`.icp_plane`: the same matches, steps and figures, from buffers made once (20 bytes a source
point, where the general path makes ~130 bytes of arrays a point at each iteration).

Quality figures at the solution: ``fitness`` = matched (non-zero-weight) source points / source points
used; ``inlier_rmse`` = RMS point-to-point distance of those matches (Open3D's definition, whatever the
method); the Gauss–Newton ``hessian`` of the point-to-surface cost, its ``covariance`` (a cluster-robust
sandwich for point-to-plane, else ``σ²·H⁻¹``) and a
:class:`~rbot_registration.degeneracy.DegeneracyReport` (RBOT101 ch. 2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple

import numpy as np

from rbot_geometry import se3, so3
from rbot_geometry.errors import GeometryError

from . import _kernels, icp_plane
from .both_ways import BothWays
from .degeneracy import DegeneracyReport
from .errors import EmptyInputError, NonFiniteError, RegistrationError
from .gicp import GicpMatcher, GicpMatches, gicp_quality, gicp_step
from .kdtree import TrackedNearest, single_threaded_blas
from .matching import match
from .preprocess import as_points, finite_rows, voxel_downsample
from .quality import quality
from .settings import KERNELS, METHODS, IcpSettings
from .solvers import gauss_newton_step, kabsch_step, mean_rows
from .spacing import derived_max_correspondence_distance
from .target import Target, prepare_target, readonly

__all__ = ["IcpSettings", "IcpIteration", "IcpResult", "Target", "prepare_target", "icp", "METHODS", "KERNELS"]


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
        stop_reason: ``"tolerance"``, ``"transform_epsilon"``, ``"cycle"`` (GICP: the error came back to a value
            of the last 10 iterations, so the matches cycle; :func:`_revisited`) or ``"max_iterations"``.
        fitness: matched (non-zero weight) source points / source points used (after dropping non-finite
            points and voxel downsampling); with ``bidirectional``, matches both ways / points of both clouds.
        inlier_rmse: RMS point-to-point distance of the matches at the solution, metres.
        num_inliers: number of those matches.
        num_source_points: source points used.
        history: one :class:`IcpIteration` per update.
        hessian: (6, 6) Gauss–Newton Hessian ``Σ wᵢ Jᵢᵀ Aᵢ Jᵢ`` at the solution for a left perturbation
            ``T ← exp(ξ^) T``, ``ξ = [ω; v]`` in the target frame about its origin (units: m² for ω-ω, m for
            ω-v, dimensionless for v-v). ``Aᵢ`` is the point-to-surface information of each match: ``n nᵀ``
            when the target has normals (point clouds with normals, meshes), ``I − d dᵀ`` for segments,
            ``I`` for a point cloud without normals (point-to-point: such a Hessian cannot see sliding).
        covariance: (6, 6) in the same ``[ω; v]`` order (rad², rad·m, m²): for point-to-plane matches the
            cluster-robust sandwich ``H⁻¹ B H⁻¹`` (:mod:`.quality`: honest when the residuals' variance differs
            from point to point and neighbours are correlated), else ``σ² H⁻¹`` with ``σ²`` the residual
            variance; the pseudo-inverse over the constrained directions when degenerate (the unconstrained
            ones, listed in ``degeneracy``, get zero, not infinite, variance: read them there).
        degeneracy: classification of ``hessian`` (RBOT101 ch. 2).
        sigma2: ``σ²``, the residual variance per degree of freedom (m²).
        max_correspondence_distance: the gate the matches were held to (metres), derived from the data when the
            settings said ``None``.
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
    max_correspondence_distance: float = math.inf  # the gate used (derived when the settings said None)


def icp(source, target, settings: IcpSettings = IcpSettings(), init=np.eye(4),
        progress: Callable[[int, IcpIteration], None] | None = None) -> IcpResult:
    """Register ``source`` onto ``target`` by ICP (RBOT101 §3.3, Algorithm 1).

    Args:
        source: (N, 3) points; non-finite rows are dropped first, then ``settings.voxel_size`` applies. With
            ``settings.bidirectional``, also a point-cloud :class:`Target` with normals (used as it is).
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
        ConvergenceError: too few correspondences (< 3, point-to-plane and GICP < 6) within the distance at some
            iteration — no result is invented.
        RegistrationError: bad shapes, settings or init; point-to-plane against a target without normals, GICP
            against a surface.
    """
    if not isinstance(settings, IcpSettings):
        raise RegistrationError(f"settings must be an IcpSettings, got {type(settings).__name__}")
    with single_threaded_blas():
        return _icp(source, target, settings, init, progress)



def _check_init(init) -> np.ndarray:
    T = np.asarray(init, dtype=np.float64)
    if T.shape != (4, 4):
        raise RegistrationError(f"init must be a (4, 4) homogeneous transform, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise NonFiniteError("init holds NaN or infinity")
    try:
        se3.check_rigid(T, atol=1e-6, name="init")
    except GeometryError as exc:
        raise RegistrationError(f"init must be rigid: {exc}") from exc
    return T.copy()


def _prepare_source(source, settings: IcpSettings) -> np.ndarray:
    if isinstance(source, Target):
        if not settings.bidirectional or source.kind != "points":
            raise RegistrationError("a Target source (a point cloud with normals) is for bidirectional ICP; "
                                    "otherwise pass the (N, 3) points")
        return source.points
    arr = as_points(source, "source")
    finite = finite_rows(arr)
    # icp never writes to the source: the caller's finite float64 rows are used as they are, not copied
    src = np.ascontiguousarray(arr) if finite.all() else arr[finite]
    if src.shape[0] == 0:
        raise EmptyInputError(f"source has no finite points (received {np.shape(source)})")
    if settings.voxel_size > 0:
        src = voxel_downsample(src, settings.voxel_size)
    return src


def _mover(src: np.ndarray) -> tuple[np.ndarray, Callable[[np.ndarray], None]]:
    """The moved source ``P`` (N, 3) and ``move(T)``, which writes ``T @ src`` into it."""
    P = np.empty_like(src)
    if _kernels.transform_points is not None:
        return P, lambda T: _kernels.transform_points(src, T, P)
    src_h = np.empty((src.shape[0], 4))  # [src | 1]: one product applies R and t
    src_h[:, :3], src_h[:, 3] = src, 1.0
    return P, lambda T: np.dot(src_h, T[:3].T, out=P)


def _update_norm(U: np.ndarray) -> float:
    """``|[ω; v]|`` of an update ``U`` (rad, m), ``ω`` its rotation vector."""
    return math.hypot(float(np.linalg.norm(so3.log(U[:3, :3]))), float(np.linalg.norm(U[:3, 3])))


def _likely_last(history: list[IcpIteration], mse0: float, delta: float, it: int, settings: IcpSettings) -> bool:
    """Is the next match the last? Certain for the transform test and the cap; for the tolerance test, a guess
    from the geometric decay of the last two changes of the error (a wrong guess costs speed only)."""
    if delta < settings.transform_epsilon or it == settings.max_iterations:
        return True
    if settings.tolerance > 0 and len(history) >= 2:
        c1 = abs(history[-2].mse - history[-1].mse)
        c0 = abs((history[-3].mse if len(history) >= 3 else mse0) - history[-2].mse)
        return c0 > 0 and c1 * c1 / c0 < settings.tolerance
    return False


def _revisited(history: list[IcpIteration], span: int = 10) -> bool:
    """Has the error come back to a value of the last ``span`` iterations (to 1e-10)? Then the matches cycle
    through a few sets whose minima differ by rounding-level steps, and more iterations only repeat them."""
    last = history[-1].mse
    return any(abs(h.mse - last) <= 1e-10 * abs(last) for h in history[-span - 1:-1])


def _both_ways(source, src: np.ndarray, tgt: Target, settings: IcpSettings) -> BothWays | None:
    """The matcher of ``settings.bidirectional`` (None without it): both clouds with normals."""
    if not settings.bidirectional:
        return None
    if tgt.kind != "points":
        raise RegistrationError(f"bidirectional needs a point cloud target, got a {tgt.kind} target")
    if not isinstance(source, Target):
        source = prepare_target(src, settings=replace(settings, downsample_target=False))
    if source.normals is None:
        raise RegistrationError("bidirectional needs the source's normals; this source Target has none")
    return BothWays(source, tgt, settings)


def _icp(source, target, settings: IcpSettings, init, progress) -> IcpResult:
    T = _check_init(init)
    src = _prepare_source(source, settings)
    tgt = target if isinstance(target, Target) else prepare_target(target, settings=settings)
    if settings.max_correspondence_distance is None:
        gate = derived_max_correspondence_distance(src, tgt.points if tgt.kind == "points" else None, tgt.tree)
        settings = replace(settings, max_correspondence_distance=gate)
    p2plane = settings.method == "point_to_plane"
    if p2plane and tgt.normals is None:
        raise RegistrationError(
            f"point_to_plane needs target normals; this {tgt.kind} target has none (build it with "
            "prepare_target(points, normals, IcpSettings(method='point_to_plane')) or use a mesh)")
    both = _both_ways(source, src, tgt, settings)
    gicp = GicpMatcher(src, tgt, settings) if settings.method == "gicp" else None
    # plain point-to-plane on a cloud: matches in buffers made once (icp_plane; the same answer, less memory)
    plane = icp_plane.PlaneMatcher(src, tgt, settings) if icp_plane.applies(settings, tgt) else None
    P, move = _mover(src) if plane is None else (None, lambda T: None)  # the lean path stores no moved copy
    move(T)
    src_centred = None if p2plane or gicp else (mean_rows(src), src - mean_rows(src))
    tracked = tgt.kind == "points" and plane is None
    nearest = TrackedNearest(tgt.tree, settings.max_correspondence_distance) if tracked else None

    def match_at(T, final=False):
        if gicp is not None:
            return gicp.match(P, T, final)
        if plane is not None:
            return plane.match(T, final)
        return match(P, tgt, settings, nearest, final=final, T=T) if both is None else both.match(T, final)

    m = match_at(T)
    mse0 = m.mse
    history: list[IcpIteration] = []
    stop_reason = "max_iterations"
    for it in range(1, settings.max_iterations + 1):
        if gicp is not None:
            U = gicp_step(P, m)
            T_new = U @ T
        elif p2plane:
            U = gauss_newton_step(m) if plane is None else plane.step(m)
            T_new = U @ T
        else:
            T_new = kabsch_step(src, m, src_centred)
            U = T_new @ se3.inverse(T)
        delta = _update_norm(U)
        T = T_new
        move(T)
        mse = m.mse
        del m  # only its error is needed from here on: one set of matches alive at a time (peak memory)
        m = match_at(T, final=_likely_last(history, mse0, delta, it, settings))
        history.append(IcpIteration(m.mse, m.fitness, delta))
        if progress is not None:
            progress(it, history[-1])
        if delta < settings.transform_epsilon:
            stop_reason = "transform_epsilon"
        elif abs(mse - m.mse) < settings.tolerance:
            stop_reason = "tolerance"
        elif gicp is not None and _revisited(history):
            stop_reason = "cycle"
        if stop_reason != "max_iterations":
            break
    if plane is not None:
        return _result(T, stop_reason, history, (src.shape[0],) * 2,
                       (plane.quality(T, settings), m.count, m.d2_sum / m.count), settings)
    if both is not None:  # the matches' points are both ways' (pT), and fitness counts both clouds
        P = np.ascontiguousarray(m.pT.T)
    counts = (src.shape[0], src.shape[0] if both is None else both.size)
    q = gicp_quality(P, m, settings) if isinstance(m, GicpMatches) else quality(P, m, tgt, settings)
    return _result(T, stop_reason, history, counts, (q, int(m.r.size), float(m.d2.mean())), settings)


def _result(T, stop_reason, history, counts: tuple[int, int], figures, settings: IcpSettings) -> IcpResult:
    """``counts``: (source points used, points the fitness counts: the source's, or both clouds' both ways);
    ``figures``: (:class:`~rbot_registration.quality.Quality`, matches, their mean squared distance)."""
    q, n_in, mean_d2 = figures
    return IcpResult(
        T_target_source=readonly(T),
        converged=stop_reason != "max_iterations",
        iterations=len(history),
        stop_reason=stop_reason,
        fitness=n_in / counts[1],
        inlier_rmse=math.sqrt(mean_d2),
        num_inliers=n_in,
        num_source_points=int(counts[0]),
        history=tuple(history),
        hessian=readonly(q.hessian),
        covariance=readonly(q.covariance),
        degeneracy=q.report,
        sigma2=q.sigma2,
        max_correspondence_distance=float(settings.max_correspondence_distance),
    )
