"""The setup step that fills numba's cache reaches every compiled loop (so no user run compiles one)."""
from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.slow
def test_warm_up_reaches_every_compiled_loop():
    """In a fresh process (in this one, other tests may already have run the loops)."""
    pytest.importorskip("numba")  # without numba there is nothing to compile
    code = ("from rbot_registration import _kernels, warmup; loops = warmup.warm_up(); "
            "expected = {n for n in _kernels.__all__ if n != 'numba'}; "
            "print(sorted(expected - set(loops)), sorted(n for n, s in loops.items() if s == 0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[] []"
