"""sensor_msgs/PointCloud2 <-> numpy structured arrays.

Reading (:func:`cloud_to_array`) builds a structured dtype from the PointFields (every datatype INT8…FLOAT64,
``count > 1`` as sub-array fields, arbitrary offsets, ``point_step`` padding, ``row_step`` padding,
``is_bigendian``) and returns a **read-only view of the message's own buffer** whenever the byte order is the
host's. Only a foreign byte order forces a copy (byteswapped into a new array). The message is never modified.

Shapes: organized clouds (``height > 1``) give ``(height, width)``; unorganized ones ``(width,)``.

Writing (:func:`array_to_cloud`, :func:`create_cloud`, :func:`create_cloud_xyz`) packs host-order,
``is_bigendian`` matching the host. Colour follows the PCL convention: ``rgb`` is one FLOAT32 field whose four
bytes hold the uint32 ``0xAARRGGBB`` (alpha 255 when written here); ``rgba`` may be UINT32 or FLOAT32.

Malformed messages raise :class:`PointCloudError`, naming the problem and the numbers involved.

sensor_msgs_py's reading interface (``read_points``, ``read_points_numpy``, ``read_points_list``) is offered here
too, so code written against ``sensor_msgs_py.point_cloud2`` ports by changing its import; it lives in
:mod:`rbot_msgs_py.pointcloud2_compat`, which says where and why its results differ.
"""
from __future__ import annotations

import array
import sys
from typing import Optional, Sequence, Union

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from rbot_msgs_py.files import PointFieldError, structured_to_xyz
from rbot_msgs_py.time import ns_to_time

__all__ = [
    "PointCloudError",
    "DATATYPES",
    "dtype_from_fields",
    "fields_from_dtype",
    "cloud_to_array",
    "cloud_to_xyz",
    "unpack_rgb",
    "unpack_rgba",
    "pack_rgb",
    "create_cloud",
    "create_cloud_xyz",
    "array_to_cloud",
    "fiducials_from_cloud",
    "read_points",  # noqa: F822 (module __getattr__, below)
    "read_points_numpy",  # noqa: F822
    "read_points_list",  # noqa: F822
]
_COMPAT = ("read_points", "read_points_numpy", "read_points_list")
_PACKED_COLOUR = ("rgb", "rgba")

_HOST_BIG = sys.byteorder == "big"
#: The largest marker id a fiducial cloud may carry (a float64 holds every integer up to 2**53 exactly).
MAX_FIDUCIAL_ID = 2**31 - 1


class PointCloudError(ValueError):
    """A PointCloud2 is malformed (sizes, datatypes, missing fields) or cannot be built from the given arrays."""


#: PointField datatype constant -> numpy type (host order; byte order is applied per message).
DATATYPES: dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}
_NUMPY_TO_DATATYPE = {(dt.kind, dt.itemsize): code for code, dt in DATATYPES.items()}
_DATATYPE_NAMES = {
    PointField.INT8: "INT8", PointField.UINT8: "UINT8", PointField.INT16: "INT16", PointField.UINT16: "UINT16",
    PointField.INT32: "INT32", PointField.UINT32: "UINT32", PointField.FLOAT32: "FLOAT32",
    PointField.FLOAT64: "FLOAT64",
}


# ---------------------------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------------------------

