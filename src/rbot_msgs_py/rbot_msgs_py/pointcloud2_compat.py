"""sensor_msgs_py.point_cloud2's reading interface on rbot's PointCloud2 reader.

``read_points(cloud, field_names=None, skip_nans=False, uvs=None, reshape_organized_cloud=False)``,
``read_points_numpy`` and ``read_points_list`` take the arguments of Jazzy's sensor_msgs_py (5.3) and give the
same results on the clouds it reads correctly, so code written against it ports by changing its import
(``from rbot_msgs_py import pointcloud2 as pc2``). As there:

- a field with ``count = k > 1`` becomes the scalar fields ``name_0`` … ``name_{k-1}``; an unnamed field is
  ``unnamed_field_<i>``; ``field_names`` picks fields (by those names) in the order given;
- ``skip_nans`` drops every point with a NaN in any selected field (infinities are kept);
- ``uvs`` are flat point indices (row-major, ``v * width + u``), applied after ``skip_nans``;
- ``read_points_numpy`` needs the selected fields to share one datatype and returns ``(N, k)`` (or
  ``(height, width, k)``); ``read_points_list`` returns ``Point`` namedtuples of numpy scalars.

Where we differ, and why:

- **row_step padding** is honoured. sensor_msgs_py reads the buffer as ``width * height`` back-to-back points,
  so every row after the first of a row-padded cloud comes out shifted into the padding bytes.
- **The message is never modified.** sensor_msgs_py byteswaps a foreign-endian cloud *in place* (the caller's
  message changes, and a read-only buffer raises); here the swap goes into a copy. Same-endian results are a
  read-only view of the message (sensor_msgs_py's view is writable, so writing to it writes the message).
- **Organized clouds reshape to (height, width).** sensor_msgs_py reshapes to ``(width, height)``, which scrambles
  rows whenever ``width != height``.
- **skip_nans does not trust is_dense.** sensor_msgs_py skips nothing when ``is_dense`` is True, so a cloud that
  claims it wrongly keeps its NaN points; here NaN points are dropped whatever ``is_dense`` says (on a cloud whose
  is_dense is true, as :func:`rbot_msgs_py.pointcloud2.create_cloud` writes it, the two agree).
- **Bad input raises PointCloudError** (a ValueError naming what was wrong) instead of ``assert``, which vanishes
  under ``python -O``: a non-PointCloud2, an unknown field name, mixed datatypes for read_points_numpy,
  ``reshape_organized_cloud`` together with ``skip_nans`` or ``uvs`` (the points no longer fill the grid).
"""
from __future__ import annotations

from collections import namedtuple
from typing import Iterable, List, NamedTuple, Optional

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured
from sensor_msgs.msg import PointCloud2, PointField

from rbot_msgs_py.pointcloud2_read import PointCloudError, _structured_view

__all__ = ["read_points", "read_points_numpy", "read_points_list", "flat_dtype"]

_UNNAMED = "unnamed_field"


def flat_dtype(points: np.ndarray) -> np.dtype:
    """sensor_msgs_py's view of a structured dtype: each ``(k,)`` sub-array field ``f`` as scalars ``f_0``…,
    same offsets and itemsize (so the same bytes are read)."""
    names, formats, offsets = [], [], []
    for name in points.dtype.names:
        ft, offset = points.dtype.fields[name][:2]
        count = int(np.prod(ft.shape)) if ft.shape else 1
        for a in range(count):
            names.append(f"{name}_{a}" if count > 1 else name)
            formats.append(ft.base)
            offsets.append(offset + a * ft.base.itemsize)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": points.dtype.itemsize})


def _named_fields(cloud: PointCloud2) -> list[PointField]:
    return [PointField(name=f.name or f"{_UNNAMED}_{i}", offset=f.offset, datatype=f.datatype, count=f.count)
            for i, f in enumerate(cloud.fields)]


def read_points(cloud: PointCloud2, field_names: Optional[Iterable[str]] = None, skip_nans: bool = False,
                uvs: Optional[Iterable[int]] = None, reshape_organized_cloud: bool = False) -> np.ndarray:
    """The points of ``cloud`` as a structured array, sensor_msgs_py's ``read_points`` (see the module docstring).

    Returns ``(N,)``, or ``(height, width)`` with ``reshape_organized_cloud`` on an organized cloud.
    """
    if not isinstance(cloud, PointCloud2):
        raise PointCloudError(f"read_points needs a sensor_msgs/PointCloud2, got {type(cloud).__name__}")
    grid = _structured_view(cloud, _named_fields(cloud))
    points = grid.view(flat_dtype(grid)).reshape(-1)  # a copy only for a row-padded organized cloud
    if field_names is not None:
        wanted = list(field_names)
        unknown = [n for n in wanted if n not in points.dtype.names]
        if unknown:
            raise PointCloudError(f"fields {unknown} are not in the cloud; it has {list(points.dtype.names)}")
        points = points[wanted]
    organized = reshape_organized_cloud and cloud.height > 1
    if organized and (skip_nans or uvs is not None):
        raise PointCloudError("reshape_organized_cloud cannot keep the (height, width) grid with skip_nans or uvs")
    if skip_nans:
        with np.errstate(invalid="ignore"):
            keep = np.ones(points.shape[0], dtype=bool)
            for name in points.dtype.names:
                keep &= ~np.isnan(points[name])
        points = points[keep]
    if uvs is not None:
        index = uvs if isinstance(uvs, np.ndarray) else np.fromiter(uvs, int)
        points = points[index]
    if organized:
        points = points.reshape(int(cloud.height), int(cloud.width))
    return points


def read_points_numpy(cloud: PointCloud2, field_names: Optional[Iterable[str]] = None, skip_nans: bool = False,
                      uvs: Optional[Iterable[int]] = None, reshape_organized_cloud: bool = False) -> np.ndarray:
    """``(N, k)`` (or ``(height, width, k)``) plain array of the ``k`` selected fields, which must share one
    datatype (sensor_msgs_py's ``read_points_numpy``)."""
    points = read_points(cloud, field_names, skip_nans, uvs, reshape_organized_cloud)
    types = {points.dtype.fields[n][0] for n in points.dtype.names}
    if len(types) > 1:
        raise PointCloudError(f"read_points_numpy needs fields of one datatype, got {sorted(map(str, types))}; "
                              "use read_points for mixed fields")
    return structured_to_unstructured(points)


def read_points_list(cloud: PointCloud2, field_names: Optional[Iterable[str]] = None, skip_nans: bool = False,
                     uvs: Optional[Iterable[int]] = None) -> List[NamedTuple]:
    """One ``Point`` namedtuple per point, fields named as in :func:`read_points` (sensor_msgs_py's
    ``read_points_list``; slow for big clouds, as there)."""
    points = read_points(cloud, field_names, skip_nans, uvs)
    Point = namedtuple("Point", points.dtype.names)
    return [Point._make(p) for p in points]
