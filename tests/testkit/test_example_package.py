"""The example package a user copies (examples/my_robot_tests), run exactly as its README says: ``python -m pytest``
and ``launch_test test/lt_my_robot.py`` in its folder, in a bash that has sourced the workspace. Skipped with the
reason where the real ROS tools (ros2, launch, launch_testing) or the built workspace are missing."""
from __future__ import annotations

import os
import pathlib
import subprocess

import pytest
from _ros_tools import missing_tools, sourced

pytestmark = [pytest.mark.live, pytest.mark.skipif(missing_tools() is not None, reason=missing_tools() or "")]

EXAMPLE = pathlib.Path(__file__).resolve().parents[2] / "examples" / "my_robot_tests"


def _run(command: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"}
    return subprocess.run(sourced(command), cwd=EXAMPLE, env=env, capture_output=True, text=True, timeout=300)


def test_the_example_pytest_file_passes():
    done = _run("python -m pytest -p no:cacheprovider")
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout[-4000:] + done.stderr[-2000:]
    assert "rbot_testing: ROS_DOMAIN_ID=" in done.stdout  # the session was isolated by the kit's plugin


def test_the_example_launch_test_passes(isolated_domain):
    done = _run("launch_test test/lt_my_robot.py")
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-5000:]
    assert out.count("\nOK") >= 2, out[-5000:]  # the active test and the post-shutdown test (exit codes)
