"""The ICP model: a :class:`Target` built once (kd-tree, normals) and reused across calls, e.g. every frame of a
tracker. :func:`prepare_target` makes it from a point cloud, a :class:`TriangleMesh` or a :class:`SegmentSet`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .closest import SegmentSet, TriangleMesh
from .errors import EmptyInputError, RegistrationError
from .kdtree import KdTree
from .normals import estimate_normals
from .preprocess import as_points, finite_rows, voxel_downsample
from .settings import IcpSettings

__all__ = ["Target", "prepare_target"]


@dataclass(frozen=True, eq=False)
class Target:
    """An ICP model built once and reused across calls. Make it with :func:`prepare_target`.

    Attributes:
        kind: ``"points"``, ``"mesh"`` or ``"segments"``.
        points: (M, 3) float64 target points (mesh vertices, segment start points for a segment set).
        normals: (M, 3) unit normals of the points, (F, 3) face normals of a mesh, or None. NaN rows (too few
            neighbours) are never matched by point-to-plane.
        tree: :class:`~rbot_registration.kdtree.KdTree` over ``points`` (point clouds only).
        surface: the :class:`TriangleMesh` or :class:`SegmentSet` (surface targets only).
        directions: (S, 3) unit segment directions (segment sets only).
        normals_all_valid: every normal is finite (point clouds with normals).
    """

    kind: str
    points: np.ndarray
    normals: np.ndarray | None = None
    tree: KdTree | None = field(default=None, repr=False)
    surface: TriangleMesh | SegmentSet | None = field(default=None, repr=False)
    directions: np.ndarray | None = field(default=None, repr=False)
    normals_all_valid: bool = field(default=False, repr=False)

    @property
    def has_normals(self) -> bool:
        return self.normals is not None


def readonly(a: np.ndarray) -> np.ndarray:
    """``a``, marked read-only (results and targets are never written to after they are made)."""
    a.setflags(write=False)
    return a


def prepare_target(model, normals=None, settings: IcpSettings = IcpSettings()) -> Target:
    """Build the reusable ICP model: drop non-finite points, optionally downsample, estimate normals when
    point-to-plane needs them, build the kd-tree.

    Args:
        model: (M, 3) point cloud, a :class:`TriangleMesh` (point-to-plane uses its face normals) or a
            :class:`SegmentSet` (point-to-point only).
        normals: (M, 3) normals for a point cloud (row for row; need not be unit), or None to estimate them
            (only when ``settings.method`` is ``"point_to_plane"`` or ``"gicp"``; with ``normal_k`` /
            ``normal_radius``, oriented towards the origin).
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
        return Target(kind="segments", points=model.a, surface=model, directions=readonly(d))
    pts, nrm = _finite_cloud(model, normals, settings)
    tree = KdTree(pts)
    if nrm is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            nrm = nrm * (1.0 / np.sqrt(np.einsum("ij,ij->i", nrm, nrm)))[:, None]
    elif settings.method in ("point_to_plane", "gicp"):  # GICP's covariances are planes about the normals
        nrm = estimate_normals(pts, k=settings.normal_k, radius=settings.normal_radius, tree=tree)
    if nrm is None:
        return Target(kind="points", points=readonly(pts), tree=tree)
    return Target(kind="points", points=readonly(pts), normals=readonly(np.ascontiguousarray(nrm)), tree=tree,
                  normals_all_valid=bool(np.isfinite(nrm).all()))


def _finite_cloud(model, normals, settings: IcpSettings) -> tuple[np.ndarray, np.ndarray | None]:
    """The finite target points (a new contiguous array) and their normals (or None), downsampled when asked."""
    pts = as_points(model, "target")
    finite = finite_rows(pts)
    all_finite = bool(finite.all())
    nrm = None
    if normals is not None:
        nrm = as_points(normals, "target normals")
        if nrm.shape != pts.shape:
            raise RegistrationError(f"target normals must match the points: normals {nrm.shape} vs points {pts.shape}")
        nrm = nrm if all_finite else nrm[finite]  # normalised into a new array by the caller
    pts = pts.copy() if all_finite else pts[finite]  # a copy: the caller's array is never referenced
    if pts.shape[0] == 0:
        raise EmptyInputError(f"target has no finite points (received {finite.size}, all non-finite or none)")
    if settings.downsample_target and settings.voxel_size > 0:
        pts, inverse = voxel_downsample(pts, settings.voxel_size, return_inverse=True)
        if nrm is not None:
            nrm = np.stack([np.bincount(inverse, weights=nrm[:, j], minlength=pts.shape[0]) for j in range(3)], 1)
    return np.ascontiguousarray(pts), nrm
