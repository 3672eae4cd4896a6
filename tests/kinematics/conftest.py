"""Fixtures for the kinematics tests: the URDFs of example-robot-data (found via the installed package)."""
from __future__ import annotations

import importlib.metadata
import pathlib

import pytest


def erd_robots_dir() -> pathlib.Path:
    """example-robot-data's ``share/example-robot-data/robots`` directory, located from the installed package."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).endswith("ur_description/urdf/ur5_robot.urdf"):
            return pathlib.Path(dist.locate_file(f)).parents[2]
    raise FileNotFoundError("example-robot-data is installed but its robot URDFs were not found")


@pytest.fixture(scope="session")
def erd_urdf_dir() -> pathlib.Path:
    """Directory holding ur3_robot.urdf, ur5_robot.urdf, ur10_robot.urdf (example-robot-data, test-only)."""
    return erd_robots_dir() / "ur_description" / "urdf"


@pytest.fixture(scope="session")
def erd_robots() -> pathlib.Path:
    """example-robot-data's robots directory (panda_description, solo_description, ...)."""
    return erd_robots_dir()
