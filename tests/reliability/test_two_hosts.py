"""Several hosts (issue 13 §5): two network namespaces joined by a veth pair stand for two machines.

"Host" sim runs rbot-sim and rbot-bag record; "host" nodes runs fk_node, paired_registration_node and icp_node.
DDS goes over UDPv4 only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: no shared memory, which would cross the
namespaces), with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and the peer as ``ROS_STATIC_PEERS``. The addresses
are a private /30 that exists only inside the two namespaces; nothing leaves them.

The recorded outputs are checked against rbot-sim's ground truth as the single-host replay tests do. In the
middle of the run the link is cut for 3 s (``ip link set ... down``) and brought back: every node must answer
again within 5 s of the heal, none may crash, and a late joiner on the nodes' host must get the latched
robot_description and fiducial model across the healed link. The namespaces are deleted whatever happens.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from harness import _pinocchio_fk
from scipy.spatial.transform import Rotation

from rbot_testing.playback import bag_cli
from rbot_testing.processes import NodeProcess

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.full,
              pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                 reason="needs root and iproute2 (creates network namespaces)")]

SIM_S = 26.0  # simulated seconds
CUT_AT_S, CUT_FOR_S, RESUME_WITHIN_S = 9.0, 3.0, 5.0
NET = ("10.213.57.1", "10.213.57.2")  # a /30 of our own, inside the two namespaces only
OUTPUTS = {"/fk_node/ee_pose": "fk_node", "/paired_registration_node/transform": "paired_registration_node",
           "/icp_node/transform": "icp_node"}


def _ip(*args: str, check: bool = True) -> None:
    subprocess.run(["ip", *args], check=check, timeout=10, capture_output=True)


@contextlib.contextmanager
def _two_hosts():
    tag = f"{os.getpid() % 100000}"
    ns = (f"rbot_sim_{tag}", f"rbot_nodes_{tag}")
    veth = (f"rbs{tag}", f"rbn{tag}")
    try:
        for n in ns:
            _ip("netns", "add", n)
        _ip("link", "add", veth[0], "type", "veth", "peer", "name", veth[1])
        for n, v, addr in zip(ns, veth, NET):
            _ip("link", "set", v, "netns", n)
            _ip("-n", n, "addr", "add", f"{addr}/30", "dev", v)
            _ip("-n", n, "link", "set", v, "up")
            _ip("-n", n, "link", "set", "lo", "up")
            _ip("-n", n, "route", "add", "224.0.0.0/4", "dev", v)  # DDS discovery multicast over the veth
        yield ns, veth
    finally:
        for n in ns:
            _ip("netns", "del", n, check=False)


def _env(peer: str, domain: int) -> dict[str, str]:
    return {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            "ROS_STATIC_PEERS": peer, "ROS_DOMAIN_ID": str(domain), "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}


def _in(ns: str, argv: list[str], env: dict[str, str], name: str) -> NodeProcess:
    return NodeProcess(["ip", "netns", "exec", ns, *argv], env=env, name=name)


def _node(module: str, *ros_args: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


def _read_bag(bag) -> dict[str, list[tuple[int, object]]]:
    """(log time ns, message) per topic, read with rosbags (not our bag code)."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _stamp(m) -> int:
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def _T(tr, q) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [tr.x, tr.y, tr.z]
    return T


def _err(T: np.ndarray, expect: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(expect) @ T
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))


def test_two_hosts_over_udp_with_a_3_s_partition(tmp_path, data_dir) -> None:
    domain = 60 + os.getpid() % 10
    bag, truth_path = tmp_path / "bag", tmp_path / "truth.json"
    procs: list[NodeProcess] = []
    with _two_hosts() as (ns, veth):
        env_sim, env_nodes = _env(NET[1], domain), _env(NET[0], domain)
        try:
            nodes = {
                "fk_node": _in(ns[1], _node("rbot_kinematics.nodes.fk_node"), env_nodes, "fk_node"),
                "paired_registration_node": _in(ns[1], _node(
                    "rbot_registration.nodes.paired_registration_node", "-r", "~/measured:=/tracker/fiducials",
                    "-r", "~/model:=/tracker/model_fiducials", "-p", "max_fre:=0.01"), env_nodes, "paired"),
                "icp_node": _in(ns[1], _node(
                    "rbot_registration.nodes.icp_node", "-r", "~/scan:=/camera/depth/points",
                    "-p", f"model_path:={data_dir / 'kinect_seq_0.pcd'}", "-p", "method:=point_to_plane",
                    "-p", "max_correspondence_distance:=0.05"), env_nodes, "icp_node"),
            }
            for p in nodes.values():
                procs.append(p.start())
            for p in nodes.values():
                p.wait_for_output(r"\bready\b", 90.0)
            nodes["icp_node"].wait_for_output(r"model prepared", 90.0)
            recorder = _in(ns[0], bag_cli("record", "-o", bag, "--topics", *OUTPUTS, "/tracker/fiducials"),
                           env_sim, "recorder").start()
            procs.append(recorder)
            time.sleep(1.0)  # its subscriptions exist before rbot-sim looks for subscribers
            sim = _in(ns[0], _node("rbot_sim.sim_node", "-p", f"duration:={SIM_S}", "-p",
                                   f"truth_path:={truth_path}", "-p", "wait_for_subscribers:=1", "-p",
                                   f"scan_dir:={data_dir}"), env_sim, "rbot-sim").start()
            procs.append(sim)
            started = _wait_started(sim, nodes, 60.0)
            time.sleep(max(0.0, CUT_AT_S - (time.monotonic() - started)))
            _ip("-n", ns[0], "link", "set", veth[0], "down")
            cut_wall = time.time_ns()
            time.sleep(CUT_FOR_S)
            _ip("-n", ns[0], "link", "set", veth[0], "up")
            heal_wall = time.time_ns()
            late = _in(ns[1], [sys.executable, "-m", "rbot_bag.cli", "record", "-o", str(tmp_path / "late"),
                               "--topics", "/robot_description", "/tracker/model_fiducials", "--stop-after", "8"],
                       env_nodes, "late joiner").start()
            procs.append(late)
            sim.wait(SIM_S + 60.0)
            late.wait(30.0)
            time.sleep(2.0)
            recorder.stop(20.0)
            for name, p in nodes.items():
                assert p.poll() is None and "Traceback" not in p.output_text(), p.describe()
        finally:
            for p in reversed(procs):
                p.stop(10.0)
    got = _read_bag(bag)
    truth = json.loads(truth_path.read_text())
    _check_resumed(got, cut_wall, heal_wall)
    _check_truth(got, truth, data_dir)
    latched = _read_bag(tmp_path / "late")
    assert latched.get("/robot_description") and latched.get("/tracker/model_fiducials"), list(latched)


