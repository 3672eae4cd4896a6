"""Point-to-plane tracking of organized depth frames by projective data association, coarse to fine (the
KinectFusion scheme: Newcombe et al. 2011, §3.5; Rusinkiewicz & Levoy 2001 call it "reverse calibration").

A depth camera's frame is an image: its points sit on the pixels of a pinhole camera, whose intrinsics
:func:`pinhole_from_organized` recovers from the points themselves (``u = fx·x/z + cx``, ``v = fy·y/z + cy``,
least squares; a cloud that is not a pinhole image is refused). For each frame the model (a point cloud with
normals, :class:`~rbot_registration.target.Target`) is rendered once into that camera at the starting pose
``init`` (a z-buffer of model point indices, :func:`._projective_kernels.splat_loop`); then every iteration
moves the frame's points by the current estimate ``T``, projects each into the rendered image and matches it
with the nearest of the model points rendered within ``window`` pixels, gated by the correspondence distance
(:func:`._projective_kernels.associate_loop`). No kd-tree is searched: a match costs a few memory reads, so
a whole 640x480 frame is matched in about the time a kd-tree takes for a 160x120 one.

The step is point-to-plane Gauss–Newton, as :func:`rbot_registration.solvers.gauss_newton_step` (linearised
about the matched centroid, ``T ← U T``). The levels are pixel strides of a 640-wide frame (scaled to the
frame's width, at least 1), coarse to fine: by default 16, 8 and 4 (40x30, 80x60 and 160x120 of a VGA frame;
40x30, 80x60 and the whole of a 160x120 frame) with 2, 2 and 3 iterations, KinectFusion's three-level pyramid
(8 and 4 with 3 and 4 iterations gave the same errors against truth and the same gap to a 30-iteration solution,
at a fifth more matching); a level stops early when its update is below ``transform_epsilon`` or 1e-5 (rad, m).
The finest level is not the full frame. A 160x120 sampling is the
resolution whose error and covariance tests/registration holds to the truth, and on rendered VGA frames it fixes
the pose to 0.08 mm / 0.01° (p50; 0.04 mm / 0.005° from 320x240), with an honest covariance (24 frames: median
d² 4.2, inside χ²(6)'s quartiles), at a quarter of the matches. That keeps every level on one thread
(``PARALLEL_FROM``): a parallel region beside a DDS reader taking in the next 3.7 MB frame waits for its slowest
thread.

The result is an :class:`~rbot_registration.icp.IcpResult` with the fields and quality figures
of :func:`~rbot_registration.icp.icp` (:mod:`.quality`: Hessian, cluster-robust covariance, degeneracy) from
the matches at the solution of a 160x120 sampling of the frame (``quality_stride``); ``converged`` says the
last update was below ``settle``.

The matches are not the nearest model points but the nearest among those visible near the pixel: a model
point hidden behind another, or farther than ``window`` pixels, is not a candidate. From a start near the truth
(tracking: the last pose and a constant-velocity prediction) the point-to-plane minimum is the same; from far
off, use :func:`~rbot_registration.icp.icp`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rbot_geometry import se3, so3

from . import _kernels, _plane_kernels
from . import _projective_kernels as _pk
from .errors import ConvergenceError, EmptyInputError, RegistrationError
from .icp import IcpIteration, IcpResult, _check_init, _update_norm, icp
from .matching import Matches, _weigh
from .quality import plane_quality_from_sums, quality
from .settings import IcpSettings
from .solvers import gauss_newton_step, solve_psd
from .spacing import derived_max_correspondence_distance, lost_reasons
from .target import Target, readonly

__all__ = ["Pinhole", "NotPinholeError", "pinhole_from_organized", "organized_points", "ProjectiveTracker", "LEVELS",
           "WEIGHTED_LEVELS"]

LEVELS = ((16, 2), (8, 2), (4, 3))  # (pixel stride in a 640-wide frame, iterations), coarse to fine
WEIGHTED_LEVELS = ((8, 3), (4, 10))  # with a noise model or kernel: IRLS re-weighs each step, and settles slower
LEVEL_DONE = 1e-5  # rad, m: a level stops when its update is below this (or transform_epsilon if larger)
PARALLEL_FROM = 50_000  # points; below, one thread beats a parallel region's start-up and barrier
_CHUNKS = 16
_NO_FEATURE = np.empty(0, dtype=np.int64)
_NO_DIST = np.empty(0)


class NotPinholeError(RegistrationError):
    """An organized cloud whose points do not sit on a pinhole camera's pixels (e.g. a moved copy of a scan):
    projective association cannot use it; :func:`~rbot_registration.icp.icp` can."""


@dataclass(frozen=True)
class Pinhole:
    """A pinhole camera: focal lengths and principal point in pixels, image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    scale: int = 1  # render pixels per frame pixel (:func:`_supersampled`)


