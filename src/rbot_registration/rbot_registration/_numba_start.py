"""numba's import for the registration kernels, without the scipy.linalg and coverage imports it makes for nothing here.

The first compiled call of a process (even one loaded from numba's cache) builds numba's typing and lowering
registries, and one of their modules, ``numba.np.arraymath``, asks at import whether a BLAS is there for
``np.dot`` in compiled code by importing ``scipy.linalg.cython_blas``: all of ``scipy.linalg`` (and through
scipy's array-API layer, ``numpy.f2py``), about 140 modules, 15 MB and a few tenths of a second of a
``rbot-register icp`` process (``benchmarks/bench_process.py --stages``), though no loop of ours calls BLAS.
:func:`import_numba` imports that module with the check answered by whether scipy.linalg is installed
(``importlib.util.find_spec``, which does not import it), then puts numba's own check back, so that code which
does compile a BLAS call still imports scipy.linalg through it, as numba would.

``import numba`` also imports ``coverage`` where it is installed (a test environment: pytest-cov needs it), ~65
modules and ~50 ms of CPU, only to tell a running coverage measurement which lines of compiled code ran. A
measurement that is running has imported coverage already (``coverage run`` and pytest-cov do, before the program
starts); so when coverage is not imported yet, numba is imported without it, and coverage imports as usual
afterwards. (A measurement started by hand later in the same process then misses numba's compiled lines.)
"""
from __future__ import annotations

import importlib.util
import sys
import types
import warnings

__all__ = ["import_numba"]


def import_numba() -> types.ModuleType | None:
    """``numba``, or None when it is not installed (module docstring)."""
    unmeasured = "coverage" not in sys.modules
    if unmeasured:
        sys.modules["coverage"] = None  # numba's `import coverage` raises ImportError: no measurement to tell
    try:
        import numba
    except ImportError as exc:
        if importlib.util.find_spec("numba") is not None:  # installed, but broken (e.g. a numpy it does not know)
            warnings.warn(f"numba is installed but does not import ({exc}): the registration loops run as plain "
                          "Python, many times slower", RuntimeWarning, stacklevel=2)
        return None
    finally:
        if unmeasured and "coverage" in sys.modules and sys.modules["coverage"] is None:
            del sys.modules["coverage"]
    _arraymath_without_scipy_linalg()
    return numba


def _blas_installed() -> None:
    """numba's ``ensure_blas`` without the import: raises ImportError as it does when there is no scipy.linalg."""
    if importlib.util.find_spec("scipy") is None or importlib.util.find_spec("scipy.linalg") is None:
        raise ImportError("scipy 0.16+ is required for linear algebra")


def _arraymath_without_scipy_linalg() -> None:
    if "numba.np.arraymath" in sys.modules:  # already imported (its check has run)
        return
    try:
        from numba.np import linalg
    except ImportError:  # pragma: no cover - another numba layout: its own start, unchanged
        return
    real = getattr(linalg, "ensure_blas", None)
    if real is None:  # pragma: no cover
        return
    linalg.ensure_blas = _blas_installed
    try:
        import numba.np.arraymath  # noqa: F401  (its BLAS check runs now, against _blas_installed)
    finally:
        linalg.ensure_blas = real
