"""Surface normals of a point cloud by local PCA over kd-tree neighbourhoods.

For each point, the normal is the eigenvector of the smallest eigenvalue of the covariance of its neighbours
(the point itself included): the direction in which the neighbourhood is thinnest. Neighbours are the ``k``
nearest, optionally only those within ``radius`` (Open3D's ``KDTreeSearchParamHybrid(radius, max_nn=k)``;
without a radius it is ``KDTreeSearchParamKNN(k)``).

Vectorised: one kd-tree query for all points, covariance stacks by ``np.einsum`` and a batched
``np.linalg.eigh``, in chunks to bound memory. The sign of a PCA normal is arbitrary; we orient every normal
towards a viewpoint (the sensor origin by default), as PCL does, so normals of a scan face the camera.
"""
from __future__ import annotations

import numpy as np

from .errors import EmptyInputError, RegistrationError
from .kdtree import KdTree
from .preprocess import as_points

__all__ = ["estimate_normals"]

_CHUNK = 32768


def estimate_normals(points, k: int = 30, radius: float | None = None, viewpoint=(0.0, 0.0, 0.0),
                     tree: KdTree | None = None, return_curvature: bool = False):
    """Estimate unit normals of ``points`` by PCA of their ``k`` nearest neighbours.

    Args:
        points: (N, 3) finite float64.
        k: neighbours per point, including the point itself, >= 3.
        radius: if given, use only the neighbours within this distance (metres), at most ``k`` of them.
        viewpoint: (3,) point the normals are turned towards (``n · (viewpoint - p) >= 0``); ``None`` leaves
            the PCA sign as it comes.
        tree: a :class:`~rbot_registration.kdtree.KdTree` already built over ``points`` (saves the build).
        return_curvature: also return the surface variation ``λ_min / (λ0 + λ1 + λ2)`` per point.

    Returns:
        (N, 3) float64 unit normals; NaN rows where fewer than 3 neighbours were found (isolated points
        under ``radius``) or the neighbourhood is a single point. With ``return_curvature``, ``(normals,
        curvature (N,))``.

    Raises:
        RegistrationError: bad shape, non-finite points, ``k < 3``, or a non-positive ``radius``.
        EmptyInputError: no points.
    """
    pts = as_points(points)
    if pts.shape[0] == 0:
        raise EmptyInputError("estimate_normals got no points (shape (0, 3))")
    if not np.isfinite(pts).all():
        raise RegistrationError("estimate_normals needs finite points (call remove_nonfinite first)")
    if int(k) != k or k < 3:
        raise RegistrationError(f"k must be an integer >= 3 neighbours, got {k!r}")
    if radius is not None and not (np.isfinite(radius) and radius > 0):
        raise RegistrationError(f"radius must be a positive number of metres or None, got {radius!r}")
    k = int(min(k, pts.shape[0]))
    if tree is None:
        tree = KdTree(pts)
    n = pts.shape[0]
    normals = np.empty((n, 3))
    curvature = np.empty(n)
    bound = np.inf if radius is None else float(radius)
    for start in range(0, n, _CHUNK):
        stop = min(start + _CHUNK, n)
        dist, idx = tree.query(pts[start:stop], k=k, max_distance=bound, squared=True)
        found = np.isfinite(dist)  # misses carry distance inf and index n
        count = found.sum(axis=1)
        idx = np.where(found, idx, 0)
        nbr = pts[idx]  # (c, k, 3)
        w = found.astype(np.float64)
        mean = np.einsum("ck,ckj->cj", w, nbr) / np.maximum(count, 1)[:, None]
        centred = (nbr - mean[:, None, :]) * w[:, :, None]
        cov = np.einsum("cki,ckj->cij", centred, centred)
        evals, evecs = np.linalg.eigh(cov)  # ascending eigenvalues
        nrm = evecs[:, :, 0]
        bad = (count < 3) | ~(evals[:, 1] > 0)
        nrm[bad] = np.nan
        normals[start:stop] = nrm
        total = evals.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            curvature[start:stop] = np.where(bad, np.nan, evals[:, 0] / total)
    if viewpoint is not None:
        view = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        flip = np.einsum("ij,ij->i", normals, view - pts) < 0
        normals[flip] *= -1.0
    return (normals, curvature) if return_curvature else normals
