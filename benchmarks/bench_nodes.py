"""Live node figures over real DDS (localhost, own ROS_DOMAIN_ID), each next to a peer measured in the same run.

    .venv/bin/python benchmarks/bench_nodes.py [--fk-seconds 10] [--fk-rate 1000] [--fk-rounds 1]
                                               [--icp-seconds 10] [--skip-fk] [--skip-icp]
                                               [--vga-seconds 10] [--skip-vga]

fk      fk_node (the shipped UR5e URDF as model_path, ignore_timestamp: every JointState goes to /tf) fed
        JointState at 1 kHz for 10 s by a paced thread here, with /tf on (this process subscribes to ~/ee_pose,
        a tf listener process of its own to /tf, so the node computes and sends both); latency = the output's DDS
        receive time minus the JointState's header stamp (both this host's system clock), for both outputs.
        Reports p50/p99/max and lost messages (the run fails if any JointState goes unanswered on either).
        Peers: a bare rclpy relay node (JointState in, PoseStamped with the same header out, no maths), the floor
        that DDS + rclpy put under any Python node; the same relay sending a TFMessage on /tf as well, to the
        same tf listener process (so both runs put the same traffic on this 2-core machine); ratio = fk_node /
        relay, the three runs repeated --fk-rounds times; each node process's CPU time per JointState; and, with
        no ROS at all, a loop in a process of its own that wakes on the same 1 kHz schedule, whose lateness is the
        floor this machine puts under any latency figure.
        Targets (issue 11): p99 <= 1.3x the relay's, p50 <= 1.25x the relay's, no loss.
icp     icp_node (point-to-plane, model = the real scan kinect_seq_0.pcd, 271k points) fed the Kinect frames the
        depth bag holds (160x120 decimated, moved by rbot-sim's camera trajectory, all three captures in turn) at
        10 Hz for 10 s; per frame end to end = ~/transform receive time minus the scan's stamp. Reports p50/p99,
        the share of frames answered (the node skips, never queues), the node's own latency from its
        /diagnostics, and the slowest frames.
        Peers: Open3D's registration_icp (point-to-plane, same distance, same model normals) on the same frames
        in this process, per frame (ratio = icp_node end to end / Open3D ICP alone); and our own core with no
        ROS, the same frames paced at 10 Hz in a process of its own (finish time - scheduled time): what the
        machine adds at p99 without any ROS.
        Target (issue 6): <= 100 ms per frame end to end.
vga     icp_node on full 640x480 organized Kinect frames at 30 Hz (issue 21), beside a bare relay floor and the
        per-frame work of ours, Open3D and small_gicp in the same run: nodes_vga.py (its docstring).
The machine is shared (2 cores, several engineers): the 1-min load average is printed with each figure.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import struct
import sys
import threading
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("ROS_DOMAIN_ID", str(170 + os.getpid() % 30))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# Open3D bundles a TBB older than numba accepts: numba would try it first, warn, and fall back to OpenMP.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from rbot_kinematics.model import data_path  # noqa: E402
from rbot_msgs_py.data import data_dir  # noqa: E402
from rbot_msgs_py.files import read_pcd, structured_to_xyz  # noqa: E402
from rbot_msgs_py.own_thread import OwnThreadSubscription  # noqa: E402
from rbot_msgs_py.pointcloud2 import create_cloud_xyz  # noqa: E402
from rbot_msgs_py.time import ns_to_time  # noqa: E402
from rbot_sim import ground_truth as gt  # noqa: E402
from rbot_testing.processes import NodeProcess  # noqa: E402

# The peer: a bare rclpy relay (no maths), spun by rclpy.spin as most Python nodes are. With "tf" as its argument
# it also sends what fk_node sends on /tf (one TFMessage per JointState, here of one transform with the
# JointState's header), so that both runs put the same messages on the wire to the same listener processes.
RELAY = """
import sys
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import PoseStamped, TransformStamped
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage
rclpy.init()
n = rclpy.create_node("relay_peer")
pub = n.create_publisher(PoseStamped, "/relay_peer/ee_pose", 1000)
tf = n.create_publisher(TFMessage, "/tf", 1000) if "tf" in sys.argv else None
def cb(m):
    out = PoseStamped(); out.header = m.header; out.pose.orientation.w = 1.0; pub.publish(out)
    if tf is not None:
        t = TransformStamped(); t.header = m.header; t.child_frame_id = "relayed"; t.transform.rotation.w = 1.0
        tf.publish(TFMessage(transforms=[t]))
