"""Soak: JointStates at 1 kHz into fk_node and scans at 10 Hz into icp_node for ``--minutes`` (default 10).

Prints, at 1 minute and at the end: messages sent, drops (a JointState with no ~/ee_pose of its stamp, a scan
with no icp diagnostic of its stamp), latency p50/p99 (probe publish -> answer received, ms) and each node's RSS.
The floor the latencies are judged against is printed beside them: the lateness of the sending loop's own
1 kHz schedule (a no-ROS wake-up, same process, same run). Targets: 0 drops, RSS growth < 5 MB.

    python tools/soak.py --minutes 10        (make soak)
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys
import threading
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "tests" / "fuzz"), str(REPO / "tests" / "nodes")]

from harness import LiveNodes, make_scene, rss_mb  # noqa: E402
from node_probe import Probe  # noqa: E402


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


class Soak:
    def __init__(self, nodes: LiveNodes) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped

        self.nodes, self.probe = nodes, nodes.probe
        self.lock = threading.Lock()
        self.sent = {"fk_node": {}, "icp_node": {}}  # stamp -> publish monotonic ns
        self.answered = {"fk_node": {}, "icp_node": {}}  # stamp -> receive monotonic ns
        self.late_ns: list[int] = []  # the schedule floor: how late each 1 kHz wake-up was
        self.fk_published = 0  # fk_node's own count (its 1 Hz status): tells its drops from the probe's misses
        node = self.probe.node
        node.create_subscription(PoseStamped, self.nodes.topic("/fk_node/ee_pose"),
                                 lambda m: self._got("fk_node", m), 2000)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 2000)

    def _got(self, name: str, msg) -> None:
        s = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        with self.lock:
            self.answered[name].setdefault(s, time.monotonic_ns())

    def _on_diag(self, arr) -> None:
        if any(st.name.startswith("icp_node:") for st in arr.status):
            self._got("icp_node", arr)
        for st in arr.status:
            if st.name.startswith("fk_node:"):
                for kv in st.values:
                    if kv.key == "published":
                        self.fk_published = max(self.fk_published, int(kv.value))

    def run(self, seconds: float, report_at: float) -> list[dict]:
        from sensor_msgs.msg import JointState

        from rbot_msgs_py.pointcloud2 import create_cloud_xyz

        js_pub = self.probe.publisher(JointState, self.nodes.topic("/joint_states"), 1000)
        scan_pub = self.probe.publisher(type(create_cloud_xyz(np.zeros((1, 3)))), self.nodes.topic("/icp_node/scan"),
                                        10)
        for pub in (js_pub, scan_pub):
            self.probe.wait_matched(pub, 30.0)
        names, model = self.nodes.scene.joint_names, self.nodes.scene.icp_model
        rng = np.random.default_rng(0)
        scan_pts = model[rng.choice(model.shape[0], 3000, replace=False)] + [0.01, -0.005, 0.0]
        stamp0 = 1_950_000_000 * 10**9
        t0 = time.monotonic_ns()
        period = 1_000_000  # 1 kHz
        reports, next_report, k = [], report_at, 0
        msg = JointState(name=list(names), position=[0.0] * len(names))
        while True:
            due = t0 + k * period
            now = time.monotonic_ns()
            if now < due:
                time.sleep((due - now) / 1e9)
                now = time.monotonic_ns()
            self.late_ns.append(now - due)
            if (now - t0) / 1e9 >= seconds:
                break
            stamp = stamp0 + k * period
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            msg.position = [0.3 * math.sin(1e-3 * k + j) for j in range(len(names))]
            with self.lock:
                self.sent["fk_node"][stamp] = time.monotonic_ns()
            js_pub.publish(msg)
            if k % 100 == 0:  # 10 Hz
                cloud = create_cloud_xyz(scan_pts, "camera", stamp)
                with self.lock:
                    self.sent["icp_node"][stamp] = time.monotonic_ns()
                scan_pub.publish(cloud)
            k += 1
            if (now - t0) / 1e9 >= next_report:
                reports.append(self.figures(f"{next_report / 60:.0f} min", settle=False))
                print(_fmt(reports[-1]), flush=True)
                next_report = math.inf
        time.sleep(3.0)  # the last answers
        reports.append(self.figures("end", settle=True))
        print(_fmt(reports[-1]), flush=True)
        return reports

    def figures(self, when: str, settle: bool) -> dict:
        cutoff = time.monotonic_ns() - (0 if settle else 2_000_000_000)  # answers may still be on their way
        out = {"when": when}
        with self.lock:
            for name in ("fk_node", "icp_node"):
                sent = {s: t for s, t in self.sent[name].items() if t < cutoff}
                got = self.answered[name]
                lat = [(got[s] - t) / 1e6 for s, t in sent.items() if s in got]
                out[name] = {"sent": len(sent), "drops": len(sent) - len(lat), "p50_ms": _pct(lat, 50),
                             "p99_ms": _pct(lat, 99), "rss_mb": rss_mb(self.nodes.procs[name].pid)}
            late = np.asarray(self.late_ns) / 1e6
        out["floor"] = {"p50_ms": _pct(list(late), 50), "p99_ms": _pct(list(late), 99)}
        out["fk_node"]["own_published"] = self.fk_published
        return out


def _fmt(r: dict) -> str:
    lines = [f"soak at {r['when']}: schedule floor (lateness of the 1 kHz loop) p50 {r['floor']['p50_ms']:.3f} ms, "
             f"p99 {r['floor']['p99_ms']:.3f} ms"]
    for name in ("fk_node", "icp_node"):
        v = r[name]
        lines.append(f"  {name:9} sent {v['sent']:7d}  drops {v['drops']:5d}  p50 {v['p50_ms']:7.2f} ms  "
                     f"p99 {v['p99_ms']:7.2f} ms  RSS {v['rss_mb']:6.1f} MB")
    lines.append(f"  fk_node's own published count (its last 1 Hz status): {r['fk_node']['own_published']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from rbot_msgs_py.data import data_dir as find_data_dir

    data_dir = find_data_dir()
    probe = Probe("rbot_soak_probe")
    scene, urdf = make_scene(data_dir)
    nodes = LiveNodes(probe, scene, urdf, {"icp_node": ["-p", "max_correspondence_distance:=0.05"]})
    try:
        for n in ("fk_node", "icp_node"):
            nodes.start(n)
            nodes.wait_model(n)
        seconds = args.minutes * 60.0
        reports = Soak(nodes).run(seconds, report_at=min(60.0, seconds / 2))
    finally:
        nodes.stop_all()
        probe.close()
    first, last = reports[0], reports[-1]
    growth = {n: last[n]["rss_mb"] - first[n]["rss_mb"] for n in ("fk_node", "icp_node")}
    drops = sum(last[n]["drops"] for n in ("fk_node", "icp_node"))
    print(f"soak: {args.minutes:g} min, drops {drops}, RSS growth from the first report to the end: "
          + ", ".join(f"{n} {g:+.2f} MB" for n, g in growth.items()))
    return 0 if drops == 0 and all(g < 5.0 for g in growth.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
