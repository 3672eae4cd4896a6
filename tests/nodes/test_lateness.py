"""Each node says on /diagnostics when it is late (issue 22 §1), over real DDS: fk_node, paired_registration_node and
icp_node, each in its own process, started with ``late_after_ms`` absurdly small (1e-3 ms: every output is late).

For each node: its ``"<node>: timing"`` status is WARN and counts every output of the window as late; a runtime
``late_after_ms`` of 1e4 ms (through rclpy's parameter client, as ``ros2 param set``) makes it OK with none late;
a bound <= 0 is refused; inputs stamped 2 s in the past show as an input age of at least 2000 ms, counted against
the bound. No assertion here depends on how fast the machine is: the bounds are a nanosecond and ten seconds, and
an age of 2 s is built into the stamps. The window's arithmetic is tested against numpy in
tests/msgs/test_lateness_window.py.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from node_probe import diag_values, node_argv, node_running
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2

from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_msgs_py.pointcloud2 import create_cloud_xyz

pytestmark = pytest.mark.live

TINY, LARGE = 1e-3, 1e4  # ms
UR5E_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint"]
FIDUCIALS = np.random.default_rng(7).uniform(-0.05, 0.05, (7, 3)) + [0.0, 0.0, 1.0]


def _corner(n: int = 1500) -> np.ndarray:
    """A floor, two walls and a box on the floor (metres): a scene that pins all six degrees of freedom."""
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0.0, 1.0, (2, n))
    floor, wall_x, wall_y = np.c_[u, v, 0 * u], np.c_[0 * u, u, v], np.c_[u, 0 * u, v]
    box = np.c_[0.4 + 0.2 * u[: n // 3], 0.5 + 0.2 * v[: n // 3], np.full(n // 3, 0.2)]
    return np.vstack([floor, wall_x, wall_y, box])


SCENE = _corner()
SCAN = SCENE @ Rotation.from_rotvec([0.005, -0.004, 0.003]).as_matrix().T + [0.004, -0.003, 0.002]

# node -> (ROS args, the topic of its input, the input's type, a message made for a stamp (ns))
NODES = {
    "fk_node": (("-p", "model_path:=ur5e"), "/joint_states", JointState,
                lambda s: _stamped(JointState(name=UR5E_JOINTS, position=[0.1] * 6), s)),
    "paired_registration_node": (("-r", "~/model:=/late/model", "-r", "~/measured:=/late/measured"), "/late/measured",
                                 PoseArray, lambda s: numpy_to_pose_array(FIDUCIALS + 0.01, frame_id="tracker",
                                                                          stamp_ns=s)),
    "icp_node": (("-r", "~/model:=/late/cloud", "-r", "~/scan:=/late/scan"), "/late/scan", PointCloud2,
                 lambda s: create_cloud_xyz(SCAN, "cam", s)),
}
READY = {"fk_node": r"\bready\b", "paired_registration_node": r"model: 7 fiducials", "icp_node": r"model prepared"}


def _stamped(msg, stamp_ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    return msg


def _timing(diags, node: str, start: int) -> list:
    """The node's timing statuses received after ``diags[start]``."""
    return [s for _, a in diags[start:] for s in a.status if s.name == f"{node}: timing"]


def _feed_until(probe, pub, make, predicate, what: str, age_ns: int = 0, timeout: float = 60.0):
    """Publish an input every 50 ms, stamped now - age_ns, until ``predicate()`` returns something."""
    return probe.publish_until(pub, lambda: make(time.time_ns() - age_ns), predicate, timeout, what, period=0.05)


@pytest.fixture(scope="module", params=list(NODES))
def running(request, probe):
    name = request.param
    args, topic, cls, make = NODES[name]
    argv = node_argv(f"rbot_registration.nodes.{name}" if name != "fk_node" else "rbot_kinematics.nodes.fk_node",
                     *args, "-p", f"late_after_ms:={TINY}")
    with node_running(argv) as proc:
        if name == "paired_registration_node":
            probe.publisher(PoseArray, "/late/model", LATCHED_QOS).publish(numpy_to_pose_array(FIDUCIALS, frame_id="m"))
        if name == "icp_node":
            probe.publisher(PointCloud2, "/late/cloud", LATCHED_QOS).publish(create_cloud_xyz(SCENE, "model"))
        proc.wait_for_output(READY[name], 90)
        pub = probe.publisher(cls, topic, 10)
        probe.wait_matched(pub)
        yield name, proc, pub, make


def _with(diags, node: str, start: int, test) -> list:
    return [s for s in _timing(diags, node, start) if test(s.level, diag_values(s))]


def test_a_tiny_bound_makes_every_output_late_and_a_large_one_ok(running, probe) -> None:
    name, proc, pub, make = running
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    start = len(diags)
    late = _feed_until(probe, pub, make, lambda: _with(diags, name, start, lambda lv, v: lv == DiagnosticStatus.WARN
                                                       and int(v["outputs"]) > 0), f"{name}'s WARN timing status")
    v = diag_values(late[-1])
    k, n = int(v["late_outputs"]), int(v["outputs"])
    assert k == n > 0 and float(v["late_after_ms"]) == TINY, v  # every output takes longer than a nanosecond
    assert late[-1].message.startswith(f"late: {k} of {n} outputs over {TINY:g} ms in the last window"), \
        late[-1].message
    assert float(v["processing_max_ms"]) >= float(v["processing_p99_ms"]) >= float(v["processing_p50_ms"]) > 0, v

    assert probe.set_parameters(name, {"late_after_ms": LARGE})[0].successful
    start = len(diags)
    ok = _feed_until(probe, pub, make, lambda: _with(diags, name, start, lambda lv, v: float(v["late_after_ms"])
                                                     == LARGE and int(v["outputs"]) > 0), f"{name}'s status at 1e4 ms")
    v = diag_values(ok[-1])
    assert ok[-1].level == DiagnosticStatus.OK and int(v["late_outputs"]) == 0, (ok[-1].message, v)
    assert ok[-1].message.startswith(f"on time: {v['outputs']} outputs within {LARGE:g} ms"), ok[-1].message
    for bad in (0.0, -1.0):
        (result,) = probe.set_parameters(name, {"late_after_ms": bad})
        assert not result.successful and "late_after_ms" in result.reason, (bad, result)
    assert proc.poll() is None, proc.describe()


def test_inputs_stamped_two_seconds_ago_show_as_input_age(running, probe) -> None:
    name, proc, pub, make = running
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    assert probe.set_parameters(name, {"late_after_ms": 1000.0})[0].successful
    time.sleep(1.5)  # no input for longer than the window: the statuses from here on see only the stale ones
    start = len(diags)
    aged = _feed_until(probe, pub, make, lambda: _with(diags, name, start, lambda lv, v: float(v["late_after_ms"])
                                                       == 1000.0 and int(v["inputs_aged"]) > 0),
                       f"{name}'s status with input ages", age_ns=2 * 10**9)
    v = diag_values(aged[-1])
    assert float(v["input_age_max_ms"]) >= float(v["input_age_p50_ms"]) >= 2000.0, v  # the stamps are 2 s old
    assert int(v["late_inputs"]) == int(v["inputs_aged"]) > 0, v
    assert "inputs arrived more than 1000 ms after their stamp" in aged[-1].message, aged[-1].message
    assert proc.poll() is None, proc.describe()
