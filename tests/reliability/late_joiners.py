"""Late joiners of the latched topics (``python late_joiners.py N TIMEOUT [AT_ONCE]``).

Each of the ``N`` joiners is a DDS participant of its own (an rclpy context, as a new process would have), made
after the samples were published: it subscribes to ``/robot_description`` and the ICP model (reliable, transient
local, depth 1) and to ``/tf_static`` (tf2_ros's static QoS), spins until it holds all three or ``TIMEOUT`` s have
passed, prints ``joiner K got [topics] in S s`` and is destroyed. ``AT_ONCE`` joiners (default 6) are alive at a
time, so that a run does not wait for one discovery after another. A last line ``done`` ends the run.
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.node_utils import LATCHED_QOS, TF_STATIC_QOS

TOPICS = {"/robot_description": (String, LATCHED_QOS), "/late/model": (PointCloud2, LATCHED_QOS),
          "/tf_static": (TFMessage, TF_STATIC_QOS)}


class Joiner:
    def __init__(self, k: int) -> None:
        self.k, self.got, self.t0 = k, set(), time.monotonic()
        print(f"starting {k}", flush=True)  # a run that hangs shows where
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"late_joiner_{k}", context=self.context)
        for topic, (cls, qos) in TOPICS.items():
            self.node.create_subscription(cls, topic, lambda m, t=topic: self.got.add(t), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def done(self, timeout: float) -> bool:
        return len(self.got) == len(TOPICS) or time.monotonic() - self.t0 > timeout

    def close(self) -> None:
        print(f"joiner {self.k} got {sorted(self.got)} in {time.monotonic() - self.t0:.2f} s", flush=True)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def main() -> int:
    n, timeout = int(sys.argv[1]), float(sys.argv[2])
    at_once = int(sys.argv[3]) if len(sys.argv) > 3 else 6
    active: list[Joiner] = []
    started = 0
    while started < n or active:
        if started < n and len(active) < at_once:
            active.append(Joiner(started))
            started += 1
        for j in list(active):
            j.executor.spin_once(timeout_sec=0.0)
            if j.done(timeout):
                j.close()
                active.remove(j)
        time.sleep(0.005)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
