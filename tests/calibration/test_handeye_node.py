"""handeye_node over real DDS: the calibration bag replayed through fk_node into handeye_node recovers the
simulator's truth within the node's own 3-sigma bounds, and sets aside the stations the simulator spoiled.

The bag (tests/fixtures/bags/calibration, recorded from rbot-sim-calibration by rbot-bag record) holds the UR5e's
joint states and the tracker's marker fiducials; fk_node turns the joints into ``T_base_tool0``, handeye_node
pairs them with the tracker's readings when the arm is still.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np
import pytest
import yaml

from rbot_geometry import se3
from rbot_testing.playback import bag_cli
from rbot_testing.processes import NodeProcess, running
from rbot_testing.services import call_trigger

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
pytestmark = pytest.mark.live


def _node(module: str, *ros_args: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


def _call(service: str) -> str:
    resp = call_trigger(service)
    if resp is None or not resp.success:
        raise AssertionError(f"{service} failed: {resp}")
    return resp.message


@pytest.mark.parametrize("weighting", ["estimated", "reported"])
def test_replayed_calibration_recovers_the_truth(tmp_path, weighting):
    """``reported``: with the tracker's fiducial noise (the simulator's, per axis) each reading carries its
    covariance and the refinement weights by it (issue 23)."""
    truth = json.loads((FIXTURES / "calibration.truth.json").read_text())
    result = tmp_path / "calibration.yaml"
    sigma = truth["fle_m"] if weighting == "reported" else 0.0
    he = _node("rbot_calibration.nodes.handeye_node", "-p", "sensor_source:=fiducials", "-p", "publish_tf_static:=true",
               "-p", f"fiducial_sigma:={sigma}",
               "-p", f"result_path:={result}", "-r", "~/robot_pose:=/fk_node/ee_pose",
               "-r", "~/sensor_fiducials:=/tracker/marker_fiducials", "-r", "~/sensor_model:=/tracker/marker_model")
    fk = _node("rbot_kinematics.nodes.fk_node", "-p", "model_path:=ur5e")
    with running(fk, ready=r"\bready\b", ready_timeout=60), running(he, ready="handeye_node ready",
                                                                     ready_timeout=60) as he_proc:
        time.sleep(2.0)  # discovery between fk_node and handeye_node, which the player cannot wait for
        play = NodeProcess(bag_cli("play", FIXTURES / "calibration", "--rate", "1", "--wait-for-subscribers", "1",
                                   "--wait-timeout", "30", "--topics", "/joint_states", "/tracker/marker_fiducials",
                                   "/tracker/marker_model")).start()
        assert play.wait(timeout=90) == 0, play.describe()
        time.sleep(1.0)
        message = _call("/handeye_node/compute")
        _call("/handeye_node/save")
        static = _static_transforms()
        log = he_proc.output_text()
    doc = yaml.safe_load(result.read_text())
    assert doc["weighting"] == weighting, doc["weighting"]
    # Which station each sample was taken at, from the simulator's record of every dwell.
    station = [next(k for k, (t0, t1) in enumerate(truth["dwells"]) if t0 <= s <= t1) for s in doc["sample_stamps_ns"]]
    assert station == list(range(len(truth["stations"]))), (station, message, log[-3000:])
    # no good station set aside (the bad ones are 3-4 σ of the noise: test_handeye_cli says why they may stay)
    assert {station[b["index"]] for b in doc["bad_samples"]} <= set(truth["bad_stations"]), doc["bad_samples"]
    if weighting == "reported":  # 8-10 σ of their readings' own noise (test_reading_covariance)
        assert sorted(station[b["index"]] for b in doc["bad_samples"]) == truth["bad_stations"], doc["bad_samples"]
    X = np.array(doc["T_flange_marker"]["matrix"])
    Y = np.array(doc["T_base_tracker"]["matrix"])
    e = np.concatenate([se3.log(se3.inverse(X) @ np.array(truth["T_flange_marker"])),
                        se3.log(se3.inverse(Y) @ np.array(truth["T_base_tracker"]))])
    std = np.sqrt(np.diag(np.array(doc["covariance"])))
    assert np.all(np.abs(e) <= 3.0 * std), (e / std).round(2)
    assert doc["T_base_tracker"]["parent"] == "base_link" and doc["T_base_tracker"]["child"] == "tracker"
    # the estimate on /tf_static is the saved one (the last auto-sampled estimate equals the full solve's)
    np.testing.assert_allclose(static[("base_link", "tracker")], Y, atol=1e-9)
    np.testing.assert_allclose(static[("tool0", "marker")], X, atol=1e-9)


def _static_transforms(timeout: float = 20.0) -> dict:
    """``{(parent, child): (4, 4)}`` heard on /tf_static (transient local: a late joiner gets the latched sample)."""
    import rclpy
    from tf2_msgs.msg import TFMessage

    from rbot_msgs_py.geometry import transform_to_matrix
    from rbot_msgs_py.node_utils import TF_STATIC_QOS

    got: dict = {}
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("tf_static_probe", context=ctx)
        node.create_subscription(TFMessage, "/tf_static", lambda msg: got.update(
            {(t.header.frame_id, t.child_frame_id): transform_to_matrix(t.transform) for t in msg.transforms}),
            TF_STATIC_QOS)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        end = time.monotonic() + timeout
        while time.monotonic() < end and len(got) < 2:
            executor.spin_once(timeout_sec=0.1)
        return got
    finally:
        rclpy.try_shutdown(context=ctx)


def test_saved_calibration_is_published_on_tf_static(tmp_path):
    from rbot_calibration import calibrate, io

    from .test_handeye import _samples

    res = calibrate(*_samples(20, n=12))
    path = tmp_path / "cell.yaml"
    io.save_result(path, res, {"flange": "tool0", "base": "base_link", "sensor": "polaris", "target": "tool_marker"})
    argv = _node("rbot_calibration.nodes.calibration_publisher", "-p", f"calibration_file:={path}",
                 "-p", "frame_prefix:=cell1/")
    with running(argv, ready="calibration_publisher ready"):
        got = _static_transforms()
    assert set(got) == {("cell1/tool0", "cell1/tool_marker"), ("cell1/base_link", "cell1/polaris")}
    np.testing.assert_allclose(got[("cell1/tool0", "cell1/tool_marker")], res.X, atol=1e-9)
    np.testing.assert_allclose(got[("cell1/base_link", "cell1/polaris")], res.Y, atol=1e-9)


def test_a_missing_calibration_file_is_one_error_line(tmp_path):
    proc = NodeProcess(_node("rbot_calibration.nodes.calibration_publisher", "-p",
                             f"calibration_file:={tmp_path / 'nope.yaml'}")).start()
    assert proc.wait(timeout=30) == 1
    err = proc.stderr_text()
    assert err.startswith("error: calibration_file") and "Traceback" not in err


@pytest.mark.parametrize("robot_source", ["pose", "tf"])
def test_samples_on_the_service_and_topic_triggers_give_the_exact_answer(robot_source):
    """auto_sample off: a noise-free robot pose (PoseStamped, or base_link -> tool0 on /tf) and sensor pose per
    station, then ~/take_sample or ~/trigger; the estimate on ~/estimate equals the truth they were made from."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Empty
    from std_srvs.srv import Trigger
    from tf2_msgs.msg import TFMessage

    from rbot_msgs_py.geometry import matrix_to_pose_stamped, matrix_to_transform_stamped, transform_to_matrix
    from rbot_msgs_py.node_utils import LATCHED_QOS, TF_QOS

    from .test_handeye import X_TRUE, Y_TRUE, _poses

    A = _poses(np.random.default_rng(22), 8)
    B = se3.inverse(Y_TRUE) @ A @ X_TRUE
    argv = _node("rbot_calibration.nodes.handeye_node", "-p", "auto_sample:=false", "-p", "min_samples:=4",
                 "-p", f"robot_source:={robot_source}")
    with running(argv, ready="handeye_node ready"):
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            node = rclpy.create_node("trigger_probe", context=ctx)
            robot = node.create_publisher(PoseStamped, "/handeye_node/robot_pose", 10) if robot_source == "pose" \
                else node.create_publisher(TFMessage, "/tf", TF_QOS)
            sensor = node.create_publisher(PoseStamped, "/handeye_node/sensor_pose", 10)
            trigger = node.create_publisher(Empty, "/handeye_node/trigger", 10)
            take = node.create_client(Trigger, "/handeye_node/take_sample")
            estimates, samples = [], [0]
            node.create_subscription(TFMessage, "/handeye_node/estimate", estimates.append, LATCHED_QOS)
            node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: _count_samples(m, samples), 10)
            ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            assert take.wait_for_service(timeout_sec=20.0)
            end = time.monotonic() + 20
            while robot.get_subscription_count() < 1 or sensor.get_subscription_count() < 1 or \
                    trigger.get_subscription_count() < 1:
                assert time.monotonic() < end, "handeye_node did not subscribe"
                ex.spin_once(timeout_sec=0.05)
            def station(a, b, stamp):
                robot.publish(matrix_to_pose_stamped(a, "base_link", stamp) if robot_source == "pose" else
                              TFMessage(transforms=[matrix_to_transform_stamped(a, "base_link", "tool0", stamp)]))
                time.sleep(0.1)
                sensor.publish(matrix_to_pose_stamped(b, "tracker", stamp))
                time.sleep(0.3)

            for k, (a, b) in enumerate(zip(A, B)):
                station(a, b, (k + 1) * 10**9)
                if k % 2:
                    # A trigger that overtakes the station's readings (no order across topics) pairs nothing;
                    # the readings stay fresh, so the trigger is sent again until the node's /diagnostics count
                    # the sample (a second sample of the same station is exact too).
                    for _ in range(4):
                        trigger.publish(Empty())
                        until = time.monotonic() + 2.0
                        while samples[0] < k + 1 and time.monotonic() < until:
                            ex.spin_once(timeout_sec=0.05)
                        if samples[0] >= k + 1:
                            break
                    continue
                # Discovery is asymmetric: we may see the node's readers before they see our writers, and a
                # volatile reader drops what came first. So the first station is sent again until it lands.
                for _ in range(5 if k == 0 else 1):
                    future = take.call_async(Trigger.Request())
                    ex.spin_until_future_complete(future, timeout_sec=10.0)
                    if future.result().success:
                        break
                    station(a, b, (k + 1) * 10**9)
                assert future.result().success, future.result().message
            end = time.monotonic() + 20
            while len(estimates) < 5 and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.1)
        finally:
            rclpy.try_shutdown(context=ctx)
    assert len(estimates) >= 5  # one per sample from the 4th on
    got = {(t.header.frame_id, t.child_frame_id): transform_to_matrix(t.transform) for t in estimates[-1].transforms}
    np.testing.assert_allclose(got[("tool0", "marker")], X_TRUE, atol=1e-6)
    np.testing.assert_allclose(got[("base_link", "tracker")], Y_TRUE, atol=1e-6)


def _count_samples(msg, samples: list) -> None:
    """The largest ``samples`` value handeye_node's /diagnostics have reported, into ``samples[0]``."""
    for status in msg.status:
        if status.name.startswith("handeye_node"):
            for kv in status.values:
                if kv.key == "samples" and kv.value.isdigit():
                    samples[0] = max(samples[0], int(kv.value))
