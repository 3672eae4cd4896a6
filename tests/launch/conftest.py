"""Fixtures of the tests that run the real ROS 2 tools (``ros2 launch``, ``ros2 param``, ``launch_test``)."""
from __future__ import annotations

from _live import probe_fixture, use_helpers

use_helpers("nodes")  # node_probe: the test-side node and the reference readers

probe = probe_fixture("rbot_launch_probe")
