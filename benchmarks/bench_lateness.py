"""How late each node's outputs are on this machine now, from the nodes' own ``<node>: timing`` statuses
(rbot_msgs_py.lateness, issue 22 §1): the figures behind the bound docs/nodes.md tells a user to accept under load.

For fk_node (JointState at 250 Hz), paired_registration_node (7 fiducials at 60 Hz) and icp_node (an unorganized
scene of 6000 points at 30 Hz, kd-tree ICP), each started as its own process with its default ``late_after_ms``:
the inputs are sent for ``--seconds`` stamped with their send time, and the node's timing statuses are collected.
Beside each node, in the same run and on the same input topic, a bare relay (an rclpy node that republishes each
message, with the same lateness record around its callback) gives the floor: what the machine's scheduling and
rclpy cost a Python callback at this load, before any of the node's work. Printed per node: outputs, outputs over
the default bound (summed over the 1 s windows), the worst window's p99 and the max processing latency, the
median window p50, the median input age, the relay's p99, the ratio node / relay, and the load average.

    python benchmarks/bench_lateness.py --seconds 20
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

RELAY = """
import sys, rclpy
from rbot_msgs_py.lateness import Lateness
from rbot_msgs_py.node_utils import Parameters, sensor_qos
from {module} import {cls}
rclpy.init()
n = rclpy.create_node("bench_relay")
late = Lateness(n, Parameters(n), default_ms={bound}, bounds="a relay's callback.")
pub = n.create_publisher({cls}, "/bench_late/relayed", 10)
def cb(m):
    t = late.received(m.header.stamp)
    pub.publish(m)
    late.answered(t)
n.create_subscription({cls}, "{topic}", cb, sensor_qos(50))
print("ready", flush=True)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def load() -> str:
    return "load average %.2f %.2f %.2f on %d cores" % (*os.getloadavg(), os.cpu_count() or 0)


def _scene(n: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0.0, 1.0, (2, n))
    return np.vstack([np.c_[u, v, 0 * u], np.c_[0 * u, u, v], np.c_[u, 0 * u, v]])


def _cases():
    from geometry_msgs.msg import PoseArray
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import JointState, PointCloud2

    from rbot_msgs_py.geometry import numpy_to_pose_array
    from rbot_msgs_py.pointcloud2 import create_cloud_xyz

    fid = np.random.default_rng(7).uniform(-0.05, 0.05, (7, 3)) + [0.0, 0.0, 1.0]
    scene = _scene()
    scan = scene @ Rotation.from_rotvec([0.005, -0.004, 0.003]).as_matrix().T + [0.004, -0.003, 0.002]
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]

    def joints(s):
        m = JointState(name=names, position=[0.1] * 6)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(s, 10**9)
        return m

    return [
        ("fk_node", "rbot_kinematics.nodes.fk_node", ("-p", "model_path:=ur5e"), "/joint_states", JointState,
         "sensor_msgs.msg", 250.0, 10.0, joints, None),
        ("paired_registration_node", "rbot_registration.nodes.paired_registration_node",
         ("-r", "~/model:=/bench_late/model", "-r", "~/measured:=/bench_late/measured"), "/bench_late/measured",
         PoseArray, "geometry_msgs.msg", 60.0, 20.0,
         lambda s: numpy_to_pose_array(fid + 0.01, frame_id="tracker", stamp_ns=s),
         ("/bench_late/model", PoseArray, numpy_to_pose_array(fid, frame_id="m"))),
        ("icp_node", "rbot_registration.nodes.icp_node", ("-r", "~/model:=/bench_late/cloud", "-r",
                                                          "~/scan:=/bench_late/scan"), "/bench_late/scan",
         PointCloud2, "sensor_msgs.msg", 30.0, 33.0, lambda s: create_cloud_xyz(scan, "cam", s),
         ("/bench_late/cloud", PointCloud2, create_cloud_xyz(scene, "model"))),
    ]


