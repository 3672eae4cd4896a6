"""bench_nodes.py's depth-camera workload (issue 21): icp_node on full 640x480 organized frames at 30 Hz.

The frames: the real Kinect captures kinect_seq_1 and kinect_seq_2 at full resolution (organized, NaN where the
camera saw nothing, 307,200 pixels, xyz float32 as a camera driver sends them), in turn, against the model
kinect_seq_0 (271k points, normals k = 30), published through DDS at 30 Hz by a camera process with each
message's stamp the send time. icp_node runs with the settings the README recommends for a depth camera
(point-to-plane, 5 cm, ``association: projective``, tracking with ``constant_velocity``). End to end, as issue
21 defines it: DDS's receipt of the scan -> transform published, which the node measures for each scan
(``latency_ms`` on /diagnostics); beside it, the camera's send (the scan's stamp) -> ~/transform's receipt by the
consumer, which adds both DDS transfers. Every frame not answered must be counted in /diagnostics
(``dropped_scans`` and its reasons ``skipped_*``).

Beside it, in the same run:
- a bare relay floor: an rclpy node that takes the same PointCloud2 and sends a TransformStamped with its header
  (no maths): what DDS and rclpy cost for a 3.7 MB frame before any registration;
- the per-frame work alone, in this process, no DDS, on the same frames, the same model, gate (5 cm) and start
  (the previous frame's result): ours (rbot_registration.projective, the node's path), Open3D's registration_icp
  and small_gicp's PLANE_ICP (30 iterations each, the model normals ours for Open3D, small_gicp's own, 2
  threads); ratio ours / the fastest peer.
Targets: end to end p99 <= 33 ms, p50 <= 20 ms; per-frame work <= 0.5x the fastest peer's.

The DDS side runs in processes of their own (the camera, the relay or icp_node) with rbot's shipped Fast DDS
profile (:func:`_dds_env`). bench_nodes.py passes itself as ``bn`` (pct, load, NodeProcess), so this module
imports nothing from it.
"""
from __future__ import annotations

import sys
import time

import numpy as np

RELAY = """
import rclpy
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import PointCloud2
from rbot_msgs_py.node_utils import sensor_qos
rclpy.init()
n = rclpy.create_node("vga_relay")
pub = n.create_publisher(TransformStamped, "/vga_relay/transform", 10)
def cb(m):
    t = TransformStamped(); t.header = m.header; t.child_frame_id = "relayed"; t.transform.rotation.w = 1.0
    pub.publish(t)
n.create_subscription(PointCloud2, "/bench/vga", cb, sensor_qos(1))
print("ready", flush=True)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def vga_frames(data_dir):
    """[(H, W, 3) float32 organized xyz]: kinect_seq_1 and kinect_seq_2 at full resolution."""
    from rbot_msgs_py.files import read_pcd

    out = []
    for name in ("kinect_seq_1.pcd", "kinect_seq_2.pcd"):
        arr = read_pcd(data_dir / name)
        out.append(np.stack([arr["x"], arr["y"], arr["z"]], axis=-1).astype(np.float32))
    return out


# The camera driver and the consumer in one process of its own: publishes the frames at 30 Hz (stamp = send time)
# once the node answers, and records each answer's receive time and the node's last /diagnostics counters.
CAMERA = """
import json, sys, time
import numpy as np, rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from rbot_msgs_py.files import read_pcd
from rbot_msgs_py.pointcloud2 import create_cloud_xyz
from rbot_msgs_py.time import ns_to_time
data_dir, answers, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
msgs = []
for name in ("kinect_seq_1.pcd", "kinect_seq_2.pcd"):
    a = read_pcd(f"{data_dir}/{name}")
    f = np.stack([a["x"], a["y"], a["z"]], axis=-1).astype(np.float32)
    msgs.append(create_cloud_xyz(f.reshape(-1, 3), "camera_depth_optical_frame", 0, organized_shape=f.shape[:2]))
rclpy.init()
n = rclpy.create_node("vga_camera")
pub = n.create_publisher(PointCloud2, "/bench/vga", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
got, diag, timing, assoc, latency = [], {}, [], {}, []
def on_tf(m):
    got.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, time.time_ns()))
