"""sensor_msgs/PointCloud2 from numpy: the general writer :func:`create_cloud`, :func:`array_to_cloud` (the inverse
of :func:`rbot_msgs_py.pointcloud2.cloud_to_array`) and :func:`create_cloud_xyz`; callers import them
from :mod:`rbot_msgs_py.pointcloud2`.

Clouds are written in host byte order with ``is_bigendian`` to match; ``is_dense`` tells the truth (no NaN in any
float field, x/y/z finite). Colour follows PCL: ``rgb`` is one FLOAT32 whose bits are ``0xAARRGGBB``.
"""
from __future__ import annotations

import array
from typing import Optional, Sequence, Union

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from rbot_msgs_py.files import structured_to_xyz
from rbot_msgs_py.pointcloud2_read import (
    _HOST_BIG,
    _NUMPY_TO_DATATYPE,
    _PACKED_COLOUR,
    DATATYPES,
    PointCloudError,
    dtype_from_fields,
    pack_rgb,
)
from rbot_msgs_py.time import ns_to_time

__all__ = ["fields_from_dtype", "create_cloud", "create_cloud_xyz", "array_to_cloud"]



def fields_from_dtype(dtype: np.dtype) -> list[PointField]:
    """PointFields describing a structured dtype (offsets kept; sub-array fields become count > 1)."""
    if dtype.names is None:
        raise PointCloudError(f"need a structured dtype with named fields, got {dtype}")
    out = []
    for name in dtype.names:
        ft, offset = dtype.fields[name][:2]
        base = ft.base
        code = _NUMPY_TO_DATATYPE.get((base.kind, base.itemsize))
        if code is None or base.names is not None or base.kind not in "fiu":
            raise PointCloudError(
                f"field {name!r} has dtype {ft}; PointCloud2 carries int8..int32, uint8..uint32, float32, float64"
            )
        count = int(np.prod(ft.shape)) if ft.shape else 1
        out.append(PointField(name=name, offset=int(offset), datatype=code, count=count))
    return out


def _make_header(header_or_frame_id: Union[Header, str], stamp_ns: int) -> Header:
    if isinstance(header_or_frame_id, Header):
        h = header_or_frame_id
        return Header(stamp=type(h.stamp)(sec=h.stamp.sec, nanosec=h.stamp.nanosec), frame_id=h.frame_id)
    if not isinstance(header_or_frame_id, str):
        raise PointCloudError(f"header must be a std_msgs/Header or a frame_id str, got {type(header_or_frame_id)}")
    return Header(stamp=ns_to_time(stamp_ns), frame_id=header_or_frame_id)


def _bytes_as_message_data(packed: np.ndarray) -> array.array:
    """One copy of a C-contiguous structured array into the array.array('B') rclpy stores (no per-byte loop)."""
    data = array.array("B")
    if packed.size:
        data.frombytes(np.ascontiguousarray(packed).reshape(-1).view(np.uint8))
    return data


def create_cloud(
    header_or_frame_id: Union[Header, str],
    fields: Optional[Sequence[PointField]],
    points,
    *,
    stamp_ns: int = 0,
    point_step: Optional[int] = None,
) -> PointCloud2:
    """A PointCloud2 from points and a field layout (the general writer).

    header_or_frame_id: a std_msgs/Header (copied), or a frame_id str stamped with ``stamp_ns`` (int ns).
    fields: the PointFields of the layout (any offsets; ``point_step`` defaults to the end of the last field),
        or None to take the layout from ``points``' structured dtype.
    points: a structured array with (at least) those field names, shape ``(N,)`` or organized ``(H, W)``; or,
        when ``fields`` is given, a plain ``(N, k)`` / ``(H, W, k)`` array whose columns fill the fields in
        order (a count-c field takes c columns). Values are cast to the field types.

    The cloud is written in host byte order; ``is_dense`` is True iff no float field (any count) holds a NaN and
    every x/y/z (when present) is finite: readers that trust it (sensor_msgs_py's ``skip_nans``) then skip nothing.
    """
    header = _make_header(header_or_frame_id, stamp_ns)
    pts = np.asarray(points)
    if fields is None:
        if pts.dtype.names is None:
            raise PointCloudError("create_cloud without fields needs a structured array for points")
        fields = fields_from_dtype(pts.dtype)
        if point_step is None:
            point_step = pts.dtype.itemsize
    fields = list(fields)
    if not fields:
        raise PointCloudError("a PointCloud2 needs at least one PointField")
    end = max(f.offset + DATATYPES.get(f.datatype, np.dtype(np.uint8)).itemsize * max(f.count, 1) for f in fields)
    step = end if point_step is None else int(point_step)
    dtype = dtype_from_fields(fields, step, big_endian=_HOST_BIG)

    if pts.dtype.names is not None:
        if pts.ndim not in (1, 2):
            raise PointCloudError(f"structured points must be (N,) or (H, W), got shape {pts.shape}")
        missing = [n for n in dtype.names if n not in pts.dtype.names]
        if missing:
            raise PointCloudError(f"points lack field(s) {missing} named in the PointFields")
        shape = pts.shape
        out = np.zeros(shape, dtype=dtype)
        for name in dtype.names:
            out[name] = pts[name]
    else:
        n_cols = sum(f.count for f in fields)
        if pts.ndim not in (2, 3) or pts.shape[-1] != n_cols:
            raise PointCloudError(
                f"points must be (N, {n_cols}) or (H, W, {n_cols}) for fields "
                f"{[f.name for f in fields]} (counts {[f.count for f in fields]}), got shape {pts.shape}"
            )
        shape = pts.shape[:-1]
        out = np.zeros(shape, dtype=dtype)
        col = 0
        for f in fields:
            block = pts[..., col:col + f.count]
            out[f.name] = block[..., 0] if f.count == 1 else block
            col += f.count
    return _finish_cloud(header, fields, out)


