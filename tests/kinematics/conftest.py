"""Fixtures for the kinematics tests: the UR URDFs of example-robot-data (found via the installed package)."""
from __future__ import annotations

import importlib.metadata
import pathlib

import pytest


def _erd_urdf_dir() -> pathlib.Path:
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).endswith("ur_description/urdf/ur5_robot.urdf"):
            return pathlib.Path(dist.locate_file(f)).parent
    raise FileNotFoundError("example-robot-data is installed but its ur_description URDFs were not found")


@pytest.fixture(scope="session")
def erd_urdf_dir() -> pathlib.Path:
    """Directory holding ur3_robot.urdf, ur5_robot.urdf, ur10_robot.urdf (example-robot-data, test-only)."""
    return _erd_urdf_dir()
