"""Small input checks shared by the modules (real ``if ... raise``, never ``assert``)."""
from __future__ import annotations

import numpy as np

from .errors import ShapeError


def as_array(x, trailing: tuple[int, ...], name: str) -> np.ndarray:
    """``x`` as float64 with trailing shape ``trailing`` (any leading batch shape), finite; never a view to mutate."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < len(trailing) or a.shape[a.ndim - len(trailing):] != trailing:
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ShapeError(f"{name}: contains NaN or inf")
    return a
