"""rbot-bringup when native code crashes under it: the process names the place (every thread's Python stack on
stderr, from faulthandler) instead of vanishing with a bare exit code -11, so a segfault seen once on a loaded
machine can be read from the demo's or the test's output."""
from __future__ import annotations

import signal
import sys

import pytest

from rbot_testing.processes import NodeProcess

pytestmark = pytest.mark.live


def test_a_segfault_prints_every_threads_python_stack() -> None:
    proc = NodeProcess([sys.executable, "-m", "rbot_bringup.bringup", "--nodes", "fk_node"], name="rbot-bringup")
    proc.start()
    try:
        proc.wait_for_output(r"composed in one process", 120)
        proc.send_signal(signal.SIGSEGV)  # what a crash in rcl, Fast DDS or a compiled loop raises
        code = proc.wait(60)
    finally:
        proc.stop(5.0)
    err = proc.stderr_text()
    assert code == -signal.SIGSEGV, proc.describe()
    assert "Fatal Python error: Segmentation fault" in err, proc.describe()
    assert "rclpy/executors.py" in err, proc.describe()  # the main thread's stack: spinning the executor
