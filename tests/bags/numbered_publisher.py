"""Test helper process: publishes numbered std_msgs/String messages ("n 0", "n 1", ...) on /numbers.

    python numbered_publisher.py COUNT RATE_HZ [--unknown]

Also publishes a latched /latched String, and with --unknown a shape_msgs/Mesh on /unknown_type (a type
the recorder under test is made unable to import). COUNT 0 means forever. Prints "publishing" when its
first subscriber on /numbers matched, "done" at the end.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String


def main() -> int:
    count, rate = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("numbered_publisher")
    pub = node.create_publisher(String, "/numbers", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    latched = node.create_publisher(
        String, "/latched", QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    )
    latched.publish(String(data="latched hello"))
    if "--unknown" in sys.argv:
        from shape_msgs.msg import Mesh

        unknown = node.create_publisher(Mesh, "/unknown_type", 10)
    else:
        unknown = None
    try:
        while pub.get_subscription_count() == 0:
            time.sleep(0.01)
        time.sleep(0.3)
        print("publishing", flush=True)
        i = 0
        next_t = time.monotonic()
        while count == 0 or i < count:
            pub.publish(String(data=f"n {i}"))
            if unknown is not None and i % 10 == 0:
                unknown.publish(Mesh())
            i += 1
            next_t += 1.0 / rate
            time.sleep(max(0.0, next_t - time.monotonic()))
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
        print("done", flush=True)
        while True:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
