"""icp_node against real truth: the simulated depth bag's frames (ray-cast table scene, Kinect noise model) sent to
it over DDS one at a time, each once the node has answered the one before, each frame's estimate compared with
rbot-sim's ``T_scene_camera``.

The model is the scene mesh the simulator wrote beside the truth (``depth_sim.truth.ply``), sampled as the truth
file says (one point per (2.5 mm)² of surface, exact face normals) into a PCD that icp_node loads. The node starts
from the first frame's truth moved by 3° and 3 cm and then tracks (each frame starts from the last good result),
once as it comes (``noise_model`` none), once weighted by the Kinect v1 noise model (``kinect_v1``, maximum
likelihood) and once with Huber's kernel on top (an M-estimate). The bound on each frame's error is the covariance
the node itself reports on /diagnostics (the core's cluster-robust sandwich, rbot_registration.quality), not a
hand-picked constant: the error ``ξ = log(T_est T_true⁻¹)`` must lie inside 3σ per component, and the covariance
must be honest (the error's Mahalanobis distance inside the 99 % χ² ellipsoid for about 99 % of the frames; this
module has 20 frames, the larger sample is in tests/registration/test_accuracy_sim.py). Then a frame from another
scene (a real Kinect scan of an office, from the depth bag) is sent to the same node: with the data-derived
correspondence distance it must be flagged on /diagnostics and not published as good.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from node_probe import FIXTURES, Probe, diag_status, diag_values, node_argv, node_running, stamp_ns, tf_matrix, truth
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from rbot_msgs_py.files import write_pcd
from rbot_registration.accuracy import angle_mm, chi2_bound, mahalanobis2, pose_error, within_sigma
from rbot_sim.scene import sample_model

pytestmark = [pytest.mark.live, pytest.mark.slow]

NODE = "icp_node"
TF, SCAN = f"/{NODE}/transform", "/camera/depth/points"
#: The start's error: a rotation of 3° about a skew axis and a 3 cm translation.
START_ROTVEC = np.radians(3.0) * np.array([1.0, -2.0, 2.0]) / 3.0
START_SHIFT = np.array([0.02, -0.02, 0.01])


@pytest.fixture(scope="module")
def sim():
    t = truth("depth_sim")["camera"]
    frames = {f["stamp_ns"]: np.array(f["T_scene_camera"]) for f in t["frames"]}
    return {"frames": frames, "first": np.array(t["frames"][0]["T_scene_camera"]),
            "mesh": FIXTURES / t["mesh_file"], "sampling": t["model_sampling"]}


def _start(T_true: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(START_ROTVEC).as_matrix() @ T_true[:3, :3]
    T[:3, 3] = T_true[:3, 3] + START_SHIFT
    return T


@pytest.fixture(scope="module")
def model_pcd(sim, tmp_path_factory):
    mesh = trimesh.load(sim["mesh"])
    points, normals = sample_model(mesh, sim["sampling"]["spacing_m"], sim["sampling"]["seed"])
    arr = np.empty(points.shape[0], dtype=[(n, "<f4") for n in ("x", "y", "z", "normal_x", "normal_y", "normal_z")])
    for i, n in enumerate(("x", "y", "z")):
        arr[n], arr[f"normal_{n}"] = points[:, i], normals[:, i]
    path = tmp_path_factory.mktemp("depth_sim") / "scene_model.pcd"
    write_pcd(path, arr)
    return path


@pytest.fixture(scope="module", params=["none", "kinect_v1", "kinect_v1 huber"])
def icp_proc(sim, model_pcd, request):
    start = _start(sim["first"])
    noise_model, _, kernel = request.param.partition(" ")
    argv = node_argv("rbot_registration.nodes.icp_node", "-r", f"~/scan:={SCAN}",
                     "-p", f"model_path:={model_pcd}", "-p", "method:=point_to_plane",
                     "-p", f"noise_model:={noise_model}", "-p", f"kernel:={kernel or 'none'}",
                     "-p", "initial_guess:=[" + ", ".join(f"{v:.12e}" for v in start.ravel()) + "]")
    with node_running(argv) as proc:
        proc.wait_for_output(r"model prepared", 60)
        yield proc


def _covariance(status: DiagnosticStatus) -> np.ndarray:
    return np.array([float(v) for v in diag_values(status)["covariance"].strip("[]").split(",")]).reshape(6, 6)


def _bag_scans(name: str) -> list:
    """The scans of bag ``name``, deserialized, in the order recorded."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    with AnyReader([FIXTURES / name]) as reader:
        return [deserialize_message(bytes(raw), PointCloud2) for _, _, raw in reader.messages()]


def _answered(tfs, diags, stamp: int) -> bool:
    """The node's answer to the scan at ``stamp``: its /diagnostics status, and its transform unless it is not OK."""
    statuses = diag_status(list(diags), NODE, stamp)
    return bool(statuses) and (statuses[-1].level != DiagnosticStatus.OK or any(stamp_ns(m) == stamp for _, m in tfs))


