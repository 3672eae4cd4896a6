"""Localisation in a saved map through the real ``ros2 launch rbot_registration localize.launch.py`` (issue 23,
KISS-ICP's users: #213, #406, #444, #475; docs/localization.md).

The map is the simulated scene's mesh sampled into a PCD (as tests/nodes/test_icp_truth.py makes it); the depth
bag of that scene is played into the launched localizer, which starts 3° and 3 cm off the first frame. Checked
against rbot-sim's truth: ``map -> camera`` on /tf and the pose with its covariance on ``/icp_node/pose``; then
scans of another scene (a real office scan) make tracking lost, /diagnostics says so and which recovery it takes
(``initial_guess``), and the bag played again is tracked again ("recovered from initial_guess"); a pose on
``/icp_node/initialpose`` re-initialises.
"""
from __future__ import annotations

import numpy as np
import pytest
from _ros_tools import Launch, requires_ros_tools
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from node_probe import FIXTURES, diag_status, diag_values, pose_matrix, stamp_ns, tf_matrix
from sensor_msgs.msg import PointCloud2
from test_icp_truth import _office_scan, _start, model_pcd, sim  # noqa: F401 - fixtures shared with that module
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.geometry import matrix_to_pose
from rbot_registration.accuracy import angle_mm
from rbot_testing.playback import play_and_collect

pytestmark = [pytest.mark.live, pytest.mark.slow, requires_ros_tools]

NODE, SCAN = "icp_node", "/camera/depth/points"
PARAMS = FIXTURES.parents[2] / "src" / "rbot_registration" / "config" / "localize.yaml"


def _tf_poses(items) -> dict[int, np.ndarray]:
    return {stamp_ns(t): tf_matrix(t) for _, m in items for t in m.transforms
            if t.header.frame_id == "map" and t.child_frame_id == "camera_depth_optical_frame"}


def _track() -> dict:
    got = play_and_collect(FIXTURES / "depth_sim", {"/tf": TFMessage, f"/{NODE}/pose": PoseWithCovarianceStamped,
                                                    "/diagnostics": DiagnosticArray},
                           rate=0.25, timeout=120, settle=2.0)
    return got


@pytest.fixture(scope="module")
def localizer(sim, model_pcd, tmp_path_factory):  # noqa: F811 - the fixtures imported above
    start = _start(sim["first"])
    log = tmp_path_factory.mktemp("localize") / "launch.log"
    launch = Launch("rbot_registration", "localize.launch.py", f"map_path:={model_pcd}", "recovery:=initial_guess",
                    "lost_after:=2", "initial_pose:=[" + ", ".join(f"{v:.12e}" for v in start.ravel()) + "]",
                    f"scan_topic:={SCAN}", "map_frame:=map", "base_frame:=camera_depth_optical_frame",  # = the scan's
                    f"params_file:={PARAMS}", log=log)
    with launch:
        launch.wait_for_output(r"model prepared", 90)
        yield launch
        code = launch.ctrl_c()
    launch.assert_clean_exit(code)


def test_map_to_camera_on_tf_with_covariance_and_recovery(localizer, sim, probe):  # noqa: F811
    got = _track()
    tf = _tf_poses(got["/tf"])
    # Every frame is on /tf or counted as superseded (the newest scan wins when the node is busy: on a loaded
    # machine a few are); most are on /tf.
    superseded = max([int(diag_values(st).get("skipped_superseded", 0)) for st in diag_status(got["/diagnostics"],
                                                                                              NODE)] or [0])
    assert len(tf) + superseded >= len(sim["frames"]) - 1 and len(tf) >= 2 * len(sim["frames"]) // 3, (
        len(tf), superseded, got.player_output, localizer.describe())
    for s, T in tf.items():
        deg, mm = angle_mm(T @ np.linalg.inv(sim["frames"][s]))
        assert deg < 0.2 and mm < 2.0, (s, deg, mm)
    poses = got[f"/{NODE}/pose"]
    assert poses and poses[-1][1].header.frame_id == "map"
    cov = np.array(poses[-1][1].pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0), cov  # a real covariance, (x, y, z, rot x, rot y, rot z)
    np.testing.assert_allclose(pose_matrix(poses[-1][1].pose.pose), tf[stamp_ns(poses[-1][1])], atol=1e-9)

    # Another scene: tracking is lost after lost_after bad scans, and /diagnostics says which recovery follows.
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    office = _office_scan()
    scans = probe.publisher(PointCloud2, SCAN, 10)
    probe.wait_matched(scans)

    def state(name: str):
        return [st for st in diag_status(diags, NODE) if diag_values(st).get("tracking_state") == name]

    probe.publish_until(scans, office, lambda: state("lost"), 60, "tracking_state lost")
    lost = state("lost")[-1]
    assert diag_values(lost)["recovery_source"] == "initial_guess", diag_values(lost)
    assert any("tracking lost after 2 bad scans: starting each scan from initial_guess" in st.message
               for st in diag_status(diags, NODE)), [st.message for st in diag_status(diags, NODE)][-5:]

    again = _track()  # the bag again: its first frame is near initial_guess
    assert len(_tf_poses(again["/tf"])) >= len(sim["frames"]) - 2, again.player_output
    assert any("recovered from initial_guess" in st.message for _, a in again["/diagnostics"] for st in a.status
               if st.name.startswith(NODE + ":")), localizer.describe()

    # A given pose re-initialises at once.
    init = PoseWithCovarianceStamped()
    init.header.frame_id = "map"
    init.pose.pose = matrix_to_pose(sim["first"])
    given = probe.publisher(PoseWithCovarianceStamped, f"/{NODE}/initialpose", 10)
    probe.wait_matched(given)
    elsewhere = PoseWithCovarianceStamped()
    elsewhere.header.frame_id, elsewhere.pose.pose = "odom", init.pose.pose
    probe.publish_until(given, elsewhere, lambda: "its frame_id 'odom' is not the map frame 'map'"
                        in localizer.output(), 20, "the localizer refusing a pose in another frame")
    assert "~/initialpose: the next scan starts" not in localizer.output(), localizer.describe()
    probe.publish_until(given, init, lambda: "~/initialpose: the next scan starts" in localizer.output(), 20,
                        "the localizer's log line for ~/initialpose")