def _run_case(rx, case, seconds: float) -> None:
    from rbot_msgs_py.node_utils import LATCHED_QOS
    from rbot_testing.processes import NodeProcess

    name, module, args, topic, cls, msg_module, rate, bound, make, model = case
    relay = NodeProcess([sys.executable, "-c", RELAY.format(module=msg_module, cls=cls.__name__, bound=bound,
                                                            topic=topic)]).start()
    node = NodeProcess([sys.executable, "-m", module, "--ros-args", *args]).start()
    try:
        if model is not None:
            rx.node.create_publisher(model[1], model[0], LATCHED_QOS).publish(model[2])
        relay.wait_for_output(r"ready", 90)
        node.wait_for_output(r"model prepared|model: 7 fiducials|\bready\b", 90)
        if name == "icp_node":
            node.wait_for_output(r"model prepared", 90)
        pub = rx.node.create_publisher(cls, topic, 10)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        rx.clear()
        t_end, period, k = time.monotonic() + seconds, 1.0 / rate, 0
        t0 = time.monotonic()
        while time.monotonic() < t_end:
            pub.publish(make(time.time_ns()))
            k += 1
            time.sleep(max(0.0, t0 + k * period - time.monotonic()))
        time.sleep(2.5)  # the last windows' statuses
        _report(name, bound, rate, k, rx.take(f"{name}: timing"), rx.take("bench_relay: timing"))
    finally:
        node.stop(10.0)
        relay.stop(10.0)


def _report(name: str, bound: float, rate: float, sent: int, statuses: list[dict], floor: list[dict]) -> None:
    def figures(st):
        st = [v for v in st if int(v["outputs"]) > 0]
        if not st:
            return None
        return (sum(int(v["outputs"]) for v in st), sum(int(v["late_outputs"]) for v in st),
                statistics.median(float(v["processing_p50_ms"]) for v in st),
                max(float(v["processing_p99_ms"]) for v in st), max(float(v["processing_max_ms"]) for v in st),
                statistics.median(float(v["input_age_p50_ms"]) for v in st), sum(int(v["overtaken"]) for v in st))

    mine, base = figures(statuses), figures(floor)
    if mine is None:
        print(f"{name}: no output in {len(statuses)} timing statuses ({load()})")
        return
    n, late, p50, p99, mx, age, overtaken = mine
    print(f"{name} at {rate:g} Hz ({sent} sent): {n} outputs, {late} over its default {bound:g} ms, {overtaken} "
          f"inputs overtaken; window p50 (median) {p50:.2f} ms, worst window p99 {p99:.2f} ms, max {mx:.2f} ms; "
          f"input age p50 {age:.2f} ms")
    if base is not None:
        print(f"  bare relay beside it: {base[0]} outputs, worst window p99 {base[3]:.3f} ms, max {base[4]:.3f} ms; "
              f"node / relay p99 = {p99 / base[3]:.1f}x  ({load()})")


class _Rx:
    """The bench's own node: it sends the inputs and keeps every timing status's values."""

    def __init__(self) -> None:
        import threading

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        self.node = rclpy.create_node("bench_lateness")
        self._got: list[tuple[str, dict]] = []
        self._lock = threading.Lock()
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 1000)
        self._ex = SingleThreadedExecutor()
        self._ex.add_node(self.node)
        threading.Thread(target=self._ex.spin, daemon=True).start()

    def _on_diag(self, arr) -> None:
        with self._lock:
            self._got += [(s.name, {kv.key: kv.value for kv in s.values}) for s in arr.status
                          if s.name.endswith(": timing")]

    def clear(self) -> None:
        with self._lock:
            self._got.clear()

    def take(self, name: str) -> list[dict]:
        with self._lock:
            return [v for n, v in self._got if n == name]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="how long each node is fed (default 20)")
    ap.add_argument("--only", choices=["fk_node", "paired_registration_node", "icp_node"], help="one node only")
    args = ap.parse_args()
    print(f"bench_lateness: {args.seconds:g} s per node, ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, "
          f"{load()}")
    rx = _Rx()
    for case in _cases():
        if args.only in (None, case[0]):
            _run_case(rx, case, args.seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