def dtype_from_fields(fields: Sequence[PointField], point_step: int, *, big_endian: bool = False) -> np.dtype:
    """The structured dtype of one point: named fields at their offsets, itemsize ``point_step``.

    Raises PointCloudError for an unknown datatype, a zero count, duplicate or empty names, or a field that
    runs past ``point_step``.
    """
    order = ">" if big_endian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if f.datatype not in DATATYPES:
            raise PointCloudError(
                f"PointField {f.name!r} has unknown datatype {f.datatype}; known: "
                + ", ".join(f"{v}={k}" for k, v in sorted(_DATATYPE_NAMES.items()))
            )
        if f.count < 1:
            raise PointCloudError(f"PointField {f.name!r} has count {f.count}; it must be >= 1")
        if not f.name:
            raise PointCloudError(f"a PointField at offset {f.offset} has an empty name")
        if f.name in names:
            raise PointCloudError(f"PointField name {f.name!r} appears twice in {[g.name for g in fields]}")
        base = DATATYPES[f.datatype].newbyteorder(order)
        end = f.offset + base.itemsize * f.count
        if end > point_step:
            raise PointCloudError(
                f"point_step {point_step} is smaller than its fields: {f.name!r} "
                f"({_DATATYPE_NAMES[f.datatype]} x{f.count} at offset {f.offset}) ends at byte {end}"
            )
        names.append(f.name)
        formats.append(base if f.count == 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _message_buffer(data) -> memoryview:
    """A flat byte memoryview of msg.data without copying (array.array('B'), bytes, bytearray, numpy...)."""
    try:
        view = memoryview(data)
    except TypeError:  # a plain list of ints (only possible when the message skipped field checks)
        return memoryview(bytes(data))
    if view.ndim != 1 or view.itemsize != 1:
        view = view.cast("B")
    return view


def cloud_to_array(msg: PointCloud2) -> np.ndarray:
    """The points of a PointCloud2 as a structured array with one field per PointField.

    Returns shape ``(height, width)`` if ``height > 1`` else ``(width,)``, in host byte order. When the
    message's byte order is the host's, the result is a read-only view of ``msg.data`` (zero-copy, padding and
    ``row_step`` gaps skipped by strides); otherwise it is a byteswapped copy. ``msg`` is never modified.

    Raises PointCloudError when ``data`` is shorter than ``row_step * height``, ``row_step`` is shorter than
    ``width * point_step``, ``point_step`` is smaller than its fields, or a datatype/count is invalid.
    """
    return _structured_view(msg, msg.fields)


def _structured_view(msg: PointCloud2, fields: Sequence[PointField]) -> np.ndarray:
    """cloud_to_array of ``msg``'s buffer read with the layout ``fields`` (msg.fields, or a renamed copy)."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    big = bool(msg.is_bigendian)
    dtype = dtype_from_fields(fields, point_step, big_endian=big)
    shape = (height, width) if height > 1 else (height * width,)
    if height * width == 0:
        return np.empty(shape, dtype=dtype.newbyteorder("="))
    if point_step <= 0:
        raise PointCloudError(f"point_step is {point_step} for a cloud of {width}x{height} points")
    if row_step < width * point_step:
        raise PointCloudError(
            f"row_step {row_step} is shorter than width {width} x point_step {point_step} = {width * point_step}"
        )
    buf = _message_buffer(msg.data)
    need = row_step * (height - 1) + width * point_step  # the last row's padding may be absent...
    if buf.nbytes < row_step * height:  # ...but the message contract is row_step * height, so insist on it
        raise PointCloudError(
            f"data has {buf.nbytes} bytes, shorter than row_step {row_step} x height {height} = {row_step * height}"
            f" (needs at least {need} for the points themselves)"
        )
    if height > 1:
        view = np.ndarray(shape, dtype=dtype, buffer=buf, offset=0, strides=(row_step, point_step))
    else:
        view = np.ndarray(shape, dtype=dtype, buffer=buf, offset=0, strides=(point_step,))
    if big != _HOST_BIG:
        return view.astype(dtype.newbyteorder("="))  # a copy: the message stays as it came
    view.flags.writeable = False  # the caller gets a window onto the message, not a way to change it
    return view


def cloud_to_xyz(msg: PointCloud2, *, remove_nonfinite: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """x, y, z of a PointCloud2 as float64, and the finite mask.

    Returns ``(xyz, finite_mask)``: ``finite_mask`` is ``(height * width,)`` bool over every point in row-major
    order (True where x, y and z are all finite); ``xyz`` is ``(M, 3)`` float64 of the finite points
    (``remove_nonfinite=True``, the default, whatever ``is_dense`` claims) or ``(height * width, 3)`` of all
    points. Same implementation as :func:`rbot_msgs_py.files.structured_to_xyz`.

    Raises PointCloudError for a malformed message or missing/non-scalar x, y, z fields.
    """
    arr = cloud_to_array(msg)
    _check_xyz_apart(msg.fields)
    try:
        return structured_to_xyz(arr, remove_nonfinite=remove_nonfinite)
    except PointFieldError as exc:
        raise PointCloudError(f"PointCloud2 (frame {msg.header.frame_id!r}): {exc}") from exc


def _check_xyz_apart(fields: Sequence[PointField]) -> None:
    """Raise PointCloudError when the bytes of the x, y and z fields overlap: such a cloud reads as points on a
    plane or a line that no sensor measured (issue 13 found them registered as good)."""
    spans = {f.name: (f.offset, f.offset + DATATYPES[f.datatype].itemsize * f.count)
             for f in fields if f.name in ("x", "y", "z") and f.datatype in DATATYPES}
    names = sorted(spans)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if spans[a][0] < spans[b][1] and spans[b][0] < spans[a][1]:
                raise PointCloudError(f"PointFields {a!r} (bytes {spans[a][0]}..{spans[a][1]}) and {b!r} "
                                      f"(bytes {spans[b][0]}..{spans[b][1]}) overlap")


def _packed_colour(arr_or_field: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """The packed colour as (N,) uint32, from a structured array (first of `names`) or the field itself."""
    a = np.asarray(arr_or_field)
    if a.dtype.names is not None:
        name = next((n for n in names if n in a.dtype.names), None)
        if name is None:
            raise PointCloudError(f"point array has no colour field {list(names)}; fields: {list(a.dtype.names)}")
        a = a[name]
    if a.dtype.itemsize != 4 or a.dtype.kind not in "fiu":
        raise PointCloudError(f"packed colour must be 4-byte float32/uint32 per point, got dtype {a.dtype}")
    return np.ascontiguousarray(a).reshape(-1).astype(a.dtype.newbyteorder("="), copy=False).view(np.uint32)


def unpack_rgb(arr_or_field: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 [r, g, b] from a packed colour (PCL: uint32 bits ``0x00RRGGBB``, often stored in a float32).

    arr_or_field: a structured point array with an ``rgb`` (or else ``rgba``) field, or that field itself,
    float32 or uint32, any shape (flattened row-major).
    """
    v = _packed_colour(arr_or_field, ("rgb", "rgba"))
    out = np.empty((v.shape[0], 3), dtype=np.uint8)
    out[:, 0] = (v >> 16) & 0xFF
    out[:, 1] = (v >> 8) & 0xFF
    out[:, 2] = v & 0xFF
    return out


def unpack_rgba(arr_or_field: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 [r, g, b, a] from a packed colour (PCL: uint32 bits ``0xAARRGGBB``); see unpack_rgb."""
    v = _packed_colour(arr_or_field, ("rgba", "rgb"))
    out = np.empty((v.shape[0], 4), dtype=np.uint8)
    out[:, 0] = (v >> 16) & 0xFF
    out[:, 1] = (v >> 8) & 0xFF
    out[:, 2] = v & 0xFF
    out[:, 3] = v >> 24
    return out


def pack_rgb(rgb: np.ndarray, alpha: Union[int, np.ndarray] = 255) -> np.ndarray:
    """(N,) float32 holding the PCL-packed ``0xAARRGGBB`` bits, from (N, 3) [r, g, b] (or (N, 4) with alpha).

    rgb: integers 0..255 (any integer dtype), or floats 0..1 (scaled by 255 and rounded).
    Raises PointCloudError for a wrong shape or values outside the range.
    """
    c = np.asarray(rgb)
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise PointCloudError(f"rgb must be (N, 3) or (N, 4), got shape {c.shape}")
    if c.dtype.kind == "f":
        if not np.all(np.isfinite(c)) or c.size and (c.min() < 0.0 or c.max() > 1.0):
            raise PointCloudError("float rgb must be finite and in [0, 1]")
        c = np.rint(c * 255.0)
    elif c.dtype.kind not in "iub":
        raise PointCloudError(f"rgb must be integers 0..255 or floats 0..1, got dtype {c.dtype}")
    elif c.size and (c.min() < 0 or c.max() > 255):
        raise PointCloudError(f"integer rgb must be in 0..255, got range [{c.min()}, {c.max()}]")
    c = c.astype(np.uint32)
    a = c[:, 3] if c.shape[1] == 4 else np.broadcast_to(np.uint32(alpha), (c.shape[0],))
    packed = (a << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return packed.astype(np.uint32).view(np.float32)


# ---------------------------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------------------------
# fiducials
# ---------------------------------------------------------------------------------------------------------------

def fiducials_from_cloud(msg: PointCloud2, id_field: str = "id") -> tuple[np.ndarray, np.ndarray, bool]:
    """Measured markers of a PointCloud2: ``(xyz (M, 3) float64, ids (M,) int64, has_ids)``.

    Id convention (README, paired_registration_node): a numeric field named ``id_field`` (any integer type, or a
    float holding an integer) gives each point's marker id (the model's row); without it point ``i`` is marker
    ``i`` and a NaN point marks an unseen marker, as for a PoseArray
    (:func:`rbot_msgs_py.geometry.fiducials_from_pose_array`).
    Non-finite points are left out. Raises PointCloudError for a malformed cloud or ids that are not non-negative
    integers.
    """
    arr = cloud_to_array(msg).reshape(-1)
    try:
        xyz, finite = structured_to_xyz(arr, remove_nonfinite=False)
    except ValueError as exc:
        raise PointCloudError(f"fiducial cloud: {exc}") from None
    has_ids = arr.dtype.names is not None and id_field in arr.dtype.names
    if has_ids:
        raw = np.asarray(arr[id_field], dtype=np.float64).reshape(-1)
        if raw.shape[0] != xyz.shape[0]:
            raise PointCloudError(f"fiducial cloud: field {id_field!r} must be scalar, got shape {arr[id_field].shape}")
        good = raw[finite]
        # Bounded before the int64 cast: a float id >= 2**63 would wrap to a negative index (issue 13, defect 1).
        if not (np.isfinite(good).all() and (good >= 0).all() and (good <= MAX_FIDUCIAL_ID).all()
                and (good == np.round(good)).all()):
            raise PointCloudError(f"fiducial cloud: {id_field!r} must hold non-negative integers up to {MAX_FIDUCIAL_ID}, got "
                                  f"{_head(good)}")
        ids = good.astype(np.int64)
    else:
        ids = np.flatnonzero(finite).astype(np.int64)
    return xyz[finite], ids, has_ids


def _head(values: np.ndarray, n: int = 10) -> str:
    """The first ``n`` values for an error message (a cloud may hold millions)."""
    head = values[:n].tolist()
    return f"{head}{f' ... ({values.size} values)' if values.size > n else ''}"


def __getattr__(name: str):
    """``read_points``, ``read_points_numpy`` and ``read_points_list`` from :mod:`rbot_msgs_py.pointcloud2_compat`
    (imported on first use: that module builds on this one)."""
    if name in _COMPAT:
        from rbot_msgs_py import pointcloud2_compat

        return getattr(pointcloud2_compat, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