n.create_subscription(JointState, "joint_states", cb, QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
print("ready", flush=True)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""

# Where a stamp sits in the little-endian CDR bytes (after the 4-byte encapsulation header): a PoseStamped begins
# with header.stamp; a TFMessage with its sequence length, then the first transform's header.stamp. The
# receivers take raw bytes and read the stamp there (deserializing every message in Python would make the
# measuring processes, not the nodes, the bottleneck); the first message of each topic is deserialized too, and
# the two stamps must agree.
STAMP_AT = {"PoseStamped": 4, "TFMessage": 8}

# A tf listener of its own (as RViz or a tf2 buffer would be): it records each /tf message's stamp and DDS
# receive time and prints them as JSON when stopped.
TF_LISTENER = """
import json, struct, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from tf2_msgs.msg import TFMessage
from rbot_msgs_py.own_thread import OwnThreadSubscription
rclpy.init()
n = rclpy.create_node("bench_tf_listener")
rec, last = [], [None]
def cb(raw, info):
    if not rec:
        st = deserialize_message(raw, TFMessage).transforms[0].header.stamp
        assert struct.unpack_from("<iI", raw, %d) == (st.sec, st.nanosec), "stamp not where STAMP_AT says"
    sec, nsec = struct.unpack_from("<iI", raw, %d)
    rec.append((sec * 10**9 + nsec, info.get("received_timestamp") or time.time_ns()))
    last[0] = time.monotonic()
sub = OwnThreadSubscription(n, TFMessage, "/tf", cb, QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
                            name="tf listener", raw=True, message_info=True)
print("ready", flush=True)
try:  # until 3 s without a message once they came (everything queued is taken), or a signal
    while rclpy.ok() and (last[0] is None or time.monotonic() - last[0] < 3.0):
        rclpy.spin_once(n, timeout_sec=0.1)
except BaseException:
    pass
sub.close()
print("RECORDS " + json.dumps(rec), flush=True)
""" % (STAMP_AT["TFMessage"], STAMP_AT["TFMessage"])


def load() -> str:
    return f"load {os.getloadavg()[0]:.2f}"


def pct(a, q) -> float:
    a = np.asarray(a)
    return float(np.percentile(a, q)) if a.size else float("nan")


class Receiver:
    """Own context; records (stamp_ns, dds_receive_ns) per message, each topic on a thread of its own
    (rbot_msgs_py.own_thread: the lightest way to receive in rclpy, so the measuring process loads the machine
    as little as it can, equally in every run)."""

    def __init__(self) -> None:
        from rclpy.context import Context

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_nodes", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)  # for the /diagnostics subscription
        self.executor.add_node(self.node)
        self.records: dict[str, list[tuple[int, int]]] = {}
        self._subs: list[OwnThreadSubscription] = []
        self._stop = False
        self._t = threading.Thread(target=self._spin, daemon=True)
        self._t.start()

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.01)

    def listen(self, cls, topic: str) -> list[tuple[int, int]]:
        """Record every message of ``topic`` by its stamp (read from the raw bytes, see STAMP_AT)."""
        if topic in self.records:
            return self.records[topic]
        rec = self.records.setdefault(topic, [])
        at = STAMP_AT.get(cls.__name__)

        def cb(msg, info) -> None:
            received = info.get("received_timestamp") or time.time_ns()
            if at is None:  # any other type: deserialized by rclpy, stamp from its header
                header = msg.header
                rec.append((header.stamp.sec * 10**9 + header.stamp.nanosec, received))
                return
            if not rec:
                m = deserialize_message(msg, cls)
                st = (m.transforms[0].header if cls is TFMessage else m.header).stamp
                if struct.unpack_from("<iI", msg, at) != (st.sec, st.nanosec):
                    raise RuntimeError(f"{cls.__name__}: the stamp is not at byte {at}")
            sec, nsec = struct.unpack_from("<iI", msg, at)
            rec.append((sec * 10**9 + nsec, received))

        self._subs.append(OwnThreadSubscription(
            self.node, cls, topic, cb, QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE),
            name=f"receive {topic}", raw=at is not None, message_info=True))
        return rec

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        self._stop = True
        self._t.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` (all its threads) so far: the node's own cost per message,
    which, unlike latency, another process's load does not change much."""
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.02)
    raise RuntimeError(f"timed out waiting for {what}")


def paced(rate: float, n: int, start_delay_s: float = 0.0):
    """Yield ``(k, due_ns)`` for k = 0..n-1 at ``rate`` Hz, each once ``time.monotonic_ns()`` has reached its
    due time (a late step is yielded at once: the schedule does not slip)."""
    t0 = time.monotonic_ns() + int(start_delay_s * 1e9)
    for k in range(n):
        due = t0 + int(k * 1e9 / rate)
        while (d := due - time.monotonic_ns()) > 0:
            time.sleep(d / 1e9)
        yield k, due


def paced_publish(pub, make, rate: float, seconds: float) -> int:
    """Publish make(k, stamp_ns) at ``rate`` Hz for ``seconds`` from this thread; returns the count sent."""
    n = int(rate * seconds)
    for k, _ in paced(rate, n):
        pub.publish(make(k, time.time_ns()))
    return n


def fk_run(rx: Receiver, pub, make, label: str, argv: list[str], topics: dict, seconds: float,
           rate: float, tf_listener: bool = False) -> dict[str, tuple[float, float, float, int]]:
    """Start one node, feed it ``rate`` Hz for ``seconds``; per output topic (p50, p99, max ms, lost).
    ``tf_listener``: /tf is received by a listener process of its own (TF_LISTENER)."""
    recs = {t: rx.listen(cls, t) for t, cls in topics.items()}
    listener = NodeProcess([sys.executable, "-c", TF_LISTENER], name="tf listener").start() if tf_listener else None
    proc = NodeProcess(argv, name=label).start()
    try:
        proc.wait_for_output(r"ready", 30)
        if listener is not None:
            listener.wait_for_output(r"ready", 30)
        wait(lambda: pub.get_subscription_count() >= 1 and all(rx.node.count_publishers(t) >= 1 for t in topics)
             and (listener is None or rx.node.count_subscribers("/tf") >= 1), 20, label)
        time.sleep(1.0)  # discovery both ways
        paced_publish(pub, make, 50, 0.5)  # warm-up (not counted)
        time.sleep(0.5)
        for rec in recs.values():
            rec.clear()
        t0 = time.time_ns()
        cpu0 = cpu_seconds(proc.pid)
        sent = paced_publish(pub, make, rate, seconds)
        time.sleep(1.0)
        cpu_us = (cpu_seconds(proc.pid) - cpu0) / sent * 1e6
    finally:
        proc.stop(10)
        if listener is not None:
            try:
                listener.wait(60.0)  # it exits once it has taken every queued /tf message
            except Exception:
                pass
            listener.stop(10)
    if listener is not None:
        line = [ln for ln in listener.stdout_text().splitlines() if ln.startswith("RECORDS ")]
        recs["/tf"] = [tuple(r) for r in json.loads(line[-1][8:])] if line else []
    print(f"  {label:10s} CPU time of the node's process: {cpu_us:.0f} us per JointState ({load()})")
    out = {}
    for topic, rec in recs.items():
        got = [(s, r) for s, r in rec if s >= t0]
        lat = np.array([(r - s) / 1e6 for s, r in got])
        out[topic] = (pct(lat, 50), pct(lat, 99), pct(lat, 100), sent - len({s for s, _ in got}))
        print(f"  {label:10s} {topic:18s}: {sent} JointStates at {rate:.0f} Hz, answered {len(got)}, lost "
              f"{out[topic][3]}; latency p50 {out[topic][0]:.3f} ms  p99 {out[topic][1]:.3f} ms  max "
              f"{out[topic][2]:.3f} ms  ({load()})")
    return out


def fk_own_cost(n: int = 3000) -> None:
    """The node's own path, no DDS in between: fk_node's JointState callback (with /tf and ~/ee_pose wanted) and
    the relay's callback, each called n times in this process on the same messages; per call p50/p99 in us."""
    from rclpy.context import Context

    from rbot_kinematics.nodes.fk_node import FkNode

    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    msgs = []
    for k in range(n):
        m = JointState(name=names, position=[1e-3 * k] * 6, velocity=[0.1] * 6)
        m.header.stamp = ns_to_time(10**12 + k * 10**6)
        msgs.append(m)
    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = FkNode(context=context, parameter_overrides=[
            rclpy.parameter.Parameter("model_path", value=str(data_path("ur5e.urdf"))),
            rclpy.parameter.Parameter("ignore_timestamp", value=True)])
        for pub in (node._pub_tf, node._pub_pose):  # as if a tf listener and an ee_pose subscriber were there
            pub.get_subscription_count = lambda: 1
        relay_pub = node.create_publisher(PoseStamped, "/bench_own_cost/relay", 10)

        def relay(m: JointState) -> None:
            out = PoseStamped()
            out.header = m.header
            out.pose.orientation.w = 1.0
            relay_pub.publish(out)

        for label, cb in (("relay callback", relay), ("fk_node callback", node._on_joint_state)):
            for m in msgs[:200]:
                cb(m)
            cost = []
            for m in msgs:
                t = time.perf_counter_ns()
                cb(m)
                cost.append((time.perf_counter_ns() - t) / 1e3)
            print(f"  own path, no DDS: {label:16s} p50 {pct(cost, 50):6.1f} us  p99 {pct(cost, 99):6.1f} us  "
                  f"({load()})")
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def bench_fk(rx: Receiver, seconds: float, rate: float, rounds: int = 1) -> bool:
    names = ["wrist_3_joint", "shoulder_pan_joint", "elbow_joint", "wrist_1_joint", "shoulder_lift_joint",
             "wrist_2_joint"]
    traj = gt.arm_trajectory(7, tuple(names))

    def make(k: int, stamp: int) -> JointState:
        q, dq = traj.at(k / rate)
        m = JointState(name=names, position=q.tolist(), velocity=dq.tolist())
        m.header.stamp = ns_to_time(stamp)
        return m

    pub = rx.node.create_publisher(JointState, "/joint_states",
                                   QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    fk_own_cost()
    late = run_alone("floor", str(rate), str(seconds))  # the floor, no ROS, in a process of its own
    print(f"  no-ROS 1 kHz wake-up loop: lateness p50 {pct(late, 50):.3f} ms  p99 {pct(late, 99):.3f} ms  max "
          f"{max(late):.1f} ms  ({load()})")
    fk_argv = [sys.executable, "-m", "rbot_kinematics.nodes.fk_node", "--ros-args", "-p",
               f"model_path:={data_path('ur5e.urdf')}", "-p", "ignore_timestamp:=true"]
    pose = {"/relay_peer/ee_pose": PoseStamped}
    runs = (  # label, argv, topics received here, /tf listener process
        ("relay", [sys.executable, "-c", RELAY], pose, False),
        ("relay+tf", [sys.executable, "-c", RELAY, "tf"], pose, True),
        ("fk_node", fk_argv, {"/fk_node/ee_pose": PoseStamped}, True),
    )
    ok = True
    for r in range(rounds):
        got = {label: fk_run(rx, pub, make, label, argv, topics, seconds, rate, tf_listener=listener)
               for label, argv, topics, listener in runs}
        for peer in ("relay", "relay+tf"):
            p50, p99 = got[peer]["/relay_peer/ee_pose"][:2]
            for topic, (f50, f99, _, lost) in got["fk_node"].items():
                met = f99 <= 1.3 * p99 and f50 <= 1.25 * p50 and lost == 0
                print(f"  round {r + 1}: fk_node {topic} / {peer} ee_pose: p50 {f50 / p50:.2f}x, p99 {f99 / p99:.2f}x;"
                      f" targets p50 <= 1.25x, p99 <= 1.3x, no loss: {'met' if met else 'NOT met'}  ({load()})")
                ok = ok and lost == 0
    return ok


def icp_frames(data_dir: pathlib.Path, n: int) -> list[tuple[np.ndarray, tuple[int, int]]]:
    """The depth bag's frames: the three Kinect captures in turn, 160x120, moved by rbot-sim's camera path."""
    scans = []
    for name in ("kinect_seq_0.pcd", "kinect_seq_1.pcd", "kinect_seq_2.pcd"):
        arr = read_pcd(data_dir / name)[::4, ::4]
        xyz, _ = structured_to_xyz(arr, remove_nonfinite=False)
        scans.append((xyz, arr.shape))
    traj = gt.camera_trajectory(7)
    return [(gt.transform_points(traj.at(k / 10.0), scans[k % 3][0]), scans[k % 3][1]) for k in range(n)]


def floor_loop(rate: float, seconds: float) -> list[float]:
    """No ROS: wake on a ``rate`` Hz schedule; the lateness (ms) of each wake-up."""
    return [(time.monotonic_ns() - due) / 1e6 for _, due in paced(rate, int(rate * seconds), 0.001)]


def icp_alone(data_dir: pathlib.Path, seconds: float) -> list[float]:
    """No ROS: our core on the depth frames paced at 10 Hz, tracking as icp_node does; per frame, finish time
    minus the frame's scheduled time (ms)."""
    from rbot_registration.icp import IcpSettings, icp, prepare_target

    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05, max_iterations=30)
    target = prepare_target(structured_to_xyz(read_pcd(data_dir / "kinect_seq_0.pcd"))[0], settings=settings)
    frames = icp_frames(data_dir, int(10 * seconds))
    icp(frames[1][0], target, settings)  # warm-up, as the node gets
    T, out = np.eye(4), []
    for k, due in paced(10.0, len(frames), 0.1):
        res = icp(frames[k][0], target, settings, T)
        out.append((time.monotonic_ns() - due) / 1e6)
        if res.converged:
            T = np.array(res.T_target_source)
    return out


def run_alone(*args: str) -> list[float]:
    """One of the no-ROS peers above, in a fresh process of its own (no executor thread beside it)."""
    import json
    import subprocess

    out = subprocess.run([sys.executable, __file__, "--peer", *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_icp(rx: Receiver, seconds: float, data_dir: pathlib.Path) -> None:
    import open3d as o3d

    from rbot_registration.icp import IcpSettings, prepare_target

    model_path = data_dir / "kinect_seq_0.pcd"
    n = int(10 * seconds)
    frames = icp_frames(data_dir, n)

    def make(k: int, stamp: int) -> PointCloud2:
        xyz, shape = frames[k]
        return create_cloud_xyz(xyz, "camera_depth_optical_frame", stamp, organized_shape=shape)

    pre = [make(k, 0) for k in range(n)]  # build the messages before timing

    def make_fast(k: int, stamp: int) -> PointCloud2:
        m = pre[k]
        m.header.stamp = ns_to_time(stamp)
        return m

    pub = rx.node.create_publisher(PointCloud2, "/bench/scan",
                                   QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE))
    rec = rx.listen(TransformStamped, "/icp_node/transform")
    node_side: dict[int, tuple[float, int]] = {}  # stamp -> (the node's own latency_ms, ICP iterations)

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name.startswith("icp_node") and "latency_ms" in values:
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                node_side[stamp] = (float(values["latency_ms"]), int(values.get("iterations", -1)))

    rx.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, QoSProfile(depth=1000))
    argv = [sys.executable, "-m", "rbot_registration.nodes.icp_node", "--ros-args", "-r", "~/scan:=/bench/scan",
            "-p", f"model_path:={model_path}", "-p", "method:=point_to_plane",
            "-p", "max_correspondence_distance:=0.05", "-p", "max_iterations:=30"]
    proc = NodeProcess(argv, name="icp_node").start()
    try:
        proc.wait_for_output(r"model prepared", 60)
        wait(lambda: pub.get_subscription_count() >= 1 and rx.node.count_publishers("/icp_node/transform") >= 1,
             20, "icp_node")
        time.sleep(1.0)
        paced_publish(pub, make_fast, 2, 1.0)  # warm-up
        time.sleep(2.0)
        rec.clear()
        t0 = time.time_ns()
        sent = paced_publish(pub, make_fast, 10.0, seconds)
        time.sleep(2.0)
    finally:
        proc.stop(10)
    got = [(s, r) for s, r in rec if s >= t0]
    e2e = np.array([(r - s) / 1e6 for s, r in got])
    print(f"  icp_node  : {sent} frames at 10 Hz (160x120, ~17k finite points), answered {len(got)} "
          f"({100 * len(got) / sent:.0f} %), end to end p50 {pct(e2e, 50):.1f} ms  p99 {pct(e2e, 99):.1f} ms  "
          f"({load()})")
    inside = [node_side[s] for s, _ in got if s in node_side]
    if inside:
        own = [ms for ms, _ in inside]
        print(f"  icp_node's own latency (scan received -> transform published, from its diagnostics): p50 "
              f"{pct(own, 50):.1f} ms  p99 {pct(own, 99):.1f} ms; ICP iterations p50 "
              f"{pct([it for _, it in inside], 50):.0f}")
        worst = sorted(((r - s) / 1e6, node_side.get(s, (float("nan"), -1))) for s, r in got)[-3:]
        print("  slowest frames end to end: " + ", ".join(
            f"{e:.1f} ms (inside the node {ms:.1f} ms, {it} iterations)" for e, (ms, it) in reversed(worst)))

    # Peer: Open3D point-to-plane ICP on the same frames, same distance, the same model normals, from the
    # previous frame's result (as icp_node's tracking does).
    model_xyz, _ = structured_to_xyz(read_pcd(model_path))
    target = prepare_target(model_xyz, settings=IcpSettings(method="point_to_plane"))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))
    tgt.normals = o3d.utility.Vector3dVector(np.nan_to_num(np.array(target.normals)))
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-12, relative_rmse=1e-12,
                                                             max_iteration=30)
    T = np.eye(4)
    times = []
    for xyz, _ in frames[:30]:
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[np.isfinite(xyz).all(axis=1)]))
        t = time.perf_counter()
        res = o3d.pipelines.registration.registration_icp(src, tgt, 0.05, T, est, crit)
        times.append((time.perf_counter() - t) * 1e3)
        T = res.transformation
    print(f"  Open3D ICP: p50 {pct(times, 50):.1f} ms per frame (in process, no DDS)  ({load()})")
    alone = run_alone("icp", str(data_dir), str(seconds))
    print(f"  rbot ICP alone, paced at 10 Hz (own process, no ROS): p50 {pct(alone, 50):.1f} ms  p99 "
          f"{pct(alone, 99):.1f} ms  ({load()})")
    print(f"  ratio icp_node end to end / Open3D ICP: p50 {pct(e2e, 50) / pct(times, 50):.2f}x   "
          f"target <= 100 ms: {'met' if pct(e2e, 99) <= 100 else 'NOT met'} (p99)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fk-seconds", type=float, default=10.0)
    ap.add_argument("--fk-rate", type=float, default=1000.0)
    ap.add_argument("--fk-rounds", type=int, default=1, help="relay / fk_node pairs, alternating")
    ap.add_argument("--icp-seconds", type=float, default=10.0)
    ap.add_argument("--skip-fk", action="store_true")
    ap.add_argument("--skip-icp", action="store_true")
    ap.add_argument("--vga-seconds", type=float, default=10.0)
    ap.add_argument("--skip-vga", action="store_true")
    ap.add_argument("--data-dir", type=pathlib.Path, default=None,
                    help="folder of the real scans (default: $RBOT_DATA_DIR, else the repository's data/pcl)")
    ap.add_argument("--peer", nargs="+", help=argparse.SUPPRESS)  # internal: run one no-ROS peer, print JSON
    args = ap.parse_args(argv)
    if args.peer:
        kind, *rest = args.peer
        print(json.dumps(floor_loop(float(rest[0]), float(rest[1])) if kind == "floor"
                         else icp_alone(pathlib.Path(rest[0]), float(rest[1]))))
        return 0
    rx = Receiver()
    try:
        ok = True
        if not args.skip_fk:
            print(f"fk_node latency, {args.fk_rate:.0f} Hz for {args.fk_seconds:.0f} s "
                  f"(ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']})")
            ok = bench_fk(rx, args.fk_seconds, args.fk_rate, args.fk_rounds)
        if not args.skip_icp:
            print(f"icp_node at 10 Hz for {args.icp_seconds:.0f} s")
            bench_icp(rx, args.icp_seconds, args.data_dir or data_dir())
        if not args.skip_vga:
            import nodes_vga

            print(f"icp_node on 640x480 frames at 30 Hz for {args.vga_seconds:.0f} s")
            nodes_vga.bench_vga(sys.modules[__name__], rx, args.vga_seconds, args.data_dir or data_dir())
    finally:
        rx.close()
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
