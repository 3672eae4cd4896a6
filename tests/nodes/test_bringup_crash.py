"""rbot-bringup when native code crashes under it: the process names the place (every thread's Python stack on
stderr, from faulthandler) instead of vanishing with a bare exit code -11, so a segfault seen once on a loaded
machine can be read from the demo's or the test's output."""
from __future__ import annotations

import signal
import sys
import time

import pytest

from rbot_testing.processes import NodeProcess

pytestmark = pytest.mark.live


def test_a_segfault_prints_every_threads_python_stack() -> None:
    # no core file: this SIGSEGV is the test's own, not a crash for make stress to report and backtrace
    argv = ["bash", "-c", 'ulimit -c 0; exec "$@"', "bash", sys.executable, "-m", "rbot_bringup.bringup",
            "--nodes", "fk_node"]
    proc = NodeProcess(argv, name="rbot-bringup")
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


@pytest.mark.parametrize("argv", [
    [sys.executable, "-m", "rbot_bringup.bringup"],
    [sys.executable, "-m", "rbot_sim.sim_node", "--ros-args", "-p", "camera:=false"],
], ids=["rbot-bringup", "rbot-sim"])
def test_more_sigints_during_teardown_are_a_clean_exit(argv) -> None:
    """A terminal's Ctrl-C, launch's own SIGINT after it, and an impatient user's third: exit 0, no traceback (they
    used to land in destroy_node or a thread join as a KeyboardInterrupt, exit -2, or abort a native thread)."""
    proc = NodeProcess(argv, name=argv[2]).start()
    try:
        proc.wait_for_output(r"composed in one process|rbot-sim ready", 120)
        for _ in range(3):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.05)  # the next one lands while the first is being handled, or in the teardown
        code = proc.wait(60)
    finally:
        proc.stop(5.0)
    err = proc.stderr_text()
    assert code == 0, proc.describe()
    for bad in ("Traceback", "Fatal Python error", "terminate called"):
        assert bad not in err, proc.describe()
