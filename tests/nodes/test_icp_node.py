"""icp_node over real DDS: the depth bag (real Kinect scans moved by a known trajectory) replayed into it and
compared with rbot-sim's ground truth; newest-scan-only processing; every bad-input kind; parameters on set.

The model is the real scan kinect_seq_0.pcd (full resolution). Frames built from that scan have an exact truth,
``T_model_scan = inv(T_camera_scan)``, and must come within 1 mm and 0.1°. Frames built from kinect_seq_1/2 also
contain the hand-held Kinect's own (unknown) motion between captures; for them the check is that
``T_model_scan @ T_camera_scan`` (that motion) is the same for every frame of the same scan.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from _reference import scipy_transform
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from node_probe import FIXTURES, diag_status, diag_values, node_argv, node_running, stamp_ns, tf_matrix, truth
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2, PointField

from rbot_msgs_py.files import read_pcd, structured_to_xyz
from rbot_msgs_py.pointcloud2 import cloud_to_xyz, create_cloud_xyz
from rbot_testing.playback import play_and_collect

pytestmark = [pytest.mark.live, pytest.mark.slow]

NODE = "icp_node"
TF, ALIGNED, SCAN = f"/{NODE}/transform", f"/{NODE}/aligned", "/camera/depth/points"


def _bag_stamps(bag) -> set[int]:
    """header stamps of the scans in the bag, read with rosbags' AnyReader."""
    with AnyReader([bag]) as reader:
        return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                for m in (reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages())}


@pytest.fixture(scope="module")
def camera(data_dir):
    t = truth("depth")["camera"]
    in_bag = _bag_stamps(FIXTURES / "depth")
    frames = {f["stamp_ns"]: (f["scan"], np.array(f["T_camera_scan"])) for f in t["frames"] if f["stamp_ns"] in in_bag}
    assert len(frames) == len(in_bag), "the truth file does not describe every scan in the bag"
    return {"frames": frames, "model_path": data_dir / "kinect_seq_0.pcd", "decimation": t["decimation"]}


@pytest.fixture(scope="module")
def icp_proc(camera):
    argv = node_argv("rbot_registration.nodes.icp_node", "-r", f"~/scan:={SCAN}",
                     "-p", f"model_path:={camera['model_path']}", "-p", "method:=point_to_plane",
                     "-p", "max_correspondence_distance:=0.05", "-p", "publish_aligned:=true")
    with node_running(argv) as proc:
        proc.wait_for_output(r"model prepared", 60)
        yield proc