def _finish_cloud(header: Header, fields: Sequence[PointField], out: np.ndarray) -> PointCloud2:
    height, width = (out.shape if out.ndim == 2 else (1, out.shape[0]))
    msg = PointCloud2()
    msg.header = header
    msg.height, msg.width = int(height), int(width)
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in fields]
    msg.is_bigendian = _HOST_BIG
    msg.point_step = out.dtype.itemsize
    msg.row_step = out.dtype.itemsize * int(width)
    msg.is_dense = _is_dense(out)
    msg.data = _bytes_as_message_data(out)
    return msg


def _is_dense(points: np.ndarray) -> bool:
    """No NaN in any float field (sub-array fields too), and x, y, z finite when the layout has them.

    ``rgb``/``rgba`` are left out: PCL packs colour bits into a FLOAT32, and ``0xFFRRGGBB`` (alpha 255) *is* a NaN
    bit pattern, so a float reading of them says nothing about the point."""
    names = [n for n in points.dtype.names if n not in _PACKED_COLOUR]
    if points.size == 0:
        return True
    with np.errstate(invalid="ignore"):
        if any(points[n].dtype.kind == "f" and np.isnan(points[n]).any() for n in names):
            return False
    if all(n in names for n in ("x", "y", "z")):
        _, mask = structured_to_xyz(points, remove_nonfinite=False)
        return bool(mask.all())
    return True


def array_to_cloud(arr: np.ndarray, frame_id: str = "", stamp_ns: int = 0) -> PointCloud2:
    """The inverse of cloud_to_array: a PointCloud2 carrying a structured array's fields, layout and shape.

    arr: structured ``(N,)`` (unorganized) or ``(H, W)`` (organized) array; its offsets and itemsize become the
    PointField offsets and ``point_step``. stamp_ns: int nanoseconds.
    """
    a = np.asarray(arr)
    if a.dtype.names is None:
        raise PointCloudError(f"array_to_cloud needs a structured array, got dtype {a.dtype}")
    if a.ndim not in (1, 2):
        raise PointCloudError(f"array_to_cloud needs shape (N,) or (H, W), got {a.shape}")
    return create_cloud(frame_id, None, a, stamp_ns=stamp_ns)


def create_cloud_xyz(
    xyz: np.ndarray,
    frame_id: str = "",
    stamp_ns: int = 0,
    *,
    rgb: Optional[np.ndarray] = None,
    intensity: Optional[np.ndarray] = None,
    organized_shape: Optional[tuple[int, int]] = None,
) -> PointCloud2:
    """A PointCloud2 of FLOAT32 x, y, z, optionally with a PCL-packed FLOAT32 ``rgb`` and FLOAT32 ``intensity``.

    xyz: (N, 3) metres (any float/int dtype; NaN allowed, then is_dense is False).
    rgb: (N, 3) [r, g, b] uint8-range integers or floats in [0, 1] (see pack_rgb), packed with alpha 255.
    intensity: (N,) values.
    organized_shape: (height, width) with height * width == N to publish an organized cloud.
    Layout: x@0 y@4 z@8, then rgb, then intensity, 4 bytes each; point_step 12, 16 or 20.
    """
    p = np.asarray(xyz)
    if p.ndim != 2 or p.shape[1] != 3:
        raise PointCloudError(f"xyz must be (N, 3), got shape {p.shape}")
    n = p.shape[0]
    names, formats = ["x", "y", "z"], [np.float32] * 3
    columns = [p[:, 0], p[:, 1], p[:, 2]]
    if rgb is not None:
        packed = pack_rgb(rgb)
        if packed.shape[0] != n:
            raise PointCloudError(f"rgb has {packed.shape[0]} rows for {n} points")
        names.append("rgb")
        formats.append(np.float32)
        columns.append(packed)
    if intensity is not None:
        inten = np.asarray(intensity)
        if inten.shape != (n,):
            raise PointCloudError(f"intensity must be ({n},), got shape {inten.shape}")
        names.append("intensity")
        formats.append(np.float32)
        columns.append(inten)
    arr = np.empty(n, dtype=np.dtype({"names": names, "formats": formats}))
    for name, c in zip(names, columns):
        arr[name] = c
    if organized_shape is not None:
        h, w = (int(v) for v in organized_shape)
        if h < 1 or w < 1 or h * w != n:
            raise PointCloudError(f"organized_shape {organized_shape} does not hold {n} points")
        arr = arr.reshape(h, w)
    return array_to_cloud(arr, frame_id, stamp_ns)
