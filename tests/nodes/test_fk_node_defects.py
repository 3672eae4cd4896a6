"""Regression tests for fk_node's defects found by issue 13 (each failed before its fix):

2. a URDF with no joints killed the node, from the topic (and, latched, again at every restart) or the
   parameter (a traceback instead of one ``error:`` line);
4. the set of unknown joint names warned about once grew without bound, each warning unthrottled; a huge nested
   robot_description took seconds and hundreds of MB before it was refused;
6. a JointState with names but no positions re-published the last pose under its new stamp.
"""
from __future__ import annotations

import re
import sys
import tracemalloc

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from node_probe import diag_status, node_argv, node_running, stamp_ns
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from rbot_kinematics.model import data_path
from rbot_kinematics.nodes.fk_outputs import DescriptionRefused, check_description
from rbot_msgs_py.node_utils import LATCHED_QOS, TF_QOS
from rbot_testing.processes import NodeProcess

NODE = "fk_node"
JOINTLESS = '<robot name="lonely"><link name="only_link"/></robot>'
UR5E = data_path("ur5e.urdf").read_text()
NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
         "wrist_3_joint"]


def nested(n_bytes: int) -> str:
    """A well-formed document of ``n_bytes`` that nests one element inside the next."""
    depth = n_bytes // 7
    return "<robot>" + "<a>" * depth + "</a>" * depth + "</robot>"


def _state(stamp: int, q: float = 0.1, names: list[str] | None = None) -> JointState:
    m = JointState(name=NAMES + (names or []), position=[q] * 6 + [0.0] * len(names or []))
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
    return m


def _rss_kb(pid: int, field: str = "VmRSS") -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(re.search(rf"^{field}:\s+(\d+) kB", fh.read(), re.M).group(1))


def _errors(diags, text: str) -> list:
    return [s for s in diag_status(diags, NODE) if s.level == DiagnosticStatus.ERROR and text in s.message]


# ---------------------------------------------------------------------------------------------- defect 4, core
def test_oversized_description_is_refused_before_parsing():
    with pytest.raises(DescriptionRefused, match="more than max_description_bytes"):
        check_description(nested(5_000_000), max_bytes=4 << 20)


def test_deep_description_is_refused_with_bounded_memory():
    doc = nested(3_000_000)  # within the size limit
    tracemalloc.start()
    try:
        with pytest.raises(DescriptionRefused, match="deeper than"):
            check_description(doc, max_bytes=4 << 20)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20, peak  # its element tree would take hundreds of MB


def test_entity_declarations_are_refused_before_expansion():
    bomb = ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;">]>'
            '<robot name="r">&b;</robot>')
    with pytest.raises(DescriptionRefused, match="entities"):
        check_description(bomb, max_bytes=4 << 20)


def test_a_real_urdf_passes_the_guard():
    check_description(UR5E, max_bytes=4 << 20)


