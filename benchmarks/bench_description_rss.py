"""fk_node's peak RSS while it refuses hostile robot_description messages (issue 22 §4).

    ROS_DOMAIN_ID=44 .venv/bin/python benchmarks/bench_description_rss.py [--sizes 5 7.5 10] [--limit-mb 4]

For each size, a fresh fk_node (taking its URDF from the latched topic) first gets the UR5e's URDF; then this
script publishes one description of that many MB (a URDF whose comment fills it, so that only the size check can
refuse it) and waits for the node's ERROR on /diagnostics. Printed: the growth of the node's peak RSS (VmHWM)
over its peak before the hostile message, in MB and as a multiple of ``max_description_bytes`` (issue 22 asks
for at most 2x), and whether the node still takes a good description afterwards.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from rbot_kinematics.model import data_path
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_testing.processes import NodeProcess


def peak_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(re.search(r"^VmHWM:\s+(\d+) kB", fh.read(), re.M).group(1))


def hostile(n_bytes: int) -> str:
    head, tail = '<robot name="hostile"><link name="a"/><!-- ', " --></robot>"
    return head + "x" * (n_bytes - len(head) - len(tail)) + tail


class Side:
    """This script's node: the latched robot_description publisher and a /diagnostics listener."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_description_rss", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.errors: list[str] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 100)

    def _diag(self, msg: DiagnosticArray) -> None:
        self.errors += [s.message for s in msg.status if s.name.startswith("fk_node:") and s.level == b"\x02"]

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return False

    def publisher(self):  # a new one per node process: the latched sample is the last one only
        return self.node.create_publisher(String, "/robot_description", LATCHED_QOS)


def one(side: Side, size_mb: float, limit: int) -> tuple[float, bool]:
    ur5e = data_path("ur5e.urdf").read_text()
    pub = side.publisher()
    pub.publish(String(data=ur5e))
    argv = [sys.executable, "-m", "rbot_kinematics.nodes.fk_node", "--ros-args", "-p",
            f"max_description_bytes:={limit}"]
    proc = NodeProcess(argv).start()
    try:
        proc.wait_for_output(r"chain base_link -> tool0", 60)
        side.spin_until(lambda: False, 1.0)
        before = peak_kb(proc.pid)
        side.errors.clear()
        pub.publish(String(data=hostile(int(size_mb * 1e6))))
        if not side.spin_until(lambda: any("max_description_bytes" in e for e in side.errors), 60):
            raise RuntimeError(f"no ERROR for the {size_mb} MB description:\n{proc.describe()}")
        grown = (peak_kb(proc.pid) - before) / 1024
        pub.publish(String(data=ur5e.replace("ur5e", "ur5e_again")))
        try:
            proc.wait_for_output(r"tree 'ur5e_again'", 30)
            alive = proc.poll() is None
        except Exception:
            alive = False
    finally:
        proc.stop(10.0)
        side.node.destroy_publisher(pub)
    return grown, alive


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[5.0, 7.5, 10.0], help="hostile sizes, MB")
    ap.add_argument("--limit-mb", type=float, default=4.0, help="max_description_bytes, MiB (default 4)")
    args = ap.parse_args()
    limit = int(args.limit_mb * (1 << 20))
    side = Side()
    print(f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}  load {os.getloadavg()[0]:.1f}  "
          f"max_description_bytes {limit / 2**20:.1f} MiB")
    print(f"{'size MB':>8} {'peak RSS growth MB':>19} {'x limit':>8} {'good URDF after':>16}")
    try:
        for size in args.sizes:
            grown, alive = one(side, size, limit)
            print(f"{size:8.1f} {grown:19.1f} {grown / (limit / 2**20):8.2f} {'yes' if alive else 'NO':>16}")
    finally:
        side.executor.shutdown()
        side.node.destroy_node()
        rclpy.try_shutdown(context=side.context)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
