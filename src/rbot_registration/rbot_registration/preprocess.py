"""Point-cloud preprocessing before ICP: drop non-finite points, voxel-grid downsampling.

Both functions take ``points: (N, 3)`` array-likes, never mutate them, and return new float64 arrays.

Non-finite points go first. A real Kinect frame is about 12 % NaN (invalid pixels of an organized
640x480 cloud); Open3D keeps NaNs by default, and on such a frame its ICP took 131 s to a wrong answer.
"""
from __future__ import annotations

import numpy as np

from .errors import EmptyInputError, RegistrationError

try:  # pragma: no cover - which branch runs depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

__all__ = ["as_points", "finite_rows", "remove_nonfinite", "voxel_downsample"]


def as_points(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as an (N, 3) float64 array (a view when it already is one), or raise.

    Raises:
        RegistrationError: not an (N, 3) numeric array (the message gives the shape received).
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RegistrationError(f"{name} must be an (N, 3) numeric array, got {type(points).__name__}") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RegistrationError(f"{name} must have shape (N, 3), got {arr.shape}")
    return arr


def finite_rows(arr: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of an (N, 3) float array with no NaN or infinity.

    Fast path: a NaN or infinity makes the row sum non-finite (10x quicker than ``isfinite(...).all(axis=1)``);
    only rows whose sum is not finite (which also catches finite rows whose sum overflows) are checked exactly.
    """
    mask = np.isfinite(arr @ np.ones(arr.shape[1]))
    if not mask.all():
        suspect = np.flatnonzero(~mask)
        mask[suspect] = np.isfinite(arr[suspect]).all(axis=1)
    return mask


def _column_min_max(arr: np.ndarray):
    """Per-column min and max (column by column: much faster than ``min(axis=0)`` on an (N, 3) array)."""
    lo = np.array([arr[:, j].min() for j in range(arr.shape[1])])
    hi = np.array([arr[:, j].max() for j in range(arr.shape[1])])
    return lo, hi


def remove_nonfinite(points, return_mask: bool = False):
    """Drop every row of ``points`` that holds a NaN or an infinity.

    Args:
        points: (N, 3) array-like.
        return_mask: also return the boolean mask of kept rows.

    Returns:
        (M, 3) float64 copy of the finite rows; with ``return_mask``, ``(points, mask (N,) bool)``.
    """
    arr = as_points(points)
    mask = finite_rows(arr)
    kept = arr.copy() if mask.all() else arr[mask]  # a copy either way (a plain one is 3x quicker)
    return (kept, mask) if return_mask else kept


def _voxel_groups_loop(arr, origin, voxel_size, dims):
    """The voxel grouping in one pass (compiled by numba when it is installed): integer cell of each point,
    its voxel found in an open-addressing hash table of the packed cell keys, then the voxels numbered in key
    order and the centroids summed point by point (the same sums in the same order as ``np.bincount``)."""
    n = arr.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = size - 1
    table_key = np.full(size, -1, dtype=np.int64)
    table_id = np.empty(size, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    unique_keys = np.empty(n, dtype=np.int64)
    m = 0
    last_key, last_id = np.int64(-1), np.int64(0)
    for i in range(n):
        c0 = np.int64((arr[i, 0] - origin[0]) / voxel_size)
        c1 = np.int64((arr[i, 1] - origin[1]) / voxel_size)
        c2 = np.int64((arr[i, 2] - origin[2]) / voxel_size)
        key = (c0 * dims[1] + c1) * dims[2] + c2
        if key == last_key:  # neighbours in a scan share voxels: skip the table
            first[i] = last_id
            continue
        h = (key * np.int64(-7046029254386353131)) >> np.int64(20)  # Fibonacci hashing
        slot = h & mask
        while table_key[slot] != -1 and table_key[slot] != key:
            slot = (slot + 1) & mask
        if table_key[slot] == -1:
            table_key[slot] = key
            table_id[slot] = m
            unique_keys[m] = key
            m += 1
        last_key, last_id = key, table_id[slot]
        first[i] = last_id
    order = np.argsort(unique_keys[:m])
    rank = np.empty(m, dtype=np.int64)
    for j in range(m):
        rank[order[j]] = j
    inverse = np.empty(n, dtype=np.int64)
    sums = np.zeros((m, 3))
    counts = np.zeros(m)
    for i in range(n):
        v = rank[first[i]]
        inverse[i] = v
        sums[v, 0] += arr[i, 0]
        sums[v, 1] += arr[i, 1]
        sums[v, 2] += arr[i, 2]
        counts[v] += 1.0
    for j in range(m):
        sums[j, 0] /= counts[j]
        sums[j, 1] /= counts[j]
        sums[j, 2] /= counts[j]
    return sums, inverse


_voxel_groups = _numba.njit(cache=True, nogil=True)(_voxel_groups_loop) if _numba is not None else None


def voxel_downsample(points, voxel_size: float, return_inverse: bool = False):
    """Replace the points in each cubic voxel by their centroid.

    The grid is anchored as Open3D's ``voxel_down_sample`` anchors it (origin at the cloud's minimum corner
    minus half a voxel), so the two give the same voxels; the output order differs (ours is sorted by voxel
    key, Open3D's follows a hash map). With numba installed: one compiled pass with a hash table of the integer
    voxel keys (``_voxel_groups_loop``; ~1.5x faster on a Kinect frame at 1 cm). Else vectorised numpy: a
    per-cell count when the grid is small enough (no sort), else one ``np.unique``; ``np.bincount`` sums. Both
    give the same voxels, order and sums.

    Args:
        points: (N, 3) finite array-like (call :func:`remove_nonfinite` first).
        voxel_size: edge length in metres, > 0.
        return_inverse: also return, for each input point, the row of its voxel in the output.

    Returns:
        (V, 3) float64 centroids; with ``return_inverse``, ``(centroids, inverse (N,) int64)``.

    Raises:
        RegistrationError: bad shape, non-finite points, or a voxel size that is not a positive finite number.
        EmptyInputError: no points.
    """
    arr = as_points(points)
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise RegistrationError(f"voxel_size must be a positive finite number of metres, got {voxel_size!r}")
    if arr.shape[0] == 0:
        raise EmptyInputError("voxel_downsample got no points (shape (0, 3))")
    if not np.isfinite(arr).all():
        raise RegistrationError(
            f"voxel_downsample needs finite points; {int((~finite_rows(arr)).sum())} of "
            f"{arr.shape[0]} rows hold NaN/inf (call remove_nonfinite first)"
        )
    lo, hi = _column_min_max(arr)
    origin = lo - 0.5 * voxel_size
    dims = ((hi - origin) / voxel_size).astype(np.int64) + 1
    if _voxel_groups is not None and float(np.prod(dims.astype(np.float64))) < 2.0**62:
        centroids, inverse = _voxel_groups(np.ascontiguousarray(arr), origin, float(voxel_size), dims)
        return (centroids, inverse) if return_inverse else centroids
    # Per axis, on contiguous columns; >= 0, so truncation is the floor. The largest cell index is that of
    # the largest coordinate (subtraction and division are monotone), so the grid's extent needs no pass.
    cells = [((arr[:, axis] - origin[axis]) / voxel_size).astype(np.int64) for axis in range(3)]
    n_cells = float(np.prod(dims.astype(np.float64)))
    if n_cells < 2.0**62:
        key = cells[0] * dims[1]
        key += cells[1]
        key *= dims[2]
        key += cells[2]
    if n_cells <= max(8.0 * arr.shape[0], 2.0**21):  # a dense grid: count per cell, no sort
        per_cell = np.bincount(key, minlength=int(n_cells))
        occupied = np.flatnonzero(per_cell)
        remap = np.empty(int(n_cells), dtype=np.int64)
        remap[occupied] = np.arange(occupied.size)
        inverse = remap[key]  # voxels numbered in key order, as np.unique would
        counts = per_cell[occupied].astype(np.float64)
    else:
        if n_cells < 2.0**62:
            _, inverse = np.unique(key, return_inverse=True)
        else:  # a huge extent at a tiny voxel: unique rows instead of one packed integer
            _, inverse = np.unique(np.stack(cells, axis=1), axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        counts = np.bincount(inverse).astype(np.float64)
    centroids = np.empty((counts.size, 3))
    for axis in range(3):
        centroids[:, axis] = np.bincount(inverse, weights=arr[:, axis], minlength=counts.size) / counts
    return (centroids, inverse) if return_inverse else centroids