# ---------------------------------------------------------------------------------------------- live
@pytest.mark.live
def test_jointless_urdf_parameter_is_one_error_line(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text(f"fk_node:\n  ros__parameters:\n    robot_description: '{JOINTLESS}'\n")
    proc = NodeProcess(node_argv("rbot_kinematics.nodes.fk_node", "--params-file", str(params))).start()
    try:
        code = proc.wait(30.0)
    finally:
        proc.stop(5.0)
    err = proc.stderr_text()
    assert code == 1, proc.describe()
    assert "Traceback" not in err and re.search(r"^error: .*no joints", err, re.M), err


@pytest.mark.live
def test_jointless_urdf_on_the_topic_is_rejected_also_after_a_restart(probe):
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    desc = probe.publisher(String, "/robot_description", LATCHED_QOS)
    desc.publish(String(data=JOINTLESS))  # latched: every (re)started node receives it first
    for attempt in range(2):
        before = len(_errors(diags, "no joints"))
        with node_running(node_argv("rbot_kinematics.nodes.fk_node")) as proc:
            probe.wait_for(lambda b=before: len(_errors(diags, "no joints")) > b, 20,
                           f"the ERROR for the jointless URDF (start {attempt + 1})")
            assert proc.poll() is None, proc.describe()
            if attempt == 1:  # and a good description afterwards is taken
                desc.publish(String(data=UR5E))
                proc.wait_for_output(r"chain base_link -> tool0", 20)
        assert proc.poll() is not None


@pytest.fixture(scope="module")
def fk(probe):
    probe.publisher(String, "/robot_description", LATCHED_QOS).publish(String(data=UR5E))
    with node_running(node_argv("rbot_kinematics.nodes.fk_node")) as proc:
        proc.wait_for_output(r"chain base_link -> tool0", 30)
        yield proc


@pytest.mark.live
def test_names_without_positions_are_rejected_not_republished(fk, probe):
    pub = probe.publisher(JointState, "/joint_states", 10)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    probe.wait_matched(pub)
    t0 = 8_000_000_000_000
    probe.publish_until(pub, _state(t0), lambda: any(stamp_ns(m) == t0 for _, m in poses), 15, "the first pose")
    empty = JointState(name=NAMES, velocity=[0.5] * 6)
    empty.header.stamp.sec = t0 // 10**9 + 1
    pub.publish(empty)
    probe.wait_for(lambda: [s for s in diag_status(diags, NODE, t0 + 10**9) if s.level == DiagnosticStatus.ERROR
                            and "no positions" in s.message], 10, "the ERROR for names without positions")
    probe.publish_until(pub, _state(t0 + 2 * 10**9), lambda: any(stamp_ns(m) == t0 + 2 * 10**9 for _, m in poses),
                        10, "the next pose")
    assert not any(stamp_ns(m) == t0 + 10**9 for _, m in poses)
    assert not any(m.transforms and stamp_ns(m.transforms[0]) == t0 + 10**9 for _, m in tf)


@pytest.mark.live
def test_unknown_names_cost_bounded_memory_and_log(fk, probe):
    pub = probe.publisher(JointState, "/joint_states", 10)
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    probe.wait_matched(pub)
    t0 = 9_000_000_000_000

    def send(k: int) -> None:
        s = t0 + k * 10**9
        extra = [f"stranger_{k}_{i}" for i in range(100_000)]
        probe.publish_until(pub, _state(s, names=extra), lambda: any(stamp_ns(m) == s for _, m in poses), 30,
                            f"the pose of message {k} with 100,000 unknown names")

    send(0)
    rss, log = _rss_kb(fk.pid), len(fk.output_text())
    for k in range(1, 6):
        send(k)
    grown_mb = (_rss_kb(fk.pid) - rss) / 1024
    logged = fk.output_text()[log:]
    assert grown_mb < 15, f"RSS grew {grown_mb:.1f} MB over 5 messages of 100,000 new names"
    assert len(logged) < 20_000, f"{len(logged)} characters of log for 5 messages"
    assert fk.poll() is None, fk.describe()


@pytest.mark.live
def test_huge_nested_description_is_refused_fast_with_bounded_memory(probe):
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    desc = probe.publisher(String, "/robot_description", LATCHED_QOS)
    desc.publish(String(data=UR5E))
    with node_running(node_argv("rbot_kinematics.nodes.fk_node")) as proc:
        proc.wait_for_output(r"chain base_link -> tool0", 30)
        peak = _rss_kb(proc.pid, "VmHWM")
        for size, why in ((5_000_000, "max_description_bytes"), (3_000_000, "deeper than")):
            desc.publish(String(data=nested(size)))
            probe.wait_for(lambda w=why: _errors(diags, w), 30, f"the ERROR for a {size}-byte nested description")
        grown_mb = (_rss_kb(proc.pid, "VmHWM") - peak) / 1024
        assert grown_mb < 60, f"peak RSS grew {grown_mb:.0f} MB for 5 MB and 3 MB nested descriptions"
        desc.publish(String(data=UR5E.replace("ur5e", "ur5e_again")))
        proc.wait_for_output(r"tree 'ur5e_again'", 20)
        assert proc.poll() is None, proc.describe()
    assert sys.getsizeof(UR5E) < 4 << 20
