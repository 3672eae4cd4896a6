"""The live fuzz harness: fk_node, paired_registration_node and icp_node run as processes, and drawn messages
(:mod:`strategies`) are sent to them over DDS; what comes back is judged per node.

Per node it counts (targets 0 / 0 / 0, RSS growth < 5 MB):

- ``crashes``: the process died or printed a Python traceback (it is restarted, and the run goes on);
- ``good_unanswered`` / ``good_wrong``: a good message got no output with its stamp, or one that differs from the
  answer built beside it (a motion we drew, pinocchio's forward kinematics for the URDF in the arm bag);
- ``bad_as_good``: an output on a result topic whose stamp is not a good (or unjudged) case's;
- ``rss_growth_mb``: private RSS (:func:`rss_mb`) after a second round of huge-array cases and a last good round,
  minus the same after the first round (which sets the high-water mark, reported beside it with the RSS after
  the drawn cases).

Run from the command line (``make fuzz``): ``python tests/fuzz/harness.py --messages 10000``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pathlib
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

_HERE = pathlib.Path(__file__).resolve().parent
for _p in (_HERE, _HERE.parent / "nodes"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from node_probe import FIXTURES, Probe, node_argv, pose_matrix, start_node, tf_matrix  # noqa: E402
from strategies import (  # noqa: E402
    Case,
    Scene,
    fiducial_clouds,
    joint_states,
    pose_arrays,
    scans,
    tf_messages,
    urdfs,
)

NODES = {
    "fk_node": "rbot_kinematics.nodes.fk_node",
    "paired_registration_node": "rbot_registration.nodes.paired_registration_node",
    "icp_node": "rbot_registration.nodes.icp_node",
}
RESULT_TOPICS = {"fk_node": "/fk_node/ee_pose", "paired_registration_node": "/paired_registration_node/transform",
                 "icp_node": "/icp_node/transform"}
#: How close a good answer must be: (metres, degrees). Paired and fk are closed forms on float64 (float32 clouds);
#: ICP converges on a float32 copy of the model.
TOLERANCE = {"fk_node": (1e-6, 1e-5), "paired_registration_node": (1e-4, 1e-2), "icp_node": (2e-3, 0.2)}
BATCH = {"fk_node": 100, "paired_registration_node": 20, "icp_node": 1}
STAMP0_NS = 1_800_000_000 * 10**9


# --------------------------------------------------------------------------------------------------- the scene
def _arm_urdf() -> str:
    from rosbags.highlevel import AnyReader

    with AnyReader([FIXTURES / "arm"]) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic == "/robot_description":
                return reader.deserialize(raw, conn.msgtype).data
    raise FileNotFoundError("no /robot_description in the arm fixture bag")


def _pinocchio_fk(urdf: str, base: str = "base_link", tip: str = "tool0"):
    """T_base_tip(names, q) by pinocchio (not our kinematics)."""
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    fb, ft = model.getFrameId(base), model.getFrameId(tip)

    def fk(names: list[str], q: np.ndarray) -> np.ndarray:
        qv = pin.neutral(model)
        for n, v in zip(names, q):
            qv[model.joints[model.getJointId(n)].idx_q] = v
        pin.framesForwardKinematics(model, data, qv)
        return (data.oMf[fb].inverse() * data.oMf[ft]).homogeneous

    joint_names = [n for n in model.names[1:]]
    return joint_names, fk


def make_scene(data_dir: pathlib.Path) -> tuple[Scene, str]:
    from rbot_msgs_py.files import read_pcd, structured_to_xyz

    urdf = _arm_urdf()
    names, fk = _pinocchio_fk(urdf)
    fiducials = np.random.default_rng(13).uniform(-0.1, 0.1, (6, 3))
    xyz, _ = structured_to_xyz(read_pcd(data_dir / "kinect_seq_0.pcd"))
    model = xyz[::32].astype(np.float32).astype(np.float64)  # exactly what a FLOAT32 ~/model carries
    return Scene(names, fk, fiducials, model), urdf


# --------------------------------------------------------------------------------------------------- the nodes
def rss_mb(pid: int) -> float:
    """The private resident memory of a process in MB: ``RssAnon`` from /proc (VmRSS would also count the pages of
    Fast DDS's shared-memory segment that large messages touch, which are not the node's to free)."""
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


class LiveNodes:
    """The three nodes as processes, fed their latched inputs (robot_description, the two models) by ``probe``."""

    def __init__(self, probe: Probe, scene: Scene, urdf: str, extra_args: dict | None = None) -> None:
        from rbot_msgs_py.node_utils import LATCHED_QOS

        self.probe, self.scene, self.urdf = probe, scene, urdf
        # The nodes run in a namespace of their own, so that another session that happens to share the DDS
        # domain cannot feed them (or us) its messages; /diagnostics and /tf stay absolute.
        self.ns = f"/fuzz{os.getpid()}"
        # point-to-plane converges in a few iterations from the drawn motions (point-to-point often needs > 50)
        self.extra = {"icp_node": ["-p", "tracking:=false", "-p", "method:=point_to_plane"], **(extra_args or {})}
        self.procs: dict = {}
        self.model_seen_at: dict[str, float] = {}  # when wait_model last saw the node take its model
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        self.latched = {
            "fk_node": (probe.publisher(String, self.topic("/robot_description"), LATCHED_QOS), self.urdf_msg()),
            "paired_registration_node": (probe.publisher(PoseArray, self.topic("/paired_registration_node/model"),
                                                         LATCHED_QOS), self.model_poses()),
            "icp_node": (probe.publisher(PointCloud2, self.topic("/icp_node/model"), LATCHED_QOS),
                         self.model_cloud()),
        }

    def topic(self, name: str) -> str:
        """The name the nodes see for an absolute ``name`` of the un-namespaced layout."""
        return name if name in ("/diagnostics", "/tf", "/tf_static") else self.ns + name

    def urdf_msg(self):
        from std_msgs.msg import String

        return String(data=self.urdf)

    def model_poses(self):
        from rbot_msgs_py.geometry import numpy_to_pose_array

        return numpy_to_pose_array(self.scene.fiducials, frame_id="model")

    def model_cloud(self):
        from rbot_msgs_py.pointcloud2 import create_cloud_xyz

        return create_cloud_xyz(self.scene.icp_model, "model")

    def relatch(self, node: str) -> None:
        pub, msg = self.latched[node]
        pub.publish(msg)

    def start(self, node: str, timeout: float = 90.0, relatch: bool = True):
        """Start ``node`` and wait for ``ready``; ``relatch=False`` leaves the latched sample as it is (a restart
        must find it by itself)."""
        if relatch:
            self.relatch(node)
        proc = start_node(node_argv(NODES[node], "-r", f"__ns:={self.ns}", *self.extra.get(node, [])),
                          timeout=timeout)
        self.procs[node] = proc
        return proc

    def start_all(self) -> None:
        for node in NODES:
            self.start(node)

    def wait_model(self, node: str, timeout: float = 90.0) -> None:
        pattern = {"fk_node": r"chain base_link -> tool0", "paired_registration_node": r"model: 6 fiducials",
                   "icp_node": r"model prepared"}[node]
        self.procs[node].wait_for_output(pattern, timeout)
        self.model_seen_at[node] = time.monotonic()

    def alive(self, node: str) -> bool:
        out = self.procs[node].output_text()
        return self.procs[node].poll() is None and "Traceback" not in out

    def kill9(self, node: str) -> None:
        self.procs[node].kill()

    def stop_all(self) -> None:
        for proc in self.procs.values():
            proc.stop(10.0)


# --------------------------------------------------------------------------------------------------- judging
@dataclass
class NodeReport:
    sent: int = 0
    good: int = 0
    bad: int = 0
    crashes: int = 0
    good_unanswered: int = 0
    good_wrong: int = 0
    bad_as_good: int = 0
    rss_drawn_mb: float = math.nan  # after the drawn cases
    rss_high_mb: float = math.nan  # after the first round of huge arrays (the high-water mark)
    rss_start_mb: float = math.nan  # the same: growth is counted from here
    rss_end_mb: float = math.nan
    examples: list = field(default_factory=list)

    @property
    def rss_growth_mb(self) -> float:
        return self.rss_end_mb - self.rss_start_mb

    def note(self, what: str) -> None:
        if len(self.examples) < 8:
            self.examples.append(what)

    def summary(self) -> dict:
        return {"sent": self.sent, "good": self.good, "bad": self.bad, "crashes": self.crashes,
                "good_unanswered": self.good_unanswered, "good_wrong": self.good_wrong,
                "bad_as_good": self.bad_as_good, "rss_drawn_mb": round(self.rss_drawn_mb, 1),
                "rss_high_water_mb": round(self.rss_high_mb, 1), "rss_start_mb": round(self.rss_start_mb, 1),
                "rss_growth_mb": round(self.rss_growth_mb, 2), "examples": self.examples}


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _error(T: np.ndarray, expect: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(expect) @ T
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(E[:3, :3]) - 1.0) / 2.0))))
    return float(np.linalg.norm(E[:3, 3])), angle


class Fuzzer:
    """Sends cases to the live nodes and judges the answers (see the module docstring)."""

    def __init__(self, nodes: LiveNodes) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, TransformStamped

        self.nodes, self.probe = nodes, nodes.probe
        self.reports = {n: NodeReport() for n in NODES}
        self._seq = 0
        self._stamp0 = STAMP0_NS + (os.getpid() % 10_000) * 10**13  # stamps of this run only
        self.outputs = {
            "fk_node": self.probe.collect(PoseStamped, nodes.topic(RESULT_TOPICS["fk_node"]), 2000),
            "paired_registration_node": self.probe.collect(
                TransformStamped, nodes.topic(RESULT_TOPICS["paired_registration_node"]), 2000),
            "icp_node": self.probe.collect(TransformStamped, nodes.topic(RESULT_TOPICS["icp_node"]), 200),
        }
        self.diags = self.probe.collect(DiagnosticArray, "/diagnostics", 5000)
        self._seen_out = {n: {} for n in NODES}  # stamp -> msg
        self._seen_diag: dict[str, dict[int, str]] = {n: {} for n in NODES}  # stamp -> the last status message
        self._cursor = {n: 0 for n in NODES}
        self._diag_cursor = 0
        self.allowed: dict[str, set[int]] = {n: set() for n in NODES}  # good and unjudged stamps
        self.pending_bad: dict[str, set[int]] = {n: set() for n in NODES}
        self.slow: list = []  # batches that took more than 5 s: (node, labels, seconds, unanswered labels)

    # ---- bookkeeping of what came back
    def _drain(self) -> None:
        with self.probe.lock:
            for n, items in self.outputs.items():
                new, self._cursor[n] = items[self._cursor[n]:], len(items)
                for _, msg in new:
                    self._seen_out[n][_stamp(msg)] = msg
            new_d, self._diag_cursor = self.diags[self._diag_cursor:], len(self.diags)
            # a bounded memory of our own: drop what the lists hold once read
            for n in self.outputs:
                if len(self.outputs[n]) > 5000:
                    del self.outputs[n][:self._cursor[n]]
                    self._cursor[n] = 0
            if len(self.diags) > 20000:
                del self.diags[:self._diag_cursor]
                self._diag_cursor = 0
        for _, arr in new_d:
            for s in arr.status:
                node = s.name.split(":", 1)[0]
                if node in self._seen_diag and s.hardware_id.startswith(self.nodes.ns + "/"):  # ours only
                    self._seen_diag[node][_stamp(arr)] = s.message

    def _answered(self, case: Case) -> bool:
        return case.stamp_ns in self._seen_out[case.node] or case.stamp_ns in self._seen_diag[case.node]

    def _stamp_case(self, case: Case) -> None:
        self._seq += 1
        case.stamp_ns = self._stamp0 + self._seq * 1_000_000
        header = getattr(case.msg, "header", None)
        if header is not None:
            header.stamp.sec, header.stamp.nanosec = divmod(case.stamp_ns, 10**9)
            if not header.frame_id:
                header.frame_id = "sensor"

    # ---- sending
    def send(self, cases: list[Case], answer_timeout: float = 10.0) -> None:
        """Send the cases in order, node by node in batches, and judge the good ones."""
        by_node: dict[str, list[Case]] = {}
        for c in cases:
            by_node.setdefault(c.node, []).append(c)
        for node, items in by_node.items():
            for i in range(0, len(items), BATCH[node]):
                self._send_batch(node, items[i:i + BATCH[node]], answer_timeout)

    def _send_batch(self, node: str, batch: list[Case], timeout: float) -> None:
        rep = self.reports[node]
        for case in batch:
            self._stamp_case(case)
            pub = self.probe.publisher(type(case.msg), self.nodes.topic(case.topic), 1000)
            if pub.get_subscription_count() == 0:
                self.probe.wait_matched(pub, 30.0)
            (self.allowed if case.kind != "bad" else self.pending_bad)[node].add(case.stamp_ns)
            pub.publish(case.msg)
            rep.sent += 1
            rep.good += case.kind == "good"
            rep.bad += case.kind == "bad"
            if node == "fk_node":
                time.sleep(0.0005)  # ~2 kHz: a burst, within the node's queue
        waited = [c for c in batch if c.kind != "any"]
        t0 = time.monotonic()
        deadline = t0 + timeout
        while time.monotonic() < deadline:
            self._drain()
            if all(self._answered(c) for c in waited) or not self.nodes.alive(node):
                break
            time.sleep(0.01)
        if time.monotonic() - t0 > 5.0:
            self.slow.append((node, [c.label for c in batch], round(time.monotonic() - t0, 1),
                              [c.label for c in waited if not self._answered(c)]))
        self._check_alive(node)
        for c in batch:
            if c.kind == "good":
                self._judge_good(rep, c)

    def prime(self, case: Case, timeout: float = 60.0) -> None:
        """Send one good case until it is answered (not counted): a best-effort subscription may miss the first
        samples while discovery settles, which is not the node's fault."""
        self._stamp_case(case)
        self.allowed[case.node].add(case.stamp_ns)
        pub = self.probe.publisher(type(case.msg), self.nodes.topic(case.topic), 1000)
        self.probe.wait_matched(pub, 30.0)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            pub.publish(case.msg)
            for _ in range(25):
                self._drain()
                if case.stamp_ns in self._seen_out[case.node]:
                    return
                time.sleep(0.02)
        raise AssertionError(f"{case.node} never answered a good {case.label} within {timeout} s")

    def _judge_good(self, rep: NodeReport, c: Case) -> None:
        msg = self._seen_out[c.node].get(c.stamp_ns)
        if msg is None:
            rep.good_unanswered += 1
            rep.note(f"good {c.label} unanswered (stamp {c.stamp_ns}): {self._seen_diag[c.node].get(c.stamp_ns)}")
            return
        T = pose_matrix(msg.pose) if c.node == "fk_node" else tf_matrix(msg)
        dt, dr = _error(T, c.expect)
        tol_t, tol_r = TOLERANCE[c.node]
        if not (dt <= tol_t and dr <= tol_r):
            rep.good_wrong += 1
            rep.note(f"good {c.label} wrong by {dt:.3g} m, {dr:.3g} deg")

    def _check_alive(self, node: str) -> None:
        if self.nodes.alive(node):
            return
        rep = self.reports[node]
        rep.crashes += 1
        rep.note(f"crash: {self.nodes.procs[node].describe(1500)}")
        self.nodes.procs[node].stop(5.0)
        self.nodes.start(node)
        self.nodes.wait_model(node)

    def finish(self, settle: float = 1.0) -> None:
        """Wait for stragglers, then count outputs whose stamp was not a good or unjudged case's."""
        time.sleep(settle)
        self._drain()
        for node in NODES:
            rep = self.reports[node]
            for s in self._seen_out[node]:
                if s not in self.allowed[node]:
                    rep.bad_as_good += 1
                    rep.note(f"bad case (stamp {s}) published as good")

    def measure_rss(self, which: str) -> None:
        for node, rep in self.reports.items():
            setattr(rep, f"rss_{which}_mb", rss_mb(self.nodes.procs[node].pid))

    def rss_line(self) -> str:
        return ", ".join(f"{n} {rss_mb(p.pid):.1f} MB" for n, p in self.nodes.procs.items())


