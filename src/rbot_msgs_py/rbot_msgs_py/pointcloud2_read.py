"""sensor_msgs/PointCloud2 -> numpy structured arrays: the reader, and the dtype and colour helpers the writer and
sensor_msgs_py's interface build on. Callers import all of it from :mod:`rbot_msgs_py.pointcloud2`.

Reading (:func:`cloud_to_array`) builds a structured dtype from the PointFields (every datatype INT8…FLOAT64,
``count > 1`` as sub-array fields, arbitrary offsets, ``point_step`` padding, ``row_step`` padding,
``is_bigendian``) and returns a **read-only view of the message's own buffer** whenever the byte order is the
host's. Only a foreign byte order forces a copy (byteswapped into a new array). The message is never modified.

Shapes: organized clouds (``height > 1``) give ``(height, width)``; unorganized ones ``(width,)``.

Writing (:func:`array_to_cloud`, :func:`create_cloud`, :func:`create_cloud_xyz`, in
:mod:`rbot_msgs_py.pointcloud2_writer`) packs host-order,
``is_bigendian`` matching the host. Colour follows the PCL convention: ``rgb`` is one FLOAT32 field whose four
bytes hold the uint32 ``0xAARRGGBB`` (alpha 255 when written here); ``rgba`` may be UINT32 or FLOAT32.

Malformed messages raise :class:`PointCloudError`, naming the problem and the numbers involved.

sensor_msgs_py's reading interface (``read_points``, ``read_points_numpy``, ``read_points_list``) lives in
:mod:`rbot_msgs_py.pointcloud2_compat`, which says where and why its results differ.
"""
from __future__ import annotations

import sys
from typing import Sequence, Union

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from rbot_msgs_py.files import PointFieldError, structured_to_xyz

__all__ = [
    "PointCloudError",
    "DATATYPES",
    "dtype_from_fields",
    "cloud_to_array",
    "cloud_to_xyz",
    "unpack_rgb",
    "unpack_rgba",
    "pack_rgb",
    "fiducials_from_cloud",
]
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
            raise PointCloudError(f"fiducial cloud: {id_field!r} must hold non-negative integers up to "
                                  f"{MAX_FIDUCIAL_ID}, got {_head(good)}")
        ids = good.astype(np.int64)
    else:
        ids = np.flatnonzero(finite).astype(np.int64)
    return xyz[finite], ids, has_ids


def _head(values: np.ndarray, n: int = 10) -> str:
    """The first ``n`` values for an error message (a cloud may hold millions)."""
    head = values[:n].tolist()
    return f"{head}{f' ... ({values.size} values)' if values.size > n else ''}"

