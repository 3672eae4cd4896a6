"""Every console script of every package answers ``--help`` with its usage and exit code 0, and starts nothing:
no node comes up (no "ready" line), no simulator runs (rbot-sim used to start on ``--help``)."""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest
from test_launch_files import PACKAGES, console_scripts

BIN = pathlib.Path(sys.executable).parent
EXECUTABLES = sorted((pkg, exe) for pkg in PACKAGES for exe in console_scripts(pkg))


@pytest.mark.slow
@pytest.mark.parametrize(("pkg", "exe"), EXECUTABLES, ids=[e for _, e in EXECUTABLES])
def test_help_prints_usage_and_starts_nothing(pkg, exe):
    path = BIN / exe
    assert path.is_file(), f"{exe} ({pkg}) is not installed in {BIN}: run `make setup`"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    done = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60, env=env)
    out = done.stdout + done.stderr
    assert done.returncode == 0, out
    assert "usage:" in done.stdout.lower(), out
    assert exe in done.stdout
    for started in ("ready", "model prepared", "publishing", "Traceback"):
        assert started not in out, out
