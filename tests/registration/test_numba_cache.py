"""Every compiled loop has a numba cache file of its own.

numba names a ``cache=True`` function's files after its module, qualified name and first line only. Two builds of
one loop with other options (serial and parallel) would share them, and a process would load whichever build was
written last, possibly for the other's signature: after setup's warm-up the projective tracker's serial association
ran the parallel build's code and stopped converging, which a fresh clone's test run caught and the author's warm
cache hid. This holds every dispatcher of the kernel modules to a distinct cache name."""
from __future__ import annotations

import os

import pytest

from rbot_registration import _gicp_kernels, _kdtree_numba, _kernels, _plane_kernels, _projective_kernels


def _dispatchers():
    out = {}
    for module in (_kernels, _gicp_kernels, _projective_kernels, _kdtree_numba, _plane_kernels):
        for name in dir(module):
            fn = getattr(module, name)
            if hasattr(fn, "py_func") and getattr(fn, "_cache", None) is not None:
                out[f"{module.__name__}.{name}"] = fn
    return out


needs_numba = pytest.mark.skipif(_kernels.numba is None, reason="numba is not installed: the loops run as plain "
                                 "Python (test_numba_is_there_where_requirements_pin_it says whether it should be)")


#: Set to run the suite on purpose without numba (the numpy twins and uncompiled loops, a supported fallback):
#: then the missing numba is not a failure, and the tests of compiled loops skip.
WITHOUT_NUMBA = "RBOT_TESTS_WITHOUT_NUMBA"


def test_numba_is_there_where_requirements_pin_it():
    """requirements.txt pins numba, and the tests run in an environment set up from it (tools/setup.sh), so the
    compiled loops must be there: a missing or broken numba would fail nothing else, only make every loop plain
    Python and skip the tests of compiled loops. Only a run that asks for it (RBOT_TESTS_WITHOUT_NUMBA=1) may go
    without."""
    import importlib.metadata
    import pathlib

    pins = [line.split("==")[1].strip() for line in (pathlib.Path(__file__).resolve().parents[2] /
            "requirements.txt").read_text().splitlines() if line.startswith("numba==")]
    assert pins, "requirements.txt no longer pins numba: drop this test and the skips it guards"
    if os.environ.get(WITHOUT_NUMBA):
        assert _kernels.numba is None, f"{WITHOUT_NUMBA} is set, but numba is installed and imported"
        return
    try:
        installed = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        pytest.fail(f"numba is not installed, though requirements.txt pins {pins[0]}: set-up did not install it "
                    f"(set {WITHOUT_NUMBA}=1 to run the suite without numba on purpose)")
    assert _kernels.numba is not None, f"numba {installed} is installed but rbot_registration could not import it"
    assert installed == pins[0], (installed, pins[0])


@needs_numba
def test_the_kernel_modules_have_cached_dispatchers():
    assert len(_dispatchers()) >= 20


@needs_numba
def test_every_compiled_loop_has_a_cache_file_of_its_own():
    names: dict[tuple, list[str]] = {}
    for where, fn in _dispatchers().items():
        key = (fn.py_func.__module__, fn.py_func.__qualname__, fn.py_func.__code__.co_firstlineno)
        names.setdefault(key, []).append(where)
    shared = {k: v for k, v in names.items() if len(v) > 1}
    assert not shared, f"these dispatchers would share numba cache files: {shared}"


@needs_numba
def test_a_variant_gets_its_own_name_and_computes_the_same():
    def loop(x):
        return x + 1.0

    a, b = _kernels.compiled(loop), _kernels.compiled(loop, variant="other")
    assert a.py_func.__qualname__ != b.py_func.__qualname__
    assert a(1.0) == b(1.0) == 2.0
