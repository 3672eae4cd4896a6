"""``rbot-handeye --validate more.csv cell.yaml`` (issue 23; easy_handeye #53, #117): a calibration checked on new
stations of the same cell holds, and its prediction errors are of the size its covariance predicts; after the
sensor was knocked (0.3° and 1 mm on X, the truth of the simulation moved), it does not.

The stations come from rbot_calibration.simulate with a known truth: a set of 40, solved from its first 20 and
checked on the other 20.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rbot_calibration import calibrate, io
from rbot_calibration.simulate import sample_set
from rbot_calibration.validate import validate
from rbot_geometry import rotations, se3

SETUPS = ("eye_to_hand", "eye_in_hand")
KNOCK = np.array([np.radians(0.3), 0.0, 0.0, 0.0, 1e-3, 0.0])  # on X, in its own frame


def _write_csv(path, A, B) -> None:
    rows = [",".join(io.CSV_COLUMNS)]
    for a, b in zip(A, B):
        vals = [*a[:3, 3], *rotations.quaternion_from_matrix(a[:3, :3]), *b[:3, 3],
                *rotations.quaternion_from_matrix(b[:3, :3])]
        rows.append(",".join(f"{v:.12f}" for v in vals))
    path.write_text("\n".join(rows) + "\n")


def _knocked(setup: str, readings: np.ndarray) -> np.ndarray:
    """The readings after X moved by exp(KNOCK): T_tracker_marker·exp(δ), or exp(-δ)·T_camera_target."""
    E = se3.exp(KNOCK)
    return readings @ E if setup == "eye_to_hand" else se3.inverse(E) @ readings


def _solved(setup: str, seed: int, tmp_path):
    s = sample_set(setup, "wide", seed, n=40)
    res = calibrate(s.A[:20], s.readings[:20], setup=setup, leave_one_out=False)
    path = tmp_path / f"cell_{setup}_{seed}.yaml"
    io.save_result(path, res)
    return s, io.load_result(path)


@pytest.mark.parametrize("setup", SETUPS)
def test_new_stations_of_the_same_cell_hold_and_a_knock_is_caught(setup, tmp_path):
    held, ratio, knocked = 0, [], 0
    for seed in range(40, 60):
        s, cal = _solved(setup, seed, tmp_path)
        v = validate(cal, s.A[20:], s.readings[20:])
        held += v.holds
        ratio.append(np.median(v.sigmas**2) / 5.35)  # chi-square(6)'s median: errors the size predicted
        knocked += not validate(cal, s.A[20:], _knocked(setup, s.readings[20:])).holds
    assert held >= 18, f"{held} of 20 good cells held"
    assert 0.5 < np.median(ratio) < 2.0, np.median(ratio)
    assert knocked == 20, f"{knocked} of 20 knocked cells were caught"


def test_cli_validate_reports_each_station_and_its_verdict(tmp_path):
    s, _ = _solved("eye_in_hand", 7, tmp_path)
    cell = tmp_path / "cell_eye_in_hand_7.yaml"
    _write_csv(tmp_path / "more.csv", s.A[20:], s.readings[20:])
    _write_csv(tmp_path / "knocked.csv", s.A[20:], _knocked("eye_in_hand", s.readings[20:]))
    run = [sys.executable, "-m", "rbot_calibration.cli", "--validate"]
    ok = subprocess.run(run + [tmp_path / "more.csv", cell], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert len(ok.stdout.splitlines()) == 22 and "the calibration holds" in ok.stdout, ok.stdout
    bad = subprocess.run(run + [tmp_path / "knocked.csv", cell, "--json"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 3, bad.stdout + bad.stderr
    doc = json.loads(bad.stdout)
    assert not doc["holds"] and len(doc["rot_deg"]) == 20 and len(doc["expected_trans_mm"]) == 20
    missing = subprocess.run(run + [tmp_path / "nope.csv", cell], capture_output=True, text=True, timeout=60)
    assert missing.returncode == 1 and missing.stderr.startswith("error: ") and "nope.csv" in missing.stderr


@pytest.mark.live
def test_validate_service_on_handeye_node(tmp_path):
    """handeye_node with ``calibration_path``: stations sent as robot and sensor poses, ~/take_sample each, then
    ~/validate holds; after ~/reset, the knocked cell's stations do not."""
    import time

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from std_srvs.srv import Trigger

    from rbot_msgs_py.geometry import matrix_to_pose_stamped
    from rbot_testing.processes import running

    s, _ = _solved("eye_to_hand", 9, tmp_path)
    argv = [sys.executable, "-m", "rbot_calibration.nodes.handeye_node", "--ros-args", "-p", "auto_sample:=false",
            "-p", f"calibration_path:={tmp_path / 'cell_eye_to_hand_9.yaml'}", "-p", "min_samples:=100"]
    with running(argv, ready="handeye_node ready"):
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            node = rclpy.create_node("validate_probe", context=ctx)
            robot = node.create_publisher(PoseStamped, "/handeye_node/robot_pose", 10)
            sensor = node.create_publisher(PoseStamped, "/handeye_node/sensor_pose", 10)
            ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            clients = {n: node.create_client(Trigger, f"/handeye_node/{n}") for n in ("take_sample", "validate",
                                                                                      "reset")}

            def call(name: str):
                future = clients[name].call_async(Trigger.Request())
                ex.spin_until_future_complete(future, timeout_sec=10.0)
                assert future.done(), f"~/{name} did not answer"
                return future.result()

            assert all(c.wait_for_service(timeout_sec=20.0) for c in clients.values())
            end = time.monotonic() + 20
            while robot.get_subscription_count() < 1 or sensor.get_subscription_count() < 1:
                assert time.monotonic() < end, "handeye_node did not subscribe"
                ex.spin_once(timeout_sec=0.05)
            assert not call("validate").success  # no station yet

            def stations(readings, t0):
                for k, (a, b) in enumerate(zip(s.A[20:], readings)):
                    stamp = (t0 + k) * 10**9
                    for _ in range(5):  # asymmetric discovery may drop the very first messages
                        robot.publish(matrix_to_pose_stamped(a, "base_link", stamp))
                        time.sleep(0.05)
                        sensor.publish(matrix_to_pose_stamped(b, "tracker", stamp))
                        time.sleep(0.15)
                        if call("take_sample").success:
                            break
                    else:
                        raise AssertionError(f"station {k} was not taken")

            stations(s.readings[20:], 100)
            good = call("validate")
            assert good.success and "20 new stations: the calibration holds" in good.message, good.message
            assert call("reset").success
            stations(_knocked("eye_to_hand", s.readings[20:]), 200)
            bad = call("validate")
            assert not bad.success and "does not hold" in bad.message, (good.message, bad.message)
        finally:
            rclpy.try_shutdown(context=ctx)
