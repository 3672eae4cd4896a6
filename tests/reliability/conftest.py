"""Fixtures of the reliability tests (defects' regressions, restarts, soak, two hosts): the node helpers of
tests/nodes (node_probe.py) and the fuzz harness (tests/fuzz/harness.py) are imported from here (tests/_live.py)."""
from __future__ import annotations

import os

import pytest
from _live import probe_fixture, use_helpers

use_helpers("nodes", "fuzz")
probe = probe_fixture("rbot_reliability_probe")


#: What the test session sets (tests/conftest.py) and a user's shell does not: the DDS choices and the LOCALHOST
#: discovery range (with which rmw_fastrtps brings shared memory back whatever the profile says).
SESSION_ONLY = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION",
                "FASTDDS_BUILTIN_TRANSPORTS", "ROS_AUTOMATIC_DISCOVERY_RANGE")


@pytest.fixture(scope="module")
def user_shell():
    """A module whose processes get a user's DDS environment (the session's own domain id kept): what the launch
    files and rbot-bringup then choose is the shipped profile. Restored after the module."""
    saved = {k: os.environ.pop(k) for k in SESSION_ONLY if k in os.environ}
    yield
    os.environ.update(saved)


@pytest.fixture(scope="module")
def user_probe(user_shell):
    """A test-side node made in that environment (Fast DDS's default transports, as a user's own node)."""
    from node_probe import Probe

    p = Probe("rbot_user_probe")
    try:
        yield p
    finally:
        p.close()