def _err(E: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) of a transform that should be the identity."""
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))


def test_depth_bag_matches_the_truth(icp_proc, camera) -> None:
    # A fifth of real time: every frame is registered even on a loaded 2-core machine (rate is a benchmark).
    got = play_and_collect(FIXTURES / "depth", {TF: TransformStamped, ALIGNED: PointCloud2,
                                                 "/diagnostics": DiagnosticArray}, rate=0.2, timeout=120, settle=3.0)
    frames = camera["frames"]
    tfs = {stamp_ns(m): m for _, m in got[TF]}
    # Every frame is registered or counted on /diagnostics as superseded (on a machine loaded far beyond its cores
    # the newest scan wins), but for one (a best-effort scan subscription can miss the first sample while
    # discovery settles); most are registered, and every registered frame is checked.
    superseded = max([int(diag_values(st).get("skipped_superseded", 0))
                      for st in diag_status(got["/diagnostics"], "icp_node")] or [0])
    assert len(tfs) + superseded >= len(frames) - 1, (len(tfs), superseded, len(frames), got.player_output)
    assert len(tfs) >= 2 * len(frames) // 3, (len(tfs), superseded, len(frames), got.player_output)
    exact = [s for s, (scan, _) in frames.items() if scan == "kinect_seq_0.pcd"]
    registered = [s for s in exact if s in tfs]
    assert len(registered) >= 2, ([s for s in exact if s not in tfs], len(tfs), got.player_output)
    for s in registered:
        msg = tfs[s]
        assert msg.header.frame_id == "model" and msg.child_frame_id == "camera_depth_optical_frame"
        dt, dr = _err(tf_matrix(msg) @ frames[s][1])
        assert dt <= 1e-3 and dr <= 0.1, (s, dt * 1e3, dr)
    for scan in ("kinect_seq_1.pcd", "kinect_seq_2.pcd"):
        motions = [tf_matrix(tfs[s]) @ T for s, (sc, T) in frames.items() if sc == scan and s in tfs]
        assert len(motions) >= 3, scan
        for M in motions[1:]:
            dt, dr = _err(np.linalg.inv(motions[0]) @ M)
            assert dt <= 1e-3 and dr <= 0.1, (scan, dt * 1e3, dr)

    # ~/aligned: the scan in the model frame lands on the model's own points (decimated rows/columns).
    arr = read_pcd(camera["model_path"])
    d = camera["decimation"]
    model_dec, finite = structured_to_xyz(arr[::d, ::d])
    aligned = {stamp_ns(m): m for _, m in got[ALIGNED]}
    s = registered[-1]
    assert s in aligned and aligned[s].header.frame_id == "model"
    xyz, mask = cloud_to_xyz(aligned[s])
    assert xyz.shape == model_dec.shape
    assert np.abs(xyz - model_dec).max() <= 1e-3

    ok = [st for st in diag_status(got["/diagnostics"], NODE, s) if st.level == DiagnosticStatus.OK]
    v = diag_values(ok[-1])
    assert float(v["fitness"]) > 0.9 and float(v["inlier_rmse"]) < 2e-3
    assert v["degeneracy"] == "positive definite" and float(v["latency_ms"]) > 0


@pytest.fixture(scope="module")
def scan0(camera):
    arr = read_pcd(camera["model_path"])
    d = camera["decimation"]
    xyz, _ = structured_to_xyz(arr[::d, ::d], remove_nonfinite=False)
    return xyz, arr[::d, ::d].shape


def _moved(scan0, rotvec=(0.01, -0.02, 0.005), t=(0.01, 0.005, -0.01)):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    xyz, shape = scan0
    return xyz @ T[:3, :3].T + T[:3, 3], shape, T


def test_only_the_newest_scan_is_processed(icp_proc, probe, scan0) -> None:
    tfs = probe.collect(TransformStamped, TF)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(PointCloud2, SCAN, 10)
    probe.wait_matched(pub)
    xyz, shape, T = _moved(scan0)
    base = 20_000_000_000_000
    probe.publish_until(pub, create_cloud_xyz(xyz, "cam", base, organized_shape=shape),
                        lambda: [m for _, m in tfs if stamp_ns(m) == base], 30, "a first transform")
    burst = [base + k * 10**9 for k in range(1, 11)]
    for s in burst:  # ten scans within a few milliseconds: far faster than ICP
        pub.publish(create_cloud_xyz(xyz, "cam", s, organized_shape=shape))
    last = probe.wait_for(lambda: [m for _, m in tfs if stamp_ns(m) == burst[-1]], 30, "the newest scan's transform")
    done = [stamp_ns(m) for _, m in tfs if stamp_ns(m) in burst]
    assert len(done) < len(burst), f"all {len(burst)} scans of the burst were processed: a backlog"
    dt, dr = _err(tf_matrix(last[0]) @ T)
    assert dt <= 1e-3 and dr <= 0.1
    # The node says how many scans it registered; the skipped ones never reached ICP.
    # The diagnostic of a scan is published just after its transform: wait for it, don't race it.
    before = diag_values(probe.wait_for(lambda: diag_status(diags, NODE, base), 10, "the first scan's diagnostic")[-1])
    after = diag_values(probe.wait_for(lambda: diag_status(diags, NODE, burst[-1]), 10,
                                       "the newest scan's diagnostic")[-1])
    assert int(after["processed_scans"]) - int(before["processed_scans"]) == len(done)


def _bad_clouds(scan0) -> dict[str, PointCloud2]:
    xyz, shape, _ = _moved(scan0)
    truncated = create_cloud_xyz(xyz, "cam", organized_shape=shape)
    truncated.data = bytes(truncated.data)[: len(truncated.data) // 2]
    short_row = create_cloud_xyz(xyz[:100], "cam")
    short_row.row_step = 4
    zero_step = create_cloud_xyz(xyz[:100], "cam")
    zero_step.point_step = 0
    no_xyz = create_cloud_xyz(xyz[:100], "cam")
    no_xyz.fields = [PointField(name="intensity", offset=0, datatype=PointField.FLOAT32, count=1)]
    bad_type = create_cloud_xyz(xyz[:100], "cam")
    bad_type.fields = [PointField(name=f.name, offset=f.offset, datatype=42, count=1) for f in bad_type.fields]
    far = create_cloud_xyz(xyz[:500] + [50.0, 0.0, 0.0], "cam")  # nothing within max_correspondence_distance
    return {
        "empty": create_cloud_xyz(np.zeros((0, 3)), "cam"),
        "all_nan": create_cloud_xyz(np.full((120 * 160, 3), math.nan), "cam", organized_shape=(120, 160)),
        "truncated_data": truncated,
        "row_step_too_short": short_row,
        "zero_point_step": zero_step,
        "no_xyz_fields": no_xyz,
        "unknown_datatype": bad_type,
        "no_correspondences": far,
    }


BAD_KINDS = ["empty", "all_nan", "truncated_data", "row_step_too_short", "zero_point_step", "no_xyz_fields",
             "unknown_datatype", "no_correspondences"]


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_bad_scan_is_rejected_and_the_node_answers_the_next(icp_proc, probe, scan0, kind) -> None:
    tfs = probe.collect(TransformStamped, TF)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(PointCloud2, SCAN, 10)
    probe.wait_matched(pub)
    base = 30_000_000_000_000 + BAD_KINDS.index(kind) * 10**10
    bad = _bad_clouds(scan0)[kind]
    bad.header.stamp.sec = base // 10**9
    statuses = probe.publish_until(
        pub, bad, lambda: [s for s in diag_status(diags, NODE, base) if s.level != DiagnosticStatus.OK], 30,
        f"a diagnostic for {kind}")
    assert statuses[0].level == DiagnosticStatus.ERROR, (statuses[0].level, statuses[0].message)
    assert statuses[0].message.startswith("rejected"), statuses[0].message
    assert not [m for _, m in tfs if stamp_ns(m) == base], f"{kind} was answered"
    xyz, shape, T = _moved(scan0)
    good = create_cloud_xyz(xyz, "cam", base + 10**9, organized_shape=shape)
    got = probe.publish_until(pub, good, lambda: [m for _, m in tfs if stamp_ns(m) == base + 10**9], 30,
                              "the next good scan's transform")
    dt, dr = _err(tf_matrix(got[0]) @ T)
    assert dt <= 1e-3 and dr <= 0.1
    assert icp_proc.poll() is None, icp_proc.describe()


def test_parameters_are_validated_on_set(icp_proc, probe) -> None:
    bad = {"method": "point_to_line", "max_correspondence_distance": -1.0, "trim_fraction": 0.0,
           "max_iterations": 0, "kernel": "cauchy", "initial_guess": [0.0] * 5,
           "voxel_size": -0.01, "min_fitness": 2.0}
    bad16 = [2.0] + [0.0] * 4 + [1.0] + [0.0] * 4 + [1.0] + [0.0] * 4 + [1.0]  # not a rotation
    for name, value in {**bad, "initial_guess": bad16}.items():
        (result,) = probe.set_parameters(NODE, {name: value})
        assert not result.successful and result.reason, (name, result)
    assert probe.set_parameters(NODE, {"initial_guess": [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]})[0].successful
    assert probe.set_parameters(NODE, {"max_iterations": 40})[0].successful


def test_tf_both_ways_round_and_the_pose_with_covariance(icp_proc, probe, scan0) -> None:
    """/tf with the model as parent and inverted (the camera keeps its parent), read back from the messages alone;
    ~/pose is the same pose with a ROS-ordered covariance (the conversion itself: test_msgs_registration_output)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from node_probe import pose_matrix
    from tf2_msgs.msg import TFMessage

    from rbot_msgs_py.node_utils import TF_QOS, TF_STATIC_QOS

    tf_items = probe.collect(TFMessage, "/tf", TF_QOS)
    poses = probe.collect(PoseWithCovarianceStamped, f"/{NODE}/pose")
    pub = probe.publisher(PointCloud2, SCAN, 10)
    probe.wait_matched(pub)
    xyz, shape, T = _moved(scan0)
    T_model_cam = np.linalg.inv(T)
    stamp = 40_000_000_000_000

    def on_tf(params: dict):
        nonlocal stamp
        assert all(r.successful for r in probe.set_parameters(NODE, params))
        stamp += 10**9
        got = probe.publish_until(
            pub, create_cloud_xyz(xyz, "cam", stamp, organized_shape=shape),
            lambda: [t for _, m in tf_items for t in m.transforms if stamp_ns(t) == stamp], 30, f"/tf for {params}")
        return got[0]

    try:
        t = on_tf({"publish_tf": True, "invert_tf": False})
        assert (t.header.frame_id, t.child_frame_id) == ("model", "cam")
        dt, dr = _err(tf_matrix(t) @ T)
        assert dt <= 1e-3 and dr <= 0.1
        pose = probe.wait_for(lambda: [m for _, m in poses if stamp_ns(m) == stamp], 10, "~/pose")[0]
        assert pose.header.frame_id == "model"
        np.testing.assert_allclose(pose_matrix(pose.pose.pose), tf_matrix(t), atol=1e-9)
        C = np.array(pose.pose.covariance).reshape(6, 6)
        assert np.isfinite(C).all() and np.allclose(C, C.T) and (np.diag(C) > 0).all()
        assert np.linalg.eigvalsh(C).min() > -1e-12 * np.abs(C).max()  # positive semi-definite
        t_inv = on_tf({"invert_tf": True})
        assert (t_inv.header.frame_id, t_inv.child_frame_id) == ("cam", "model")
        dt, dr = _err(T_model_cam @ tf_matrix(t_inv))
        assert dt <= 1e-3 and dr <= 0.1
        # base_frame, looked up by the worker thread: the camera on a base, from /tf_static
        T_base_cam = np.eye(4)
        T_base_cam[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
        T_base_cam[:3, 3] = [0.2, 0.0, 0.5]
        static = probe.publisher(TFMessage, "/tf_static", TF_STATIC_QOS)
        static.publish(TFMessage(transforms=[scipy_transform(T_base_cam, "cam_base", "cam")]))
        t_base = on_tf({"invert_tf": False, "base_frame": "cam_base"})
        assert (t_base.header.frame_id, t_base.child_frame_id) == ("model", "cam_base")
        dt, dr = _err(tf_matrix(t_base) @ T_base_cam @ T)  # model -> cam_base -> cam is the scan's pose
        assert dt <= 1e-3 and dr <= 0.1
    finally:
        assert all(r.successful for r in probe.set_parameters(
            NODE, {"publish_tf": False, "invert_tf": False, "base_frame": ""}))




def test_every_scan_of_a_burst_is_answered_or_counted_as_overtaken(probe, data_dir) -> None:
    """40 scans sent back to back, far faster than ICP of 34k points against 271k: the node answers some, and the others
    (overtaken in its queue of one, or lost on the way) are each counted in ``skipped_superseded``, from the
    publisher's sequence numbers. Answered + counted is exactly the number sent between two answered scans, by
    the counters on their /diagnostics statuses (the scan after the burst is resent until answered, so that no
    scan of the burst is left unseen)."""
    model = data_dir / "kinect_seq_0.pcd"
    xyz = structured_to_xyz(read_pcd(model))[0][::8]
    topic = "/burst_test/scan"
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    tfs = probe.collect(TransformStamped, "/burst_icp/transform")
    argv = node_argv("rbot_registration.nodes.icp_node", "-r", "__node:=burst_icp", "-r", f"~/scan:={topic}",
                     "-p", f"model_path:={model}", "-p", "tracking:=false")
    sent = [0]  # scans sent; scan k is stamped k ms after second 1000 x its phase (1 before, 2 the burst, 3 after)

    def scan(phase: int):
        def make() -> PointCloud2:
            sent[0] += 1
            return create_cloud_xyz(xyz + [0.002, 0.0, 0.0], "cam", (phase * 1000_000 + sent[0]) * 10**6)
        return make

    def answered(phase: int) -> list[int]:
        return sorted(stamp_ns(m) for _, m in tfs if stamp_ns(m) // 10**12 == phase)

    def counters(stamp: int) -> dict[str, int]:
        values = [diag_values(st) for st in diag_status(diags, "burst_icp", stamp) if "processed_scans" in
                  diag_values(st)]
        return values and {k: int(values[-1][k]) for k in ("processed_scans", "skipped_superseded",
                                                           "skipped_rejected")}

    with node_running(argv) as proc:
        proc.wait_for_output(r"model prepared", 60)
        pub = probe.publisher(PointCloud2, topic, 10)
        probe.wait_matched(pub, 30)
        first = probe.publish_until(pub, scan(1), lambda: answered(1), 60, "a first answer")[-1]
        before = probe.wait_for(lambda: counters(first), 10, "the first answer's /diagnostics")
        for _ in range(40):
            pub.publish(scan(2)())
        last = probe.publish_until(pub, scan(3), lambda: answered(3), 60, "an answer after the burst")[-1]
        after = probe.wait_for(lambda: counters(last), 10, "the last answer's /diagnostics")
    n = (last - first) // 10**6 % 1000_000  # scans sent after the first answered one, up to the last
    done = {k: after[k] - before[k] for k in after}
    assert done["skipped_rejected"] == 0, done
    assert done["processed_scans"] + done["skipped_superseded"] == n, (done, n)
    assert done["skipped_superseded"] > 0, done  # the burst did overtake scans: the counting was exercised
