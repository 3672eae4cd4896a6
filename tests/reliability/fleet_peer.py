"""The two ends of the Discovery Server test (test_discovery_server.py), each run in its own network namespace.

    python fleet_peer.py inputs SECONDS OUT.json    # the robot's inputs: latched + streams, stamps recorded
    python fleet_peer.py outputs SECONDS OUT.json   # the nodes' outputs: each receipt's stamp and time recorded
    python fleet_peer.py late TIMEOUT               # a late joiner: exits 0 once it holds robot_description

``inputs`` publishes, once and latched, ``/robot_description`` (the arm of tests/fuzz/harness.make_scene), the
fiducial model and the ICP model, then streams JointStates (50 Hz), measured fiducials (20 Hz) and scans (2 Hz)
built from a known motion; every stamp and its send time (CLOCK_MONOTONIC, shared by the namespaces) is written to
OUT.json at the end. ``outputs`` writes, per output topic, ``[stamp_ns, received_monotonic]`` pairs. Both print
``ready`` once their entities exist and run for SECONDS at most.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent / "fuzz"), str(HERE.parent / "nodes"), str(HERE.parent)]

OUTPUTS = {"/fk_node/ee_pose": "geometry_msgs.msg/PoseStamped",
           "/paired_registration_node/transform": "geometry_msgs.msg/TransformStamped",
           "/icp_node/transform": "geometry_msgs.msg/TransformStamped"}
RATES = {"/joint_states": 50.0, "/tracker/fiducials": 20.0, "/camera/depth/points": 2.0}


def motion():
    import numpy as np
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.02, -0.03, 0.04]).as_matrix()
    T[:3, 3] = [0.01, -0.02, 0.015]
    return T


def _inputs(seconds: float, out: pathlib.Path) -> int:
    import rclpy
    from geometry_msgs.msg import PoseArray
    from harness import make_scene
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import String
    from strategies import _xyz_cloud

    from rbot_msgs_py.data import data_dir
    from rbot_msgs_py.geometry import numpy_to_pose_array
    from rbot_msgs_py.node_utils import LATCHED_QOS
    from rbot_msgs_py.pointcloud2 import create_cloud_xyz

    scene, urdf = make_scene(data_dir())
    T = motion()
    rclpy.init()
    node = rclpy.create_node("fleet_inputs")
    fiducials = numpy_to_pose_array(scene.fiducials, frame_id="model")
    for topic, cls, msg in (("/robot_description", String, String(data=urdf)),
                            ("/tracker/model_fiducials", PoseArray, fiducials),
                            ("/icp_node/model", PointCloud2, create_cloud_xyz(scene.icp_model, "model"))):
        node.create_publisher(cls, topic, LATCHED_QOS).publish(msg)
    names, q = list(scene.joint_names), [0.1, -1.2, 1.0, -0.5, 0.3, 0.2]
    measured = (scene.fiducials - T[:3, 3]) @ T[:3, :3]
    scan = (scene.icp_model[::3] - T[:3, 3]) @ T[:3, :3]
    make = {"/joint_states": (JointState, lambda: JointState(name=names, position=q)),
            "/tracker/fiducials": (PoseArray, lambda: numpy_to_pose_array(measured, frame_id="sensor")),
            "/camera/depth/points": (PointCloud2, lambda: _xyz_cloud(scan))}
    pubs = {t: node.create_publisher(cls, t, 10) for t, (cls, _) in make.items()}
    sent: dict[str, list] = {t: [] for t in make}
    next_at = {t: time.monotonic() for t in make}
    print("ready", flush=True)
    t_end, k = time.monotonic() + seconds, 0
    try:
        while time.monotonic() < t_end:
            now = time.monotonic()
            for t, at in next_at.items():
                if now >= at:
                    k += 1
                    s = 1_980_000_000 * 10**9 + k * 10**6
                    msg = make[t][1]()
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(s, 10**9)
                    msg.header.frame_id = "sensor"
                    pubs[t].publish(msg)
                    sent[t].append([s, now])
                    next_at[t] = at + 1.0 / RATES[t]
            rclpy.spin_once(node, timeout_sec=0.002)
    finally:
        out.write_text(json.dumps(sent))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _msg_type(name: str):
    import importlib

    module, cls = name.split("/")
    return getattr(importlib.import_module(module), cls)


def _outputs(seconds: float, out: pathlib.Path) -> int:
    import rclpy

    rclpy.init()
    node = rclpy.create_node("fleet_outputs")
    got: dict[str, list] = {t: [] for t in OUTPUTS}
    for topic, type_name in OUTPUTS.items():
        node.create_subscription(_msg_type(type_name), topic, lambda m, t=topic: got[t].append(
            [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, time.monotonic()]), 1000)
    print("ready", flush=True)
    t_end = time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        out.write_text(json.dumps(got))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _late(timeout: float) -> int:
    import rclpy
    from std_msgs.msg import String

    from rbot_msgs_py.node_utils import LATCHED_QOS

    rclpy.init()
    node = rclpy.create_node("fleet_late_joiner")
    got = []
    node.create_subscription(String, "/robot_description", got.append, LATCHED_QOS)
    t0 = time.monotonic()
    while not got and time.monotonic() - t0 < timeout:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(f"late joiner {'got' if got else 'did not get'} robot_description after {time.monotonic() - t0:.2f} s",
          flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if got else 1


def main() -> int:
    mode = sys.argv[1]
    if mode == "late":
        return _late(float(sys.argv[2]))
    seconds, out = float(sys.argv[2]), pathlib.Path(sys.argv[3])
    return _inputs(seconds, out) if mode == "inputs" else _outputs(seconds, out)


if __name__ == "__main__":
    raise SystemExit(main())
