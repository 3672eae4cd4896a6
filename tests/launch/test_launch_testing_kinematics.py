"""The launch_testing files of rbot_kinematics (tests/launch/lt_fk_node.py), run by ``launch_test`` as a
user or ``colcon test --packages-select rbot_kinematics`` runs them; each replays fixture bags and checks the truth."""
from __future__ import annotations

import pathlib

import pytest
from _ros_tools import requires_ros_tools, run_launch_test

pytestmark = [pytest.mark.live, pytest.mark.full, requires_ros_tools]  # whole replays: make test-all

HERE = pathlib.Path(__file__).resolve().parent


@pytest.mark.parametrize("name", ["lt_fk_node"])
def test_launch_testing_file_passes(name):
    out = run_launch_test(HERE / f"{name}.py")
    assert "FAILED" not in out and out.count("OK") >= 2, out[-4000:]  # the active and the post-shutdown tests
