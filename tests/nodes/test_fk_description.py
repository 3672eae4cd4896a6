"""fk_node refuses an oversized robot_description from the serialized size (issue 22 §4): the message is never
turned into a Python string, and the node's peak RSS grows no more than a bare rclpy subscriber's does for the
same sample (a process here that only subscribes, raw, and does nothing with it): what is left is the DDS
layer's own copies, not ours. benchmarks/bench_description_rss.py gives the figures for 5-10 MB.
"""
from __future__ import annotations

import re
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from node_probe import diag_status, node_argv, node_running
from std_msgs.msg import String

from rbot_kinematics.model import data_path
from rbot_msgs_py.node_utils import LATCHED_QOS

pytestmark = pytest.mark.live

UR5E = data_path("ur5e.urdf").read_text()
HOSTILE_BYTES = 8_000_000

#: A subscriber that does nothing with the sample: its peak RSS growth is the floor any rclpy node pays.
FLOOR = r"""
import re, sys, time, rclpy
from std_msgs.msg import String
from rbot_msgs_py.node_utils import LATCHED_QOS
def hwm():
    return int(re.search(r"^VmHWM:\s+(\d+) kB", open("/proc/self/status").read(), re.M).group(1))
rclpy.init()
node = rclpy.create_node("bare_description_subscriber")
got = []
node.create_subscription(String, "/robot_description", lambda m: got.append(len(m)), LATCHED_QOS, raw=True)
deadline = time.monotonic() + 60
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
got.clear()
before = hwm()
print("READY", flush=True)
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
print("GROWN_KB", hwm() - before, got, flush=True)
"""


def _hwm_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(re.search(r"^VmHWM:\s+(\d+) kB", fh.read(), re.M).group(1))


def test_oversized_description_is_refused_from_its_serialized_size(probe):
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    desc = probe.publisher(String, "/robot_description", LATCHED_QOS)
    desc.publish(String(data=UR5E))
    floor = subprocess.Popen([sys.executable, "-c", FLOOR], stdout=subprocess.PIPE, text=True)
    try:
        with node_running(node_argv("rbot_kinematics.nodes.fk_node")) as proc:
            proc.wait_for_output(r"chain base_link -> tool0", 30)
            assert floor.stdout.readline().strip() == "READY"
            before = _hwm_kb(proc.pid)
            head, tail = '<robot name="hostile"><link name="a"/><!-- ', " --></robot>"
            desc.publish(String(data=head + "x" * (HOSTILE_BYTES - len(head) - len(tail)) + tail))
            refused = probe.wait_for(lambda: [s for s in diag_status(diags, "fk_node")
                                              if s.level == DiagnosticStatus.ERROR
                                              and "refused before it was read" in s.message], 60,
                                     "the ERROR refusing the 8 MB description")
            assert f"{HOSTILE_BYTES} bytes" in refused[0].message, refused[0].message
            grown_mb = (_hwm_kb(proc.pid) - before) / 1024
            floor_line = floor.communicate(timeout=60)[0]
            floor_mb = int(re.search(r"GROWN_KB (\d+)", floor_line).group(1)) / 1024
            assert grown_mb <= 1.1 * floor_mb + 2.0, f"fk_node grew {grown_mb:.1f} MB, a bare subscriber " \
                                                     f"{floor_mb:.1f} MB for an 8 MB description"
            desc.publish(String(data=UR5E.replace("ur5e", "ur5e_again")))  # and a good one is still taken
            proc.wait_for_output(r"tree 'ur5e_again'", 20)
    finally:
        floor.kill()
        floor.wait()
