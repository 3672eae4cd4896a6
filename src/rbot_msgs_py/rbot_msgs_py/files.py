"""Point files (PCD, PLY, CSV) <-> numpy structured arrays, and the one xyz extraction everyone shares.

No ROS imports here: the registration core and its CLI read files through this module.

Every reader returns a numpy *structured* array with one named field per point attribute (``x``, ``y``, ``z``,
``rgba``, ``intensity``, ...), in native byte order. A field that holds several values per point (PCD
``COUNT > 1``) is a sub-array field: ``arr["normal"]`` has shape ``(N, 3)``.

Organized clouds (PCD ``HEIGHT > 1``, e.g. the 640x480 Kinect frames) come back shaped ``(height, width)``, the
same shape :func:`rbot_msgs_py.pointcloud2.cloud_to_array` gives for an organized PointCloud2; everything else
is ``(N,)``. :func:`structured_to_xyz` accepts either shape and flattens row-major.

Writers take the same arrays back (1-D or 2-D; a 2-D array is written as an organized PCD).

Units: whatever the file holds; the scans in ``data/pcl`` are metres.
"""
from __future__ import annotations

import io
import pathlib

import numpy as np

from rbot_msgs_py.csv_points import read_csv_points, write_csv_points
from rbot_msgs_py.file_checks import PathLike, PointFileError, check_readable, check_structured

__all__ = [
    "PointFileError",
    "PointFieldError",
    "read_points",
    "write_points",
    "read_pcd",
    "write_pcd",
    "read_ply",
    "write_ply",
    "read_csv_points",
    "write_csv_points",
    "structured_to_xyz",
]


class PointFieldError(ValueError):
    """A structured point array lacks the fields an operation needs (for example x, y, z)."""


# ---------------------------------------------------------------------------------------------------------------
# xyz extraction (shared with rbot_msgs_py.pointcloud2.cloud_to_xyz)
# ---------------------------------------------------------------------------------------------------------------