def on_diag(m):
    for st in m.status:
        v = {kv.key: kv.value for kv in st.values}
        if st.name.endswith(": timing") and recording:
            timing.append({k: float(v[k]) for k in ("input_age_p50_ms", "processing_p50_ms", "outputs")})
        if "association" in v and "covariance" in v and recording:  # one status per answered scan
            assoc[v["association"]] = assoc.get(v["association"], 0) + 1
            latency.append(float(v["latency_ms"]))  # the node's own: DDS's receipt of the scan -> published
        if "dropped_scans" in v:
            diag.update({k: x for k, x in v.items() if k.startswith("skipped_") or k in (
                "dropped_scans", "processed_scans", "association")})
n.create_subscription(TransformStamped, answers, on_tf, 100)
n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
def send(k):
    m = msgs[k % len(msgs)]
    m.header.stamp = ns_to_time(time.time_ns())
    pub.publish(m)
def spin_until(t):
    while time.monotonic() < t:
        rclpy.spin_once(n, timeout_sec=max(0.0, min(0.05, t - time.monotonic())))
end = time.monotonic() + 90
k, recording = 0, False
while not got and time.monotonic() < end:  # warm-up: 5 Hz until the node answers
    send(k); k += 1
    spin_until(time.monotonic() + 0.2)
spin_until(time.monotonic() + 2.0)
got.clear()
recording = True
t0, sent = time.monotonic(), int(30 * seconds)
for k in range(sent):
    spin_until(t0 + k / 30.0)
    send(k)
spin_until(time.monotonic() + 2.0)
result = {"sent": sent, "got": got, "diag": diag, "timing": timing, "association": assoc, "latency": latency}
print("RESULT " + json.dumps(result), flush=True)
"""


def _dds_env() -> dict:
    """rbot's shipped Fast DDS profile (UDP, 4 MiB socket buffers, rbot_msgs_py.dds_defaults) and Jazzy's default
    discovery range: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (bench_nodes' other parts) rmw_fastrtps swaps
    the profile's transports for shared memory + UDP with default buffers, and a 3.7 MB best-effort sample then
    loses a fragment in most frames (the bare relay got 45 of 150 that way). The domain id still isolates us."""
    import os

    from rbot_msgs_py.dds_defaults import PROFILE_VARIABLE, shipped_profile

    env = {k: v for k, v in os.environ.items() if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION")}
    env[PROFILE_VARIABLE] = str(shipped_profile())
    return env


def _run_e2e(bn, argv, name, answers, seconds, data_dir, ready=r"ready"):
    """Start a node (the relay or icp_node) and the camera process; return (sent, [(stamp, receive)], diag)."""
    import json
    import subprocess

    env = _dds_env()
    proc = bn.NodeProcess(argv, name=name, env=env).start()
    try:
        proc.wait_for_output(ready, 90)
        out = subprocess.run([sys.executable, "-c", CAMERA, str(data_dir), answers, str(seconds)], env=env,
                             capture_output=True, text=True, timeout=seconds + 200, check=True)
    finally:
        proc.stop(10)
    res = json.loads(out.stdout.split("RESULT ", 1)[1])
    return res["sent"], res["got"], res["diag"], res["timing"], res["association"], res["latency"]


def _per_frame_work(frames, data_dir, repeats: int = 20):
    """ms per frame of ours (the node's path), Open3D and small_gicp, tracking from the previous result."""
    import open3d as o3d
    import small_gicp

    from rbot_msgs_py.files import read_pcd, structured_to_xyz
    from rbot_registration.icp import IcpSettings, prepare_target
    from rbot_registration.projective import ProjectiveTracker

    model = structured_to_xyz(read_pcd(data_dir / "kinect_seq_0.pcd"))[0]
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05, max_iterations=30)
    target = prepare_target(model, settings=settings)
    flat = [f.reshape(-1, 3) for f in frames]
    flat = [f[np.isfinite(f).all(axis=1)].astype(np.float64) for f in flat]
    tracker = ProjectiveTracker(target, settings)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))
    tgt.normals = o3d.utility.Vector3dVector(np.nan_to_num(np.array(target.normals)))
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-12, relative_rmse=1e-12,
                                                             max_iteration=30)
    sg_tgt = small_gicp.PointCloud(model)
    sg_tree = small_gicp.KdTree(sg_tgt, num_threads=2)
    small_gicp.estimate_normals(sg_tgt, sg_tree, num_neighbors=20, num_threads=2)

    def ours(k, T):
        return np.asarray(tracker.register(frames[k % 2], T).T_target_source)

    def open3d(k, T):
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[k % 2]))
        return np.asarray(o3d.pipelines.registration.registration_icp(src, tgt, 0.05, T, est, crit).transformation)

    def sg(k, T):
        return small_gicp.align(sg_tgt, small_gicp.PointCloud(flat[k % 2]), sg_tree, init_T_target_source=T,
                                registration_type="PLANE_ICP", max_correspondence_distance=0.05, num_threads=2,
                                max_iterations=30).T_target_source

    out = {}
    for label, run in (("rbot projective (the node's path)", ours), ("Open3D point-to-plane", open3d),
                       ("small_gicp PLANE_ICP", sg)):
        T, times = np.eye(4), []
        run(0, T)  # warm-up
        for k in range(repeats):
            t = time.perf_counter()
            T = run(k, T)
            times.append((time.perf_counter() - t) * 1e3)
        out[label] = times
    return out