@pytest.fixture(scope="module")
def replay(icp_proc, sim):
    """The depth bag's frames sent to the node over DDS one at a time, each once the node has answered the one
    before: every frame is registered (none superseded), as a replay at a tenth of real time did, in the time the
    node takes rather than the bag's. A frame lost on the way is sent again after 15 s (at most twice)."""
    from sensor_msgs.msg import PointCloud2

    probe = Probe("icp_truth_replay")
    try:
        tfs = probe.collect(TransformStamped, TF)
        diags = probe.collect(DiagnosticArray, "/diagnostics")
        pub = probe.publisher(PointCloud2, SCAN)
        probe.wait_matched(pub, 60.0)
        for msg in _bag_scans("depth_sim"):
            s = stamp_ns(msg)
            for attempt in range(3):
                pub.publish(msg)
                try:
                    probe.wait_for(lambda s=s: _answered(tfs, diags, s), 15.0, f"icp_node's answer to the scan at {s}")
                    break
                except AssertionError:
                    if attempt == 2:
                        raise
        with probe.lock:
            got = {TF: list(tfs), "/diagnostics": list(diags)}
    finally:
        probe.close()
    tfs = {stamp_ns(m): tf_matrix(m) for _, m in got[TF]}
    rows = []
    for s, T_true in sorted(sim["frames"].items()):
        status = [st for st in diag_status(got["/diagnostics"], NODE, s) if "covariance" in diag_values(st)]
        if s in tfs and status:
            rows.append((s, tfs[s], T_true, _covariance(status[-1]), diag_values(status[-1])))
    return got, rows


def test_every_frame_is_tracked_from_a_start_off_by_3_degrees_and_3_cm(replay, sim) -> None:
    got, rows = replay
    start_deg, start_mm = angle_mm(_start(sim["first"]) @ np.linalg.inv(sim["first"]))
    assert start_deg > 2.9 and start_mm > 29
    # Every frame was sent once the node had answered the one before: none may be missing.
    missing = [(s, [st.message for st in diag_status(got["/diagnostics"], NODE, s)]) for s in sim["frames"]
               if s not in {r[0] for r in rows}]
    assert len(rows) == len(sim["frames"]), (len(rows), len(sim["frames"]), missing)
    for s, T, T_true, _, values in rows:
        deg, mm = angle_mm(T @ np.linalg.inv(T_true))
        assert deg < 0.2 and mm < 2.0, (s, deg, mm)  # sanity: far inside the start's error
        assert float(values["fitness"]) > 0.95, values


def test_each_frame_error_is_inside_3_sigma_of_the_reported_covariance(replay) -> None:
    _, rows = replay
    inside = [within_sigma(pose_error(T, T_true), cov, 3.0).all() for _, T, T_true, cov, _ in rows]
    # For an honest Gaussian covariance all six components are inside 3σ with probability 0.9973⁶ ≈ 0.984:
    # of ~20 frames at most one may fall outside.
    assert sum(inside) >= len(rows) - 1, [(s, pose_error(T, Tt) / np.sqrt(np.diag(c))) for (s, T, Tt, c, _), ok
                                          in zip(rows, inside) if not ok]


def test_the_covariance_is_honest(replay) -> None:
    _, rows = replay
    d2 = np.array([mahalanobis2(pose_error(T, T_true), cov) for _, T, T_true, cov, _ in rows])
    assert np.mean(d2 <= chi2_bound(0.99)) >= 0.9, d2
    # Not inflated either: the median of χ²(6) is 5.35; an over-cautious covariance would give tiny distances.
    assert 1.5 < np.median(d2) < 15.0, d2


def _office_scan():
    """One real Kinect scan (another scene: an office) from the depth bag, as recorded."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    with AnyReader([FIXTURES / "depth"]) as reader:
        for _, _, raw in reader.messages():
            return deserialize_message(bytes(raw), PointCloud2)
    raise AssertionError("depth bag is empty")


def test_a_frame_of_another_scene_is_flagged_and_not_published(replay) -> None:
    from sensor_msgs.msg import PointCloud2

    msg = _office_scan()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12345, 678
    stamp = 12345 * 10**9 + 678
    probe = Probe("icp_truth_probe")
    try:
        tfs = probe.collect(TransformStamped, TF)
        diags = probe.collect(DiagnosticArray, "/diagnostics")
        pub = probe.publisher(PointCloud2, SCAN)
        probe.wait_matched(pub)
        statuses = []
        for _ in range(3):  # once at a time: a resend while the node works would still be running at shutdown
            pub.publish(msg)
            try:
                statuses = probe.wait_for(lambda: diag_status(list(diags), NODE, stamp), 20.0, "the office scan")
                break
            except AssertionError:
                continue
        assert statuses, "icp_node never answered the office scan"
        assert all(st.level != DiagnosticStatus.OK for st in statuses), [(st.level, st.message) for st in statuses]
        assert not [m for _, m in tfs if stamp_ns(m) == stamp]
    finally:
        probe.close()