def structured_to_xyz(arr: np.ndarray, *, remove_nonfinite: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The x, y, z fields of a structured point array as float64 rows, and which points are finite.

    arr: structured array of any shape (``(N,)`` or organized ``(H, W)``) with scalar fields ``x``, ``y``, ``z``
    of any numeric type and byte order; it is read, never written.

    Returns ``(xyz, finite_mask)``:
      - ``finite_mask``: ``(arr.size,)`` bool, True where x, y and z are all finite, over every point in
        row-major order;
      - ``xyz``: ``(M, 3)`` float64 of the finite points in that order (``remove_nonfinite=True``), or
        ``(arr.size, 3)`` of all points, NaN/inf kept (``remove_nonfinite=False``).

    Fast path: when x, y, z share one dtype and sit at consecutive offsets (every Kinect/PCL layout), they are
    copied once as whole 12-byte records into a compact (N,) buffer, masked there, and the finite records are
    gathered before one cast to float64.

    Raises PointFieldError if arr is not structured, or x/y/z are missing or not scalar fields.
    """
    if not isinstance(arr, np.ndarray) or arr.dtype.names is None:
        raise PointFieldError(
            f"expected a structured point array with fields x, y, z; got {type(arr).__name__}"
            f" with dtype {getattr(arr, 'dtype', None)}"
        )
    fields = arr.dtype.fields
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise PointFieldError(f"point array has no field(s) {missing}; its fields are {list(arr.dtype.names)}")
    for n in ("x", "y", "z"):
        ft = fields[n][0]
        if ft.shape != () or ft.kind not in "fiu":
            raise PointFieldError(f"field {n!r} must be a scalar number per point, got dtype {ft}")

    with np.errstate(invalid="ignore"):  # signalling-NaN bit patterns are data here, not an error
        return _xyz_and_mask(arr, remove_nonfinite)


def _xyz_and_mask(arr: np.ndarray, remove_nonfinite: bool) -> tuple[np.ndarray, np.ndarray]:
    fields = arr.dtype.fields
    n_points = arr.size
    (tx, ox), (ty, oy), (tz, oz) = (fields[n][:2] for n in ("x", "y", "z"))
    s = tx.itemsize
    itemsize = arr.dtype.itemsize
    if tx == ty == tz and oy == ox + s and oz == ox + 2 * s:
        # Same-typed, adjacent x, y, z: copy them once, as whole 3*s-byte records, out of the (maybe strided,
        # padded, row-padded) point array; then mask and gather on that compact copy. One pass over the big
        # buffer is what keeps a 640x480 frame fast (masking the strided columns directly reads it 3 times).
        as_record = np.dtype({"names": ["p"], "formats": [f"V{3 * s}"], "offsets": [ox], "itemsize": itemsize})
        records = np.ascontiguousarray(arr.view(as_record)["p"]).reshape(-1)  # (N,) V12, a copy unless packed
        trip = records.view(tx).reshape(-1, 3)
        mask = np.isfinite(trip[:, 0])
        mask &= np.isfinite(trip[:, 1])
        mask &= np.isfinite(trip[:, 2])
        if remove_nonfinite:
            xyz = records[mask].view(tx).reshape(-1, 3).astype(np.float64)
        else:
            xyz = trip.astype(np.float64)
        return xyz, mask

    # General layout: one column at a time.
    xyz = np.empty((n_points, 3), dtype=np.float64)
    for j, n in enumerate(("x", "y", "z")):
        xyz[:, j] = arr[n].reshape(-1)
    mask = np.isfinite(xyz).all(axis=1)
    if remove_nonfinite:
        xyz = xyz[mask]
    return xyz, mask


# ---------------------------------------------------------------------------------------------------------------
# dispatch
# ---------------------------------------------------------------------------------------------------------------

def read_points(path: PathLike) -> np.ndarray:
    """Read a point file into a structured array, choosing the reader by suffix: .pcd, .ply or .csv."""
    p = pathlib.Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pcd":
        return read_pcd(p)
    if suffix == ".ply":
        return read_ply(p)
    if suffix == ".csv":
        return read_csv_points(p)
    raise PointFileError(f"unknown point file type {suffix!r} for {p}: expected .pcd, .ply or .csv")


def write_points(path: PathLike, arr: np.ndarray) -> None:
    """Write a structured point array, choosing the writer by suffix (.pcd binary_compressed, .ply binary, .csv)."""
    p = pathlib.Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pcd":
        return write_pcd(p, arr)
    if suffix == ".ply":
        return write_ply(p, arr)
    if suffix == ".csv":
        return write_csv_points(p, arr)
    raise PointFileError(f"unknown point file type {suffix!r} for {p}: expected .pcd, .ply or .csv")


# ---------------------------------------------------------------------------------------------------------------
# PCD (pypcd4)
# ---------------------------------------------------------------------------------------------------------------

_PCD_ENCODINGS = ("ascii", "binary", "binary_compressed")
_PCD_KINDS = {"F": "f", "I": "i", "U": "u"}


def read_pcd(path: PathLike) -> np.ndarray:
    """Read a PCD file (ascii, binary or binary_compressed), as PCL and pypcd4 write them.

    Returns a native-byte-order structured array shaped ``(height, width)`` when the header's HEIGHT > 1 (an
    organized cloud, e.g. the Kinect frames give ``(480, 640)``), else ``(N,)``. Fields with COUNT > 1 are
    sub-array fields; a binary_compressed file holds one column per element, pypcd4's layout. The VERSION line
    is not checked (v0.5 lacks only the VIEWPOINT line). PCL's padding fields ``_`` become ``_0``, ``_1``...

    Decoded with numpy and lzf (the compression PCL and pypcd4 use), not through pypcd4, whose import (pydantic's
    models) costs a one-scan command more than reading the scan does (``benchmarks/bench_process.py --stages``).
    """
    p = pathlib.Path(path)
    check_readable(p)
    raw = p.read_bytes()
    end = raw.find(b"\nDATA")
    if end < 0 and not raw.startswith(b"DATA"):
        raise PointFileError(f"{p}: not a PCD file (no DATA line in the header)")
    header_end = raw.find(b"\n", end + 1)
    header_end = len(raw) if header_end < 0 else header_end
    try:
        header = _pcd_header(raw[:header_end].decode("ascii"))
        data = _pcd_data(raw, header_end + 1, header)
    except (ValueError, KeyError, UnicodeDecodeError) as exc:
        raise PointFileError(f"{p}: cannot parse PCD: {type(exc).__name__}: {exc}") from exc
    points, width, height = header["points"], header["width"], header["height"]
    if data.shape[0] != points:
        raise PointFileError(f"{p}: header says POINTS {points} but the data holds {data.shape[0]} points")
    if width * height != points:
        raise PointFileError(f"{p}: WIDTH {width} x HEIGHT {height} = {width * height} != POINTS {points}")
    return data.reshape(height, width) if height > 1 else data


def _pcd_header(text: str) -> dict:
    """The header's keys (lower case) with their values; ``dtype``: the packed record of one point."""
    lines = (ln.split() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#"))
    h = {words[0].lower(): words[1:] for words in lines}
    fields, sizes, types = h["fields"], [int(v) for v in h["size"]], [t.upper() for t in h["type"]]
    counts = [int(v) for v in h.get("count", ["1"] * len(fields))]
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise ValueError(f"FIELDS, SIZE, TYPE and COUNT differ in length: {fields}, {sizes}, {types}, {counts}")
    if any(t not in _PCD_KINDS or (t == "F" and s not in (4, 8)) or s not in (1, 2, 4, 8) or c < 1
           for t, s, c in zip(types, sizes, counts)):
        raise ValueError(f"unsupported TYPE/SIZE/COUNT {list(zip(types, sizes, counts))}")
    pads = iter(range(len(fields)))
    names = [f"_{next(pads)}" if f == "_" else f for f in fields]
    dtype = np.dtype([(n, f"={_PCD_KINDS[t]}{s}", (c,) if c > 1 else ())
                      for n, t, s, c in zip(names, types, sizes, counts)])
    out = {key: int(h[key][0]) if key in h else 1 for key in ("points", "width", "height")}
    if min(out.values()) < 0:
        raise ValueError(f"negative POINTS, WIDTH or HEIGHT: {out}")
    return {**out, "data": h["data"][0].lower(), "dtype": dtype}


def _pcd_data(raw: bytes, start: int, header: dict) -> np.ndarray:
    """The points of a PCD file whose data begins at ``raw[start]``, as a new (N,) structured array."""
    dtype, n, encoding = header["dtype"], header["points"], header["data"]
    if n == 0:
        return np.empty(0, dtype=dtype)
    elements = [dtype[name].base for name in dtype.names for _ in range(max(1, int(np.prod(dtype[name].shape))))]
    flat = np.dtype([(f"c{i}", base) for i, base in enumerate(elements)])  # one scalar per element, same bytes
    if encoding == "ascii":  # whitespace-separated
        return np.loadtxt(io.BytesIO(raw[start:]), dtype=flat, ndmin=1).view(dtype)
    if encoding == "binary":
        return np.frombuffer(raw, dtype=dtype, count=n, offset=start).copy()
    if encoding != "binary_compressed":
        raise ValueError(f"DATA must be one of {', '.join(_PCD_ENCODINGS)}, got {encoding!r}")
    import lzf

    packed_size, size = (int(v) for v in np.frombuffer(raw, dtype="<u4", count=2, offset=start))
    if size != n * dtype.itemsize:  # checked before decompressing: the size is what lzf allocates
        raise ValueError(f"the compressed data holds {size} bytes, not {n} points of {dtype.itemsize} bytes")
    buffer = lzf.decompress(raw[start + 8:start + 8 + packed_size], size)
    if buffer is None or len(buffer) != size:
        raise ValueError(f"the compressed data does not decompress to the {size} bytes it states")
    columns, offset = np.empty(n, dtype=flat), 0
    for name, base in zip(flat.names, elements):  # one column per element, each of n values
        columns[name] = np.frombuffer(buffer, dtype=base, count=n, offset=offset)
        offset += n * base.itemsize
    return columns.view(dtype)


_NUMPY_TO_PCD = {"f": "F", "i": "I", "u": "U"}


def write_pcd(path: PathLike, arr: np.ndarray, encoding: str = "binary_compressed") -> None:
    """Write a structured point array as PCD v0.7; encoding is 'ascii', 'binary' or 'binary_compressed'.

    arr: ``(N,)`` or organized ``(H, W)`` structured array of numeric scalar or sub-array fields. ascii writes
    floats with enough digits (``%.9g`` / ``%.17g``) to read back bit-identical.
    """
    import pypcd4

    if encoding not in _PCD_ENCODINGS:
        raise PointFileError(f"unknown PCD encoding {encoding!r}; expected one of {_PCD_ENCODINGS}")
    check_structured(arr, "write_pcd")
    if arr.ndim not in (1, 2):
        raise PointFileError(f"write_pcd needs a (N,) or (H, W) array, got shape {arr.shape}")
    height, width = (arr.shape if arr.ndim == 2 else (1, arr.shape[0]))
    flat = arr.reshape(-1)

    # pypcd4 keeps one packed, little-endian column per element; count > 1 fields become name__0000...
    fields, sizes, types, counts, columns = [], [], [], [], []
    for name in arr.dtype.names:
        ft = arr.dtype.fields[name][0]
        base, count = ft.base, int(np.prod(ft.shape)) if ft.shape else 1
        if base.kind == "f" and base.itemsize not in (4, 8):
            raise PointFileError(f"write_pcd: field {name!r} is {base}; PCD floats are 4 or 8 bytes")
        fields.append(name)
        sizes.append(base.itemsize)
        types.append(_NUMPY_TO_PCD[base.kind])
        counts.append(count)
        col = flat[name].reshape(flat.shape[0], count).astype(base.newbyteorder("<"))
        columns.extend((name if count == 1 else f"{name}__{i:04d}", col[:, i]) for i in range(count))
    meta = pypcd4.pypcd4._validate_metadata(
        {"fields": tuple(fields), "size": tuple(sizes), "type": tuple(types), "count": tuple(counts),
         "width": width, "height": height, "points": flat.shape[0]}
    )
    packed = np.empty(flat.shape[0], dtype=[(n, c.dtype) for n, c in columns])
    for n, c in columns:
        packed[n] = c
    pc = pypcd4.PointCloud(meta, packed)
    p = pathlib.Path(path)
    if encoding == "ascii":
        with open(p, "wb") as fp:
            fp.write(meta.compose_header(data=pypcd4.Encoding.ASCII).encode())
            if flat.shape[0]:
                np.savetxt(fp, packed, fmt=[_txt_format(c.dtype) for _, c in columns], delimiter=" ")
        return
    pc.save(p, encoding=pypcd4.Encoding(encoding))


def _txt_format(dt: np.dtype) -> str:
    """A printf format that reads back to the same value (shortest round-trip digit counts)."""
    if dt.kind == "f":
        return "%.9g" if dt.itemsize == 4 else "%.17g"
    return "%d"


# ---------------------------------------------------------------------------------------------------------------
# PLY (plyfile)
# ---------------------------------------------------------------------------------------------------------------

def read_ply(path: PathLike) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file (ascii or binary) with plyfile, as an ``(N,)`` structured array.

    Scalar vertex properties become fields; list properties (faces live in another element and are ignored)
    are rejected, since a point array has a fixed size per point.
    """
    import plyfile

    p = pathlib.Path(path)
    check_readable(p)
    try:
        ply = plyfile.PlyData.read(str(p))
    except Exception as exc:
        raise PointFileError(f"{p}: cannot parse PLY: {type(exc).__name__}: {exc}") from exc
    if "vertex" not in ply:
        raise PointFileError(f"{p}: PLY has no 'vertex' element (elements: {[e.name for e in ply.elements]})")
    vertex = ply["vertex"]
    for prop in vertex.properties:
        if isinstance(prop, plyfile.PlyListProperty):
            raise PointFileError(f"{p}: vertex property {prop.name!r} is a list; only scalar properties are points")
    data = np.asarray(vertex.data)
    return data.astype(data.dtype.newbyteorder("="), copy=True)


_PLY_OK = {"i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"}


def write_ply(path: PathLike, arr: np.ndarray, *, binary: bool = True) -> None:
    """Write a structured point array as the ``vertex`` element of a PLY file (binary little-endian or ascii).

    A 2-D (organized) array is flattened row-major; a sub-array field ``f`` of k values is written as the
    scalar properties ``f_0`` … ``f_{k-1}`` (PLY has no fixed-size vectors). 64-bit integers are refused (PLY
    has none).
    """
    import plyfile

    check_structured(arr, "write_ply")
    flat = arr.reshape(-1)
    names, columns = [], []
    for name in arr.dtype.names:
        ft = arr.dtype.fields[name][0]
        base = ft.base.newbyteorder("<")
        if f"{base.kind}{base.itemsize}" not in _PLY_OK:
            raise PointFileError(f"write_ply: field {name!r} is {ft.base}; PLY has no such scalar type")
        if ft.shape:
            col = flat[name].reshape(flat.shape[0], -1)
            for i in range(col.shape[1]):
                names.append(f"{name}_{i}")
                columns.append(col[:, i].astype(base))
        else:
            names.append(name)
            columns.append(flat[name].astype(base))
    vertex = np.empty(flat.shape[0], dtype=[(n, c.dtype) for n, c in zip(names, columns)])
    for n, c in zip(names, columns):
        vertex[n] = c
    element = plyfile.PlyElement.describe(vertex, "vertex")
    plyfile.PlyData([element], text=not binary, byte_order="<").write(str(pathlib.Path(path)))