def bench_vga(bn, rx, seconds: float, data_dir) -> None:
    frames = vga_frames(data_dir)
    print(f"  frames: kinect_seq_1/_2, 640x480 organized xyz float32 ({frames[0].size * 4 / 1e6:.2f} MB each), at "
          f"30 Hz for {seconds:.0f} s, from a camera process; DDS: rbot's shipped profile  ({bn.load()})")
    sent, got, _, _, _, _ = _run_e2e(bn, [sys.executable, "-c", RELAY], "vga_relay", "/vga_relay/transform", seconds,
                            data_dir)
    floor = np.array([(r - s) / 1e6 for s, r in got])
    print(f"  bare relay floor: answered {len(got)} of {sent}, end to end p50 {bn.pct(floor, 50):.1f} ms  p99 "
          f"{bn.pct(floor, 99):.1f} ms  ({bn.load()})")
    argv = [sys.executable, "-m", "rbot_registration.nodes.icp_node", "--ros-args", "-r", "~/scan:=/bench/vga",
            "-p", f"model_path:={data_dir / 'kinect_seq_0.pcd'}", "-p", "method:=point_to_plane",
            "-p", "max_correspondence_distance:=0.05", "-p", "max_iterations:=30", "-p", "association:=projective"]
    sent, got, diag, timing, assoc, latency = _run_e2e(bn, argv, "icp_node", "/icp_node/transform", seconds, data_dir,
                                       r"model prepared")
    e2e = np.array([(r - s) / 1e6 for s, r in got])
    own = np.array(latency)
    p50, p99 = bn.pct(own, 50), bn.pct(own, 99)
    print(f"  icp_node: answered {len(got)} of {sent} ({100 * len(got) / max(sent, 1):.0f} %); its /diagnostics at the "
          f"end: {diag}; association per scan: {assoc}  ({bn.load()})")
    print(f"  end to end as issue 21 defines it, DDS's receipt of the scan -> transform published (each scan's "
          f"latency_ms, {own.size} scans): p50 {p50:.1f} ms  p99 {p99:.1f} ms")
    print(f"  targets p99 <= 33 ms: {'met' if p99 <= 33 else 'NOT met'}; p50 <= 20 ms: "
          f"{'met' if p50 <= 20 else 'NOT met'}")
    print(f"  camera's send -> the consumer's receipt (adds both DDS transfers): p50 {bn.pct(e2e, 50):.1f} ms  p99 "
          f"{bn.pct(e2e, 99):.1f} ms, above the bare relay's p50 {bn.pct(e2e, 50) - bn.pct(floor, 50):.1f} ms")
    windows = [w for w in timing if w["outputs"] > 0]
    if windows:  # the node's own "icp_node: timing" status, once a second: where the time goes
        age = float(np.nanmedian([w["input_age_p50_ms"] for w in windows]))
        print(f"  the scan's age at receipt (its stamp is the camera's send time; median over {len(windows)} windows "
              f"of their p50): {age:.1f} ms, DDS's transfer of 3.7 MB")
    work = _per_frame_work(frames, data_dir)
    for label, times in work.items():
        print(f"  per-frame work, {label:<36} p50 {bn.pct(times, 50):7.1f} ms  p99 {bn.pct(times, 99):7.1f} ms")
    ours = bn.pct(work["rbot projective (the node's path)"], 50)
    best_label, best = min(((k, bn.pct(v, 50)) for k, v in work.items() if not k.startswith("rbot")),
                           key=lambda kv: kv[1])
    print(f"  ratio ours / fastest peer ({best_label}): {ours / best:.2f}x, target <= 0.5x: "
          f"{'met' if ours <= 0.5 * best else 'NOT met'}  ({bn.load()})")
