"""What every point-file reader and writer shares (plain Python; no ROS imports): the path type, the error, and
the two checks. :mod:`rbot_msgs_py.files` and :mod:`rbot_msgs_py.csv_points` build on it."""
from __future__ import annotations

import os
import pathlib
from typing import Union

import numpy as np

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["PathLike", "PointFileError", "check_readable", "check_structured"]


class PointFileError(ValueError):
    """A point file is missing, of an unknown kind, malformed, or cannot hold the given array."""


def check_readable(p: pathlib.Path) -> None:
    if not p.is_file():
        raise PointFileError(f"no such point file: {p}")


def check_structured(arr: np.ndarray, what: str) -> None:
    if not isinstance(arr, np.ndarray) or arr.dtype.names is None:
        raise PointFileError(
            f"{what} needs a structured point array (named fields); got {type(arr).__name__}"
            f" with dtype {getattr(arr, 'dtype', None)}"
        )
    for name in arr.dtype.names:
        ft = arr.dtype.fields[name][0]
        if ft.base.kind not in "fiu" or ft.base.names is not None:
            raise PointFileError(f"{what}: field {name!r} has dtype {ft}; only numeric fields can be written")
