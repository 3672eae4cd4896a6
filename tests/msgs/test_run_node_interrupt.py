"""run_node when Ctrl-C lands while the nodes are still being built (a launch stopped seconds after it started, on a
loaded machine: a stress run had calibration_publisher interrupted between its publish and its "ready" line, and
the executor built after that printed rclpy's ``Executor.__del__`` traceback). The process must exit 0 with no
traceback, whether the node's constructor then returns or fails on the shut-down context.

Each case runs a node in a process of its own that sends itself SIGINT from inside its constructor and waits
until rclpy's signal handler has shut the context down.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

CHILD = r"""
import os, signal, sys, time
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from rbot_msgs_py.node_utils import run_node

class Interrupted(Node):
    def __init__(self):
        super().__init__("interrupted_while_built")
        os.kill(os.getpid(), signal.SIGINT)
        end = time.monotonic() + 20
        while rclpy.ok() and time.monotonic() < end:
            time.sleep(0.01)
        assert not rclpy.ok(), "the context outlived the SIGINT"
        if sys.argv[1] == "creates_more":
            self.create_publisher(String, "~/out", 1)  # on the shut-down context
        print("constructor done", flush=True)

raise SystemExit(run_node(Interrupted, []))
"""


@pytest.mark.parametrize("then", ["returns", "creates_more"])
def test_ctrl_c_while_the_node_is_built_is_a_clean_exit(then):
    res = subprocess.run([sys.executable, "-c", CHILD, then], capture_output=True, text=True, timeout=60)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "Traceback" not in out, out
    assert then == "creates_more" or "constructor done" in res.stdout, out
