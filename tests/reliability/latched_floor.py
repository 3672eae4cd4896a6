"""The floor of a restart: a bare rclpy process that subscribes to one latched topic, prints ``ready``, and
exits when the latched sample arrives (``python latched_floor.py TOPIC pkg.msg/Type``). The time between the two
is what DDS discovery and the transient-local hand-over alone cost on this machine, in this run. Both lines carry
``time.monotonic()`` (CLOCK_MONOTONIC, comparable across processes).

With a third argument (``... ECHO_TOPIC``) it also answers, as a node does: once it has the sample it publishes a
latched ``std_msgs/String`` on ECHO_TOPIC and stays up (at most 60 s) until it is stopped, so that the time to an
answer the test receives costs the discovery in both directions, as the node's own answer does."""
from __future__ import annotations

import importlib
import sys
import time

import rclpy
from std_msgs.msg import String

from rbot_msgs_py.node_utils import LATCHED_QOS


def main() -> int:
    topic, type_name = sys.argv[1], sys.argv[2]
    module, cls = type_name.split("/")
    msg_type = getattr(importlib.import_module(module), cls)
    rclpy.init()
    node = rclpy.create_node("latched_floor")
    got = []
    node.create_subscription(msg_type, topic, got.append, LATCHED_QOS)
    echo = node.create_publisher(String, sys.argv[3], LATCHED_QOS) if len(sys.argv) > 3 else None
    print(f"ready {time.monotonic():.6f}", flush=True)
    try:
        while not got:
            rclpy.spin_once(node, timeout_sec=0.05)
        print(f"got {time.monotonic():.6f}", flush=True)
        if echo is not None:
            echo.publish(String(data="got"))
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