def pinhole_from_organized(xyz: np.ndarray, sample: int = 4000, max_pixel_error: float = 0.5) -> Pinhole:
    """The pinhole intrinsics of an organized (H, W, 3) cloud in its camera's optical frame (z forward), by least
    squares of ``u = fx·x/z + cx`` and ``v = fy·y/z + cy`` over up to ``sample`` valid pixels.

    Raises:
        RegistrationError: not (H, W, 3), or fewer than 10 points in front of the camera.
        NotPinholeError: a fit whose worst pixel is off by more than ``max_pixel_error`` (an unorganized or
            moved cloud).
    """
    a = np.asarray(xyz)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 2:
        raise RegistrationError(f"an organized cloud must be (H, W, 3) with H >= 2, got shape {a.shape}")
    h, w = a.shape[:2]
    flat = a.reshape(-1, 3)
    ok = np.flatnonzero(np.isfinite(flat).all(axis=1) & (flat[:, 2] > 0))
    if ok.size < 10:
        raise RegistrationError(f"organized cloud has {ok.size} points in front of the camera (need >= 10)")
    ok = ok[np.linspace(0, ok.size - 1, min(sample, ok.size)).astype(np.int64)]
    p = flat[ok].astype(np.float64)
    out = []
    for coord, pix in ((p[:, 0] / p[:, 2], ok % w), (p[:, 1] / p[:, 2], ok // w)):
        A = np.column_stack([coord, np.ones_like(coord)])
        (f, c0), *_ = np.linalg.lstsq(A, pix.astype(np.float64), rcond=None)
        err = float(np.abs(A @ [f, c0] - pix).max())
        if not (err <= max_pixel_error and f > 0):
            raise NotPinholeError(f"organized cloud is not a pinhole depth image: the fitted projection is off by "
                                    f"{err:.3g} px (at most {max_pixel_error} allowed), focal length {f:.4g}")
        out += [float(f), float(c0)]
    return Pinhole(out[0], out[2], out[1], out[3], w, h)


class ProjectiveTracker:
    """Registers organized depth frames onto one model by projective association (module docstring). It keeps
    state from frame to frame (the camera, the render's buffers): one tracker per thread.

    Args:
        target: a point-cloud :class:`Target` with normals (``prepare_target(points, settings=IcpSettings(
            method="point_to_plane"))``).
        settings: ``max_correspondence_distance`` (None: derived once, from the first frame, as icp derives it),
            ``transform_epsilon`` (a level's early stop), ``degeneracy_threshold``, and ``noise_model`` and
            ``kernel`` (with either, each step's matches are weighed as :func:`~rbot_registration.icp.icp` weighs
            them, :func:`.matching._weigh`, and solved by its weighted Gauss–Newton step); the method is
            point-to-plane.
        levels: ``(pixel stride in a 640-wide frame, iterations)`` pairs, coarse to fine; the last one's matches
            give the quality figures. None: :data:`LEVELS`, or :data:`WEIGHTED_LEVELS` with a noise model or
            kernel.
        window: candidates within this many pixels of the frame of a point's projection.
        settle: ``converged`` when the last update's twist norm is below this (rad, m).
        render_width: the model is rendered at least this wide (an integer multiple of the frame's resolution),
            so that a small frame still sees model points at their own spacing, not one per (wide) pixel.
        quality_stride: the quality figures (fitness, inlier RMSE, Hessian, covariance, degeneracy) come from the
            matches at the solution of every this-many-th pixel of a 640-wide frame (scaled like the levels):
            4 gives 160x120 of a VGA frame, the resolution whose covariance tests/registration holds to the truth.
    """

    def __init__(self, target: Target, settings: IcpSettings = IcpSettings(method="point_to_plane"),
                 levels=None, window: int = 1, settle: float = 1e-4, render_width: int = 640,
                 quality_stride: int = 4) -> None:
        if target.kind != "points" or target.normals is None:
            raise RegistrationError("projective tracking needs a point cloud model with normals (prepare_target("
                                    f"points, settings=IcpSettings(method='point_to_plane'))), got a {target.kind} "
                                    f"target{'' if target.normals is not None else ' without normals'}")
        weighted = settings.noise_model != "none" or settings.kernel != "none"
        levels = tuple((int(s), int(k)) for s, k in (levels or (WEIGHTED_LEVELS if weighted else LEVELS)))
        if not levels or any(s < 1 or k < 1 for s, k in levels):
            raise RegistrationError(f"levels must be (stride >= 1, iterations >= 1) pairs, got {levels}")
        if int(window) != window or window < 0:
            raise RegistrationError(f"window must be an integer >= 0 pixels, got {window!r}")
        self.target, self.levels, self.window, self.settle = target, levels, int(window), float(settle)
        self.render_width, self.quality_stride = int(render_width), int(quality_stride)
        self.settings = replace(settings, method="point_to_plane", bidirectional=False, trim_fraction=1.0)
        self._weighted = weighted
        self.camera: Pinhole | None = None
        self._buffers = None  # the render's (depth, index, image), reused (_render)

    #: Unweighted quality figures from the matches' sums (False: from their arrays, as the weighted path does;
    #: the two agree, tests/registration/test_projective.py)
    _quality_from_sums = True

    def register(self, xyz: np.ndarray, init=np.eye(4)) -> IcpResult:
        """``T_target_source`` of the organized frame ``xyz`` (H, W, 3), any float dtype, NaN = no depth,
        starting from ``init`` (4, 4). Raises RegistrationError (and subclasses) for bad input or too few
        matches (ConvergenceError)."""
        T = _check_init(init)
        a = np.asarray(xyz)
        if a.ndim != 3 or a.shape[2] != 3:
            raise RegistrationError(f"an organized cloud must be (H, W, 3), got shape {a.shape}")
        cam = self.camera
        if cam is None or (cam.height // cam.scale, cam.width // cam.scale) != a.shape[:2]:
            cam = self.camera = _supersampled(pinhole_from_organized(a), self.render_width)
        levels = [organized_points(a, max(1, round(stride * a.shape[1] / 640))) for stride, _ in self.levels]
        if levels[-1].shape[0] == 0:
            raise EmptyInputError(f"organized cloud {a.shape[:2]} has no finite points")
        if self.settings.max_correspondence_distance is None:
            gate = derived_max_correspondence_distance(levels[0], self.target.points, self.target.tree)
            self.settings = replace(self.settings, max_correspondence_distance=gate)
        index = self._render(cam, T)
        T_render_model = se3.inverse(T)
        history: list[IcpIteration] = []
        for src, (_, iterations) in zip(levels, self.levels):
            for _ in range(iterations):
                U, mse, fitness = self._step(src, T, T_render_model, cam, index)
                T = U @ T
                delta = _update_norm(U)
                history.append(IcpIteration(mse, fitness, delta))
                if delta < max(self.settings.transform_epsilon, LEVEL_DONE):
                    break
        q_stride = max(1, round(self.quality_stride * a.shape[1] / 640))
        last_stride = max(1, round(self.levels[-1][0] * a.shape[1] / 640))
        quality_points = levels[-1] if q_stride == last_stride else organized_points(a, q_stride)
        return self._result(quality_points, T, T_render_model, cam, index, history)

    def register_or_nearest(self, xyz: np.ndarray, init=np.eye(4), min_fitness: float = 0.3) -> tuple[IcpResult, str]:
        """icp_node's depth-camera rule: :meth:`register`, and when its result is not one the node would publish
        (not converged, or not locked on by :func:`.spacing.lost_reasons`), kd-tree ICP
        (:func:`~rbot_registration.icp.icp`, the same settings and gate) of the quality sampling from the same
        start. Projective association only sees the model points rendered near each pixel, so its basin is a few
        pixels wide: from a start centimetres or degrees off (a first frame, a jump) it can stop short where
        nearest points do not (half of the 3°/3 cm starts of benchmarks/registration_accuracy.py's rendered
        viewpoints). Returns ``(result, association)``, ``association`` "projective" or "nearest (projective not
        locked on)"."""
        r = self.register(xyz, init)
        if r.converged and not lost_reasons(r.fitness, r.inlier_rmse, r.max_correspondence_distance, min_fitness):
            return r, "projective"
        a = np.asarray(xyz)
        points = organized_points(a, max(1, round(self.quality_stride * a.shape[1] / 640)))
        settings = replace(self.settings, max_correspondence_distance=r.max_correspondence_distance)
        return icp(points, self.target, settings, init), "nearest (projective not locked on)"

    def _render(self, cam: Pinhole, T: np.ndarray) -> np.ndarray:
        """(index, image) of the model rendered at ``T``, in buffers kept from frame to frame (a VGA render is
        12 MB, which the kernel would otherwise map and zero for every frame)."""
        size = cam.width * cam.height
        if self._buffers is None or self._buffers[0].size != size:
            self._buffers = np.empty(size), np.empty(size, dtype=np.int64), np.empty((size, 3))
        depth, index, image = self._buffers  # the splat initialises depth and index, and image where index >= 0
        splat = _pk.splat if _pk.splat is not None else _pk.splat_loop
        splat(self.target.points, se3.inverse(T), cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, depth,
              index, image)
        return index, image

    def _associate(self, src, T, T_render_model, cam, index, feature=_NO_FEATURE, dist2=_NO_DIST):
        c = T[:3, :3] @ (np.ones(src.shape[0]) @ src / src.shape[0]) + T[:3, 3]
        parallel = src.shape[0] >= PARALLEL_FROM
        run = _pk.associate if parallel else _pk.associate_serial
        run = run if run is not None else _pk.associate_loop
        gate = self.settings.max_correspondence_distance
        return c, run(src, T, T_render_model @ T, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, *index,
                      self.target.normals, gate * gate if math.isfinite(gate) else np.inf, self.window * cam.scale, c,
                      _CHUNKS if parallel else 1, feature, dist2)

    def _step(self, src, T, T_render_model, cam, index):
        if self._weighted:  # the matches as icp's, weighed by its noise model and kernel, and its weighted step
            m = self._matches(src, T, T_render_model, cam, index)
            return gauss_newton_step(m), m.mse, m.fitness
        c, (H, g, tot) = self._associate(src, T, T_render_model, cam, index)
        count = int(tot[0])
        if count < 6:
            raise ConvergenceError(f"projective association found {count} matches (need >= 6) among {src.shape[0]} "
                                   f"points within {self.settings.max_correspondence_distance} m: the start is too "
                                   "far off, or the model is not in view")
        xi = -solve_psd(H, g)
        R = so3.exp(xi[:3])
        U = np.eye(4)
        U[:3, :3] = R
        U[:3, 3] = c - R @ c + xi[3:]
        return U, float(tot[1]) / count, count / src.shape[0]

    def _matches(self, src, T, T_render_model, cam, index) -> Matches:
        """The matches of ``src`` moved by ``T`` as :class:`.matching.Matches` (rows, residuals; weighed when the
        settings have a noise model or a kernel)."""
        feature, d2 = self._features(src, T, T_render_model, cam, index)
        M = self.target.points.shape[0]
        sel = np.flatnonzero(feature < M)
        if sel.size < 6:
            raise ConvergenceError(f"projective association found {sel.size} matches (need >= 6) among "
                                   f"{src.shape[0]} points within {self.settings.max_correspondence_distance} m")
        P = src @ T[:3, :3].T + T[:3, 3]
        feat = feature[sel]
        if _kernels.plane_rows is not None:
            rows, pT, r = _kernels.plane_rows(P, feat, sel, self.target.normals, self.target.points, True)
        else:
            rows = np.empty((9, sel.size))
            rows[3:6], rows[6:] = self.target.normals[feat].T, self.target.points[feat].T
            pT = np.ascontiguousarray(P[sel].T)
            rows[:3] = pT - rows[6:]
            r = np.einsum("ij,ij->j", rows[:3], rows[3:6])
        m = Matches(sel, feat, d2[sel], q=rows[6:].T, rows=rows, pT=pT, r=r)
        m = _weigh(m, self.settings, T) if self._weighted else m
        return m._replace(mse=float(m.r @ m.r) / m.r.size, fitness=m.r.size / src.shape[0])

    def _features(self, src, T, T_render_model, cam, index):
        """(each point's match, M for none; its squared distance) at ``T``."""
        feature, d2 = np.empty(src.shape[0], dtype=np.int64), np.empty(src.shape[0])
        self._associate(src, T, T_render_model, cam, index, feature, d2)
        return feature, d2

    def _quality(self, src, T, T_render_model, cam, index):
        """(quality figures, matches, Σ d2) of the matches at ``T``. Unweighted: from their sums, in the compiled
        passes of the lean point-to-plane path (:mod:`.icp_plane`), with no arrays of rows; weighted: from the
        weighed matches (:func:`.quality.quality`)."""
        s = self.settings
        if self._weighted or not self._quality_from_sums:
            m = self._matches(src, T, T_render_model, cam, index)
            return quality(src @ T[:3, :3].T + T[:3, 3], m, self.target, s), m.r.size, float(m.d2.sum())
        feature, d2 = self._features(src, T, T_render_model, cam, index)
        t = self.target
        args = (src, np.ascontiguousarray(T), feature, d2, t.points.shape[0], np.inf, t.normals, t.points)
        pk = _plane_kernels  # without numba, the same loops uncompiled
        H, B, sums = (pk.plane_quality_sums or pk.plane_quality_sums_loop)(*args)
        if sums[0] < 6:
            raise ConvergenceError(f"projective association found {int(sums[0])} matches (need >= 6) among "
                                   f"{src.shape[0]} points within {s.max_correspondence_distance} m")
        gate = s.max_correspondence_distance
        scores = (pk.plane_cell_scores or pk.plane_cell_scores_loop)(*args, gate) if math.isfinite(gate) else None
        return plane_quality_from_sums(H, B, sums, scores, s), int(sums[0]), float(sums[2])

    def _result(self, src, T, T_render_model, cam, index, history) -> IcpResult:
        q, matched, d2_sum = self._quality(src, T, T_render_model, cam, index)
        converged = bool(history) and history[-1].delta < self.settle
        return IcpResult(
            T_target_source=readonly(T), converged=converged, iterations=len(history),
            stop_reason="transform_epsilon" if converged else "max_iterations", fitness=matched / src.shape[0],
            inlier_rmse=math.sqrt(d2_sum / matched), num_inliers=matched, num_source_points=int(src.shape[0]),
            history=tuple(history), hessian=readonly(q.hessian), covariance=readonly(q.covariance),
            degeneracy=q.report, sigma2=q.sigma2,
            max_correspondence_distance=float(self.settings.max_correspondence_distance))


def _supersampled(cam: Pinhole, width: int) -> Pinhole:
    """``cam`` with ``s = ceil(width / cam.width)`` render pixels per pixel: pixel ``u`` spans ``s·u … s·u + s − 1``,
    so ``cx' = s·cx + (s − 1)/2``."""
    k = max(1, -(-width // cam.width))
    return Pinhole(k * cam.fx, k * cam.fy, k * cam.cx + (k - 1) / 2, k * cam.cy + (k - 1) / 2, k * cam.width,
                   k * cam.height, k)


def organized_points(xyz: np.ndarray, stride: int = 1) -> np.ndarray:
    """(n, 3) float64 finite points of every ``stride``-th row and column, in row-major order."""
    sub = xyz[::stride, ::stride].reshape(-1, 3)
    ok = np.isfinite(sub).all(axis=1) & (sub[:, 2] > 0)
    return np.ascontiguousarray(sub[ok], dtype=np.float64)
