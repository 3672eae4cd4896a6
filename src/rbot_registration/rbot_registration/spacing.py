"""The data-derived default of ``max_correspondence_distance`` (a multiple of the model's point spacing), and the
rule that then tells a locked-on registration from a lost one.

With no gate (``inf``) every source point is matched and the fitness is 1.0 whether ICP locked on or not, so
neither fitness nor RMSE can tell a good frame from a lost one. The derived gate is finite and follows the data:

    max_correspondence_distance = SPACING_FACTOR · spacing(target)

``spacing`` is the median distance from a point to its nearest neighbour (over a seeded sample of at most
``SAMPLE`` points) of the target as prepared (after its own downsampling). The target's spacing bounds how far
an aligned scan point lies from its nearest model point (about half a spacing, plus the sensor noise), whatever
the scan's resolution. A surface target (triangle mesh, segments) has no sampling: there the source's spacing
(after voxel downsampling) stands in, as the scale of the data.

The factor (20) leaves room for the noise and for a start some centimetres off: on the simulated table scene
(model sampled at 2.5 mm: a 2.3 cm gate) every one of 30 viewpoints locks on from 3° and 3 cm off; on the real
Kinect scans (1.7 mm at full resolution: 3.3 cm) scans 1 and 2 register to scan 0 with fitness 1.000 / 0.998.

Locked on or lost (:func:`lost_reasons`). A locked-on frame matches nearly all its points (fitness near 1) at an
inlier RMSE near the noise level, at most ~0.11 of the gate on both data sets above. A frame of another scene
either matches few points or, where its planes glue onto the model's, matches many at an RMSE of 0.28-0.56 of
the gate (the real office scan against the table model, 10 starts). So a result counts as lost when its fitness
is below ``min_fitness`` or its inlier RMSE above ``LOST_RMSE_FRACTION`` (0.2) of the gate
(tests/registration/test_accuracy_sim.py). A user who knows better passes a distance.
"""
from __future__ import annotations

import numpy as np

from .kdtree import KdTree

__all__ = ["SPACING_FACTOR", "SAMPLE", "LOST_RMSE_FRACTION", "median_spacing", "derived_max_correspondence_distance",
           "lost_reasons"]

#: The default gate is this many median point spacings.
SPACING_FACTOR = 20.0
#: A registration whose inlier RMSE exceeds this fraction of its gate is lost (module docstring).
LOST_RMSE_FRACTION = 0.2
#: At most this many points are sampled to measure the spacing.
SAMPLE = 2000


def median_spacing(points: np.ndarray, tree: KdTree | None = None, sample: int = SAMPLE, seed: int = 0) -> float:
    """Median nearest-neighbour distance (metres) of (N, 3) finite ``points`` (N >= 2), over a seeded sample of
    at most ``sample`` of them; ``tree`` is a :class:`KdTree` over ``points`` when one is at hand."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise ValueError(f"median_spacing needs (N >= 2, 3) points, got shape {pts.shape}")
    if tree is None:
        tree = KdTree(pts)
    rows = np.arange(pts.shape[0]) if pts.shape[0] <= sample else \
        np.random.default_rng(seed).choice(pts.shape[0], sample, replace=False)
    d, _ = tree.query(pts[rows], k=2)
    nearest = np.asarray(d)[:, 1]
    positive = nearest[nearest > 0]  # duplicated points say nothing of the spacing
    if positive.size == 0:
        raise ValueError(f"median_spacing: all {pts.shape[0]} points coincide")
    return float(np.median(positive))


def derived_max_correspondence_distance(source: np.ndarray, target_points: np.ndarray | None = None,
                                        target_tree: KdTree | None = None) -> float:
    """``SPACING_FACTOR · spacing`` in metres (module docstring): the spacing of ``target_points`` (a point-cloud
    target, with its ``target_tree`` when at hand), or of the (N, 3) ``source`` (after downsampling) when the
    target is a surface (``target_points`` None)."""
    if target_points is not None:
        return SPACING_FACTOR * median_spacing(target_points, target_tree)
    return SPACING_FACTOR * median_spacing(source)


def lost_reasons(fitness: float, inlier_rmse: float, max_correspondence_distance: float,
                 min_fitness: float) -> list[str]:
    """Why a registration is not locked on (empty: it is): fitness below ``min_fitness``, or an inlier RMSE above
    ``LOST_RMSE_FRACTION`` of the gate it was matched with (no bound for an infinite gate)."""
    reasons = []
    if not fitness >= min_fitness:
        reasons.append(f"fitness {fitness:.3f} < min_fitness {min_fitness:g}")
    bound = LOST_RMSE_FRACTION * max_correspondence_distance
    if not inlier_rmse <= bound:
        reasons.append(f"inlier RMSE {inlier_rmse * 1e3:.2f} mm > {LOST_RMSE_FRACTION:g} of the "
                       f"{max_correspondence_distance * 1e3:.1f} mm correspondence distance")
    return reasons