# --------------------------------------------------------------------------------------------------- drawing
def draw_cases(strategy, n: int, seed: int) -> list:
    """``n`` examples of ``strategy`` (generation only: no shrinking, no database, reproducible by ``seed``)."""
    out: list = []

    @hypothesis_seed(seed)
    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(st.data())
    def collect(data) -> None:
        out.append(data.draw(strategy))

    collect()
    return out[:n]


def huge_cases(scene: Scene, round_: int = 0) -> list[Case]:
    """The huge-array cases: 10^5 unknown joint names (new ones each round), 5*10^4 poses, 3*10^5-point clouds,
    a 2^32-1 width claim, and (in :func:`run`) a 5 MB nested-XML robot_description."""
    from geometry_msgs.msg import Pose, PoseArray
    from sensor_msgs.msg import JointState
    from strategies import _xyz_cloud, raw_cloud

    cases = []
    for k in range(3 * round_, 3 * round_ + 3):
        js = JointState(name=[f"u{k}_{i}" for i in range(100_000)], position=[0.0] * 100_000)
        cases.append(Case("fk_node", "/joint_states", js, "any", "100k_unknown_names"))
    pa = PoseArray(poses=[Pose() for _ in range(50_000)])
    cases.append(Case("paired_registration_node", "/paired_registration_node/measured", pa, "bad", "50k_poses"))
    rng = np.random.default_rng(5)
    ids = np.arange(300_000, dtype=np.float64)
    cases.append(Case("paired_registration_node", "/paired_registration_node/measured_cloud",
                      _xyz_cloud(rng.uniform(-1, 1, (300_000, 3)), ("id", ids)), "bad", "300k_fiducials"))
    lo, hi = scene.icp_model.min(0), scene.icp_model.max(0)
    sparse = np.full((300_000, 3), np.nan)  # a full-resolution depth frame that saw almost nothing
    sparse[::300] = rng.uniform(lo, hi, (1000, 3))
    cases.append(Case("icp_node", "/icp_node/scan", _xyz_cloud(sparse), "bad", "300k_mostly_nan_noise"))
    cases.append(Case("icp_node", "/icp_node/scan", _xyz_cloud(rng.uniform(-1, 1, (300_000, 3)) * 1e20), "bad",
                      "300k_huge_coordinates"))
    cases.append(Case("icp_node", "/icp_node/scan", raw_cloud([("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)],
                                                              bytes(12), 2**32 - 1), "bad", "width_2^32-1"))
    return cases


def good_only(cases: list[Case]) -> list[Case]:
    return [c for c in cases if c.kind == "good"]


@dataclass
class FuzzPlan:
    per_node: int  # drawn cases per node (PointCloud2/PoseArray split for paired)
    urdfs: int
    tfs: int
    seed: int = 0


def run(nodes: LiveNodes, plan: FuzzPlan, log=print) -> dict[str, NodeReport]:
    """The whole fuzz: warm-up, drawn cases, hostile URDFs (topic and parameter), TF traffic, huge arrays,
    a last good round; returns the per-node reports."""
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from rbot_msgs_py.node_utils import LATCHED_QOS

    scene, fz = nodes.scene, Fuzzer(nodes)
    draws = {
        "fk_node": draw_cases(joint_states(scene), plan.per_node, plan.seed),
        "paired_registration_node": draw_cases(pose_arrays(scene), plan.per_node // 2, plan.seed + 1)
        + draw_cases(fiducial_clouds(scene), plan.per_node - plan.per_node // 2, plan.seed + 2),
        "icp_node": draw_cases(scans(scene), plan.per_node, plan.seed + 3),
    }
    log(f"drew {sum(len(v) for v in draws.values())} cases")
    for v in draws.values():
        for topic in sorted({c.topic for c in v}):  # every topic: a new subscription match may miss samples
            fz.prime(next(c for c in good_only(v) if c.topic == topic))
    warm = {n: good_only(v)[1:11] for n, v in draws.items()}
    fz.send([c for v in warm.values() for c in v], answer_timeout=30.0)
    for node, cases in draws.items():
        t0 = time.monotonic()
        fz.send(cases)
        log(f"{node}: {fz.reports[node].sent} sent ({time.monotonic() - t0:.0f} s)")
    fz.measure_rss("drawn")  # every code path has run once
    log(f"RSS after the drawn cases: {fz.rss_line()}")
    t0 = time.monotonic()
    _urdf_round(nodes, fz, draw_cases(urdfs(), plan.urdfs, plan.seed + 4))
    log(f"hostile URDFs: {plan.urdfs} ({time.monotonic() - t0:.0f} s); RSS {fz.rss_line()}")
    t0 = time.monotonic()
    tf_pub = {t: nodes.probe.publisher(TFMessage, t, 100) for t in ("/tf", "/tf_static")}
    for i, m in enumerate(draw_cases(tf_messages(), plan.tfs, plan.seed + 5)):
        tf_pub["/tf_static" if i % 3 == 0 else "/tf"].publish(m)
        time.sleep(0.001)
    big_tf = _many_frames(10_000)
    tf_pub["/tf"].publish(big_tf)
    log(f"TF messages: {plan.tfs} + one of 10,000 frames ({time.monotonic() - t0:.0f} s); RSS {fz.rss_line()}")
    t0 = time.monotonic()
    # Two rounds of huge arrays: the first sets each process's high-water mark (reported), the second must not
    # add to it (the target: a bounded process, with no per-name or per-message cache that keeps growing).
    for round_ in range(2):
        fz.send(huge_cases(scene, round_), answer_timeout=60.0)
        nodes.probe.publisher(String, nodes.topic("/robot_description"), LATCHED_QOS).publish(
            String(data=_deep_xml(5_000_000)))
        time.sleep(2.0)
        nodes.relatch("fk_node")
        time.sleep(1.0)
        log(f"huge arrays, round {round_ + 1} ({time.monotonic() - t0:.0f} s); RSS {fz.rss_line()}")
        if round_ == 0:
            fz.measure_rss("high")
            fz.measure_rss("start")
    for slow in fz.slow:
        log(f"  slow batch: {slow}")
    final = {n: good_only(draw_cases(s, 60, plan.seed + 9 + i))[:20]
             for i, (n, s) in enumerate([("fk_node", joint_states(scene)),
                                         ("paired_registration_node", pose_arrays(scene)),
                                         ("icp_node", scans(scene))])}
    fz.send([c for v in final.values() for c in v], answer_timeout=30.0)
    for node in NODES:
        fz._check_alive(node)
    fz.finish()
    fz.measure_rss("end")
    return fz.reports


def _urdf_round(nodes: LiveNodes, fz: Fuzzer, docs: list[str]) -> None:
    """Hostile robot_description on the latched topic and as the parameter; then the real one again, and fk_node
    must still answer (judged by the next good JointStates)."""
    from std_msgs.msg import String

    from rbot_msgs_py.node_utils import LATCHED_QOS

    pub = nodes.probe.publisher(String, nodes.topic("/robot_description"), LATCHED_QOS)
    for i, doc in enumerate(docs):
        pub.publish(String(data=doc))
        if i % 10 == 0:
            with contextlib.suppress(AssertionError):
                nodes.probe.set_parameters(nodes.ns + "/fk_node", {"robot_description": doc}, timeout=5.0)
        time.sleep(0.005)
        fz.reports["fk_node"].sent += 1
        fz.reports["fk_node"].bad += 1
    time.sleep(0.5)
    fz._check_alive("fk_node")
    nodes.relatch("fk_node")
    time.sleep(0.5)


def _many_frames(n: int):
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    out = []
    for i in range(n):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = f"p{i}", f"c{i}"
        t.transform.rotation.w = 1.0
        out.append(t)
    return TFMessage(transforms=out)


def _deep_xml(size: int) -> str:
    d = size // 7
    return '<robot name="r">' + "<a>" * d + "</a>" * d + "</robot>"


@contextlib.contextmanager
def live_nodes(data_dir: pathlib.Path, probe: Probe | None = None) -> Iterator[LiveNodes]:
    own = probe is None
    probe = probe or Probe("rbot_fuzz_probe")
    scene, urdf = make_scene(data_dir)
    nodes = LiveNodes(probe, scene, urdf)
    try:
        nodes.start_all()
        for n in NODES:
            nodes.wait_model(n)
        yield nodes
    finally:
        nodes.stop_all()
        if own:
            probe.close()


def print_reports(reports: dict[str, NodeReport], out=sys.stdout) -> None:
    total = sum(r.sent for r in reports.values())
    print(f"fuzz: {total} messages across {len(reports)} live nodes (judged per node below), plus the TFMessages "
          "on /tf and /tf_static (judged by the nodes' survival and memory)", file=out)
    print(f"{'node':26} {'sent':>6} {'good':>6} {'bad':>6} {'crashes':>8} {'unanswered':>10} {'wrong':>6} "
          f"{'bad_as_good':>11} {'RSS MB drawn/high':>17} {'growth MB':>9}", file=out)
    for n, r in reports.items():
        print(f"{n:26} {r.sent:6d} {r.good:6d} {r.bad:6d} {r.crashes:8d} {r.good_unanswered:10d} {r.good_wrong:6d} "
              f"{r.bad_as_good:11d} {r.rss_drawn_mb:8.1f}/{r.rss_high_mb:8.1f} {r.rss_growth_mb:9.2f}", file=out)
        for e in r.examples:
            print(f"    {e[:300]}", file=out)
    print("(RSS: private resident MB after the drawn cases / after the first round of huge arrays; growth: after a "
          "second round and a last good round, from the first)", file=out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=10_000, help="drawn messages in total across the nodes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=pathlib.Path, help="also write the reports here")
    ap.add_argument("--urdfs", type=int, default=200, help="hostile robot_description strings")
    ap.add_argument("--tfs", type=int, default=200, help="TFMessages")
    args = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rbot_bag
    from rbot_msgs_py.data import data_dir as find_data_dir

    # The huge-array cases are MBs: with Fast DDS's default 512 KiB shared-memory segment their fragments are
    # lost on the nodes' best-effort subscriptions (see the profile's comment). Every process here uses it.
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(rbot_bag.LARGE_DATA_PROFILE))

    data_dir = find_data_dir()
    per_node = max(10, -(-(args.messages - args.urdfs) // 3))  # drawn + URDFs >= --messages; TF comes on top
    plan = FuzzPlan(per_node=per_node, urdfs=args.urdfs, tfs=args.tfs, seed=args.seed)
    import rclpy  # noqa: F401  (fail early without ROS)

    with live_nodes(data_dir) as nodes:
        reports = run(nodes, plan, log=lambda s: print(s, flush=True))
    print_reports(reports)
    if args.json:
        args.json.write_text(json.dumps({n: r.summary() for n, r in reports.items()}, indent=1))
    ok = all(r.crashes == r.good_unanswered == r.good_wrong == r.bad_as_good == 0 and r.rss_growth_mb < 5.0
             for r in reports.values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