def _wait_started(sim: NodeProcess, nodes: dict, timeout: float) -> float:
    """Bounded wait until the simulation clock runs (its subscribers are there)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sim.poll() is not None:
            raise AssertionError(sim.describe())
        if any(p.poll() is not None for p in nodes.values()):
            raise AssertionError([p.describe() for p in nodes.values() if p.poll() is not None])
        if "t = 0" in sim.output_text() or "started" in sim.output_text().lower():
            return time.monotonic()
        time.sleep(0.1)
    raise AssertionError(f"rbot-sim did not start within {timeout} s:\n{sim.describe()}")


def _check_resumed(got: dict, cut_ns: int, heal_ns: int) -> None:
    for topic, node in OUTPUTS.items():
        times = np.array(sorted(t for t, _ in got.get(topic, [])))
        assert times.size and (times < cut_ns).any(), f"{node} answered nothing before the cut"
        # an answer to an input made after the heal (not a reliable resend of one from before the cut)
        after = np.array(sorted(t for t, m in got.get(topic, []) if _stamp(m) > heal_ns))
        assert after.size, f"{node} never answered after the link came back"
        resumed = (after[0] - heal_ns) / 1e9
        print(f"{node}: first answer {resumed:.2f} s after the link came back")
        assert resumed <= RESUME_WITHIN_S, (node, resumed)


def _check_truth(got: dict, truth: dict, data_dir) -> None:
    arm = truth["arm"]
    names, fk = _pinocchio_fk(_arm_description(truth, got))
    by_stamp = {m["stamp_ns"]: m for m in arm["messages"]}
    checked = 0
    for _, m in got["/fk_node/ee_pose"]:
        t = by_stamp.get(_stamp(m))
        if t is None or t["missing"] is not None:
            continue  # a message lacking a joint is merged with the previous one: not a pure truth sample
        q = dict(zip(arm["names"], t["position"]))
        dt, dr = _err(_T(m.pose.position, m.pose.orientation), fk(list(q), np.array(list(q.values()))))
        assert dt < 1e-6 and dr < 1e-5, (dt, dr)
        checked += 1
    assert checked > 100
    # paired: within the noise bounds of the single-host tracker test (error at the model's centroid, rotation)
    tracker = truth["tracker"]
    frames = {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in tracker["frames"]}
    model, sigma = np.array(tracker["model_fiducials"]), tracker["noise_sigma_per_axis_m"]
    c = model.mean(axis=0)
    A = sum(np.dot(v, v) * np.eye(3) - np.outer(v, v) for v in model - c)
    t_err, r_err = [], []
    for _, m in got["/paired_registration_node/transform"]:
        if _stamp(m) in frames:
            E = _T(m.transform.translation, m.transform.rotation) @ frames[_stamp(m)]
            t_err.append(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))
            r_err.append(Rotation.from_matrix(E[:3, :3]).magnitude())
    t_bound = 3 * sigma / np.sqrt(model.shape[0])
    r_bound = 3 * sigma * np.sqrt(np.trace(np.linalg.inv(A)) / 3)
    assert len(t_err) > 100
    assert np.sqrt(np.mean(np.square(t_err))) <= t_bound and np.sqrt(np.mean(np.square(r_err))) <= r_bound
    assert max(t_err) <= 2.5 * t_bound and max(r_err) <= 2.5 * r_bound, (max(t_err), max(r_err))
    cam = {f["stamp_ns"]: f for f in truth["camera"]["frames"]}
    exact = [(m, cam[_stamp(m)]) for _, m in got["/icp_node/transform"]
             if _stamp(m) in cam and cam[_stamp(m)]["scan"] == "kinect_seq_0.pcd"]
    assert exact
    for m, f in exact:
        dt, dr = _err(_T(m.transform.translation, m.transform.rotation) @ np.array(f["T_camera_scan"]), np.eye(4))
        assert dt <= 1e-3 and dr <= 0.1, (dt, dr)


def _arm_description(truth: dict, got: dict) -> str:
    from rbot_sim import sim_node

    path = truth.get("arm", {}).get("robot_description_path") or sim_node._default_urdf()
    with open(path) as fh:
        return fh.read()
