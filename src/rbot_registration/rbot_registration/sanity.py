"""Whether a registration result can be vouched for: the output-quality rule the nodes apply before they call a
result good (issue 13).

A solver's own figures cannot vouch for themselves: with ``max_correspondence_distance = inf`` every source point
is matched, so ICP's fitness is 1.0 for any input, and a cloud of random bytes "converges" with translations of
1e37 m. So the rule judges a result against the *scene*, the model's extent, which the solver does not control:

- the input holds enough finite points of plausible size (``|x| <= MAX_COORDINATE``), not all on one line;
- the transform is finite and rigid;
- the aligned scan overlaps the model: at least ``min_overlap`` of it lies inside the model's bounding box grown
  by :func:`scene_margin`, and the inlier RMSE is at most that margin;
- the Hessian fixes every direction (not degenerate).

:func:`icp_problems` returns the reasons a result fails (empty when it passes); :func:`paired_problems` does the
same for paired registration. A node publishes a result with any reason as an ERROR diagnostic, never as good, and
never seeds tracking from it. Pure numpy: no ROS here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MARGIN_FRACTION", "MAX_COORDINATE", "SceneBounds", "collinear", "icp_problems", "paired_problems",
           "points_problems", "scene_bounds", "scene_margin", "transform_problems"]

#: Metres. No sensor in a robot cell reports a point farther than this; larger values are corrupt data.
MAX_COORDINATE = 1.0e4
#: The overlap margin as a fraction of the model's bounding-box diagonal (when the matching distance is larger).
MARGIN_FRACTION = 0.02
#: sigma_2 <= COLLINEAR_TOL * sigma_1 of the centred points: they lie on one line (or at one point).
COLLINEAR_TOL = 1e-6


@dataclass(frozen=True)
class SceneBounds:
    """The model's axis-aligned bounding box, in the model (target) frame.

    Attributes:
        lower, upper: (3,) corners, metres.
        diagonal: ``|upper - lower|``, metres.
    """

    lower: np.ndarray
    upper: np.ndarray
    diagonal: float


def scene_bounds(points: np.ndarray) -> SceneBounds:
    """Bounds of the finite rows of ``points`` (N, 3); raises ValueError when there are none."""
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)] if p.ndim == 2 and p.shape[1] == 3 else np.empty((0, 3))
    if p.shape[0] == 0:
        raise ValueError(f"scene bounds need finite (N, 3) points, got shape {np.shape(points)}")
    lower, upper = p.min(axis=0), p.max(axis=0)
    return SceneBounds(lower, upper, float(np.linalg.norm(upper - lower)))


def scene_margin(bounds: SceneBounds, max_correspondence_distance: float) -> float:
    """Metres: how far outside the model's box an aligned point may lie and still count as overlapping, and the
    largest sane inlier RMSE: the matching distance, capped at :data:`MARGIN_FRACTION` of the model's diagonal (so
    an infinite matching distance still gives a finite bound). At least 1 mm, for a model that is one point."""
    return max(1e-3, min(max_correspondence_distance, MARGIN_FRACTION * bounds.diagonal))


def collinear(points: np.ndarray, tol: float = COLLINEAR_TOL) -> bool:
    """True when the (N, 3) finite points lie on one line or at one point (or there are fewer than 3)."""
    if points.shape[0] < 3:
        return True
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return not s[0] > 0 or s[1] <= tol * s[0]


def points_problems(points: np.ndarray, min_points: int, max_coordinate: float = MAX_COORDINATE, *,
                    check_collinear: bool = True) -> list[str]:
    """Why the finite (N, 3) input ``points`` cannot give a result to vouch for (empty list: they can).
    ``check_collinear=False`` leaves that test to a core with its own tolerance (paired registration)."""
    n = points.shape[0]
    if n < min_points:
        return [f"{n} finite points, fewer than the {min_points} needed"]
    big = float(np.abs(points).max()) if n else 0.0
    if not big <= max_coordinate:
        return [f"a coordinate of {big:.3g} m is beyond the plausible {max_coordinate:g} m (corrupt data?)"]
    if check_collinear and collinear(points):
        return [f"the {n} points are collinear (or coincident): a rotation about their line is free"]
    return []


def transform_problems(T: np.ndarray, rigid_tol: float = 1e-6) -> list[str]:
    """Why a (4, 4) result is not a finite rigid transform (empty list: it is)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return ["the transform is not finite"]
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > rigid_tol or not np.linalg.det(R) > 0:
        return ["the rotation is not orthonormal"]
    return []


def icp_problems(result, source: np.ndarray, bounds: SceneBounds, *, max_correspondence_distance: float,
                 min_overlap: float) -> list[str]:
    """Why an ICP result cannot be vouched for (empty list: it can).

    Args:
        result: an :class:`~rbot_registration.icp.IcpResult`.
        source: (N, 3) finite scan points that were registered (before downsampling).
        bounds: the model's :func:`scene_bounds`.
        max_correspondence_distance: the setting used (may be inf).
        min_overlap: the smallest fraction of aligned scan points that must lie in the grown model box.
    """
    problems = transform_problems(result.T_target_source)
    if problems:
        return problems
    margin = scene_margin(bounds, max_correspondence_distance)
    if not result.inlier_rmse <= margin:
        problems.append(f"inlier RMSE {result.inlier_rmse:.3g} m exceeds the sane bound {margin:.3g} m")
    T = result.T_target_source
    aligned = source @ T[:3, :3].T + T[:3, 3]
    inside = np.all((aligned >= bounds.lower - margin) & (aligned <= bounds.upper + margin), axis=1)
    overlap = float(inside.mean()) if inside.size else 0.0
    if not overlap >= min_overlap:
        problems.append(f"only {overlap:.3f} of the aligned scan lies within {margin:.3g} m of the model's box "
                        f"(min {min_overlap:g}); translation {np.linalg.norm(T[:3, 3]):.3g} m")
    if result.degeneracy.is_degenerate:
        problems.append(f"degenerate: {'; '.join(result.degeneracy.unconstrained) or 'unconstrained motion'}")
    return problems


def paired_problems(result, model: np.ndarray) -> list[str]:
    """Why a paired result cannot be vouched for (empty list: it can): non-finite figures, a scale that is not
    positive, or an FRE larger than the model itself (nothing was registered, whatever ``max_fre`` allows)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = result.R, result.t
    problems = transform_problems(T)
    extent = scene_bounds(model).diagonal
    if not (math.isfinite(result.s) and result.s > 0):
        problems.append(f"scale {result.s} is not a positive number")
    if not result.fre <= max(extent, 1e-3):
        problems.append(f"FRE {result.fre:.3g} m exceeds the model's own extent {extent:.3g} m")
    return problems
