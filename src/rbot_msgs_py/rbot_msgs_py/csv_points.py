"""Point CSV files <-> numpy structured arrays (plain numpy; no ROS imports). :mod:`rbot_msgs_py.files` dispatches
``.csv`` paths here.

A CSV may carry an ``x,y,z`` header (any further named columns kept) or none (three numbers per row, as
``np.savetxt`` writes); a bad row is reported by its line in the file.
"""
from __future__ import annotations

import math
import pathlib

import numpy as np

from rbot_msgs_py.file_checks import PathLike, PointFileError, check_readable, check_structured

__all__ = ["read_csv_points", "write_csv_points"]


def read_csv_points(path: PathLike) -> np.ndarray:
    """Read a CSV of points, with or without a header row; returns an ``(N,)`` structured float64 array.

    - With a header: a first row of field names (must include x, y, z), then one row per point.
    - Without: every row is three numbers, x, y, z, as ``np.savetxt(path, xyz, delimiter=",")`` writes
      (``np.savetxt``'s default space delimiter is read too). A first row that is all numbers is data; a headerless
      file with other than three columns is refused, since nothing says which column is x.

    Every column is read as float64 (CSV has no types). Empty cells and ``nan`` read as NaN; blank lines and lines
    starting with ``#`` (``np.savetxt``'s header comment) are skipped. A bad row raises PointFileError naming its
    line in the file (1-based, every line counted: header, comments and blank lines too).
    """
    p = pathlib.Path(path)
    check_readable(p)
    with open(p, encoding="utf-8") as fp:
        lines = fp.read().splitlines()
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise PointFileError(f"{p}: no header and no rows (expected 'x,y,z' and/or rows of three numbers)")
    first_line, first = rows[0]
    delimiter = "," if "," in first else None  # None: any whitespace, as np.savetxt's default writes
    cells = [c.strip() for c in first.split(delimiter)]
    if all(_is_number(c) for c in cells):
        if len(cells) != 3:
            raise PointFileError(f"{p}: line {first_line}: a CSV without a header row must have 3 columns "
                                 f"(x, y, z); got {len(cells)}. Add a header row naming the columns.")
        names = ["x", "y", "z"]
    else:
        names = _csv_header(p, first_line, cells)
        rows = rows[1:]
    values = np.empty((len(rows), len(names)))
    for k, (line_no, text) in enumerate(rows):
        values[k] = _csv_row(p, line_no, text, delimiter, len(names))
    out = np.empty(values.shape[0], dtype=[(n, np.float64) for n in names])
    for j, n in enumerate(names):
        out[n] = values[:, j]
    return out


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _csv_header(p: pathlib.Path, line_no: int, names: list[str]) -> list[str]:
    if any(not n for n in names):
        raise PointFileError(f"{p}: line {line_no}: the header row must name every column (e.g. 'x,y,z'), "
                             f"got {names}")
    if len(set(names)) != len(names):
        raise PointFileError(f"{p}: line {line_no}: duplicate column names in header {names}")
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise PointFileError(f"{p}: line {line_no}: header {names} lacks column(s) {missing}")
    return names


def _csv_row(p: pathlib.Path, line_no: int, text: str, delimiter: str | None, n_cols: int) -> list[float]:
    cells = text.split(delimiter)
    if len(cells) != n_cols:
        raise PointFileError(f"{p}: line {line_no}: {len(cells)} columns, the file has {n_cols}: {text!r}")
    try:
        return [float(c) if c.strip() else math.nan for c in cells]
    except ValueError:
        raise PointFileError(f"{p}: line {line_no}: not a number in {text!r}") from None


def write_csv_points(path: PathLike, arr: np.ndarray) -> None:
    """Write a structured point array as CSV: a header row of field names, then one row per point.

    Floats are written with ``%.17g`` (float32 values too, so that reading them back as float64 gives exactly
    the written values), integers as integers. A 2-D array is flattened row-major; a sub-array field ``f``
    becomes columns ``f_0``….
    """
    check_structured(arr, "write_csv_points")
    flat = arr.reshape(-1)
    names, columns, fmts = [], [], []
    for name in arr.dtype.names:
        ft = arr.dtype.fields[name][0]
        col = flat[name].reshape(flat.shape[0], -1) if ft.shape else flat[name].reshape(-1, 1)
        for i in range(col.shape[1]):
            names.append(name if not ft.shape else f"{name}_{i}")
            columns.append(col[:, i])
            fmts.append("%.17g" if ft.base.kind == "f" else "%d")  # float32 too: rows read back as float64
    table = np.empty(flat.shape[0], dtype=[(f"c{i}", c.dtype) for i, c in enumerate(columns)])
    for i, c in enumerate(columns):
        table[f"c{i}"] = c
    with open(pathlib.Path(path), "w", encoding="utf-8", newline="\n") as fp:
        fp.write(",".join(names) + "\n")
        if flat.shape[0]:
            np.savetxt(fp, table, fmt=fmts, delimiter=",")
