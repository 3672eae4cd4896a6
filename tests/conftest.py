"""Session-wide test setup.

DDS isolation: every pytest session gets its own ``ROS_DOMAIN_ID`` and discovery stays on this host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the Jazzy name), so parallel runs on one machine never see each
other's topics. Child processes started by the tests inherit these variables.
"""
from __future__ import annotations

import os
import pathlib
import signal
import sys

import pytest

from rbot_msgs_py.data import data_dir as _data_dir

REPO = pathlib.Path(__file__).resolve().parent.parent
if str(REPO / "tests") not in sys.path:  # tests/_live.py, for the folders' conftests, whatever the import mode
    sys.path.insert(0, str(REPO / "tests"))


def _pick_domain_id() -> int:
    # Domains 0..101 are safe for Fast DDS port mapping on Linux; keep clear of the default 0.
    return 1 + (os.getpid() % 100)


def pytest_configure(config: pytest.Config) -> None:
    # A run started with SIGINT ignored (nohup, a script's `&` job) would pass SIG_IGN on to every process the
    # tests start: launch would never see a Ctrl-C, a player sent SIGINT would play to its end, and a script's
    # KeyboardInterrupt would never come. Tests send SIGINT as a terminal would, so it is at its default here.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    os.environ.setdefault("ROS_DOMAIN_ID", str(_pick_domain_id()))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("PYTHONUNBUFFERED", "1")


@pytest.fixture(scope="session")
def data_dir() -> pathlib.Path:
    """The folder of the real PCL scans (read-only): ``$RBOT_DATA_DIR``, else the repository's ``data/pcl``."""
    return _data_dir()


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return REPO
