"""paired_registration_node over real DDS: the tracker bag replayed into it and compared with rbot-sim's ground
truth; missing markers by id; every bad-input kind; the max_fre flag; parameters validated on set.

Statistical bounds (σ = the simulator's per-axis noise, N fiducials, measured points noisy, model exact):
a least-squares rigid fit's error at the fiducial centroid has per-axis standard deviation σ/√N, and its small
rotation error δθ has covariance σ² A⁻¹ with A = Σ (|cᵢ|² I − cᵢ cᵢᵀ) over the centred fiducials. The test asks
the RMS over all frames to stay within 3 × (σ/√N) in translation and 3 × σ·sqrt(tr(A⁻¹)/3) in rotation (the
expected values are √3 × those scales, i.e. 58 % of the bounds), and the mean FRE² to match
Fitzpatrick–West–Maurer's <FRE²> = (1 − 2/N)·3σ² within 15 %.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from _reference import scipy_transform
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, TransformStamped
from node_probe import FIXTURES, diag_status, diag_values, node_argv, node_running, stamp_ns, tf_matrix, truth
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Float64

from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_msgs_py.pointcloud2 import array_to_cloud, create_cloud_xyz
from rbot_testing.playback import play_and_collect

pytestmark = pytest.mark.live

NODE = "paired_registration_node"
TF, FRE = f"/{NODE}/transform", f"/{NODE}/fre"
MEASURED, CLOUD, MODEL = "/tracker/fiducials", f"/{NODE}/measured_cloud", "/tracker/model_fiducials"


@pytest.fixture(scope="module")
def tracker():
    t = truth("tracker")["tracker"]
    return {"model": np.array(t["model_fiducials"]), "sigma": t["noise_sigma_per_axis_m"],
            "frames": {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in t["frames"] if not f["dropped"]}}


@pytest.fixture(scope="module")
def paired(probe, tracker):
    argv = node_argv("rbot_registration.nodes.paired_registration_node",
                     "-r", f"~/measured:={MEASURED}", "-r", f"~/model:={MODEL}", "-p", "fle:=0.000433")
    with node_running(argv) as proc:
        model_pub = probe.publisher(PoseArray, MODEL, LATCHED_QOS)
        model_pub.publish(numpy_to_pose_array(tracker["model"], frame_id="model"))
        proc.wait_for_output(r"model: 7 fiducials in frame 'model'", 20)
        yield proc


def test_tracker_bag_within_the_noise_bounds(paired, tracker) -> None:
    got = play_and_collect(FIXTURES / "tracker", {TF: TransformStamped, FRE: Float64, "/diagnostics": DiagnosticArray},
                           timeout=90, settle=1.0)
    frames, model, sigma = tracker["frames"], tracker["model"], tracker["sigma"]
    n = model.shape[0]
    tfs = got[TF]
    assert len(tfs) >= 0.97 * len(frames), (len(tfs), len(frames), got.player_output)
    c = model.mean(axis=0)
    centred = model - c
    A = sum(np.dot(v, v) * np.eye(3) - np.outer(v, v) for v in centred)
    t_err, r_err = [], []
    for _, msg in tfs:
        assert msg.header.frame_id == "model" and msg.child_frame_id == "tracker"
        T_true = frames[stamp_ns(msg)]  # stamped with the measurement's stamp
        E = tf_matrix(msg) @ T_true  # T_model_tracker (estimated) @ T_tracker_model (true): identity if exact
        t_err.append(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))
        r_err.append(Rotation.from_matrix(E[:3, :3]).magnitude())
    t_rms, r_rms = math.sqrt(np.mean(np.square(t_err))), math.sqrt(np.mean(np.square(r_err)))
    t_bound = 3 * sigma / math.sqrt(n)
    r_bound = 3 * sigma * math.sqrt(np.trace(np.linalg.inv(A)) / 3)
    assert t_rms <= t_bound, (t_rms, t_bound)
    assert r_rms <= r_bound, (r_rms, r_bound)
    assert max(t_err) <= 2.5 * t_bound and max(r_err) <= 2.5 * r_bound, (max(t_err), max(r_err))

    fre = np.array([m.data for _, m in got[FRE]])
    assert len(fre) >= len(tfs)
    expected_fre2 = (1 - 2 / n) * 3 * sigma**2
    assert abs(np.mean(fre**2) / expected_fre2 - 1) < 0.15, (np.mean(fre**2), expected_fre2)

    ok = [s for s in diag_status(got["/diagnostics"], NODE) if s.level == DiagnosticStatus.OK and "fre" in
          diag_values(s)]  # the results' statuses, not the node's timing status (rbot_msgs_py.lateness)
    assert len(ok) >= 0.97 * len(frames)
    v = diag_values(ok[-1])
    assert all(f"residual[{i}]" in v for i in range(n)) and float(v["condition"]) >= 1.0
    assert float(v["fre"]) > 0 and "tre_expected" in v and "fre_expected" in v


def _T(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


T_TRUE = _T([0.3, -0.2, 0.5], [0.1, -0.05, 1.4])  # T_tracker_model for the live messages below


def _measured(model: np.ndarray) -> np.ndarray:
    return model @ T_TRUE[:3, :3].T + T_TRUE[:3, 3]


def _wait_tf(probe, tfs, stamp, timeout=10.0):
    return probe.wait_for(lambda: [m for _, m in tfs if stamp_ns(m) == stamp], timeout, f"~/transform at {stamp}")


def test_missing_markers_are_paired_by_id(paired, probe, tracker) -> None:
    tfs = probe.collect(TransformStamped, TF)
    poses_pub = probe.publisher(PoseArray, MEASURED, 10)
    cloud_pub = probe.publisher(PointCloud2, CLOUD, 10)
    probe.wait_matched(poses_pub)
    probe.wait_matched(cloud_pub)
    probe.wait_publisher(TF)
    q = _measured(tracker["model"])
    # PoseArray: marker 2 not seen -> NaN placeholder keeps the others at their index.
    msg = numpy_to_pose_array(q, frame_id="tracker", stamp_ns=7_000_000_000_001)
    msg.poses[2].position.x = msg.poses[2].position.y = msg.poses[2].position.z = math.nan
    got = probe.publish_until(poses_pub, msg, lambda: [m for _, m in tfs if stamp_ns(m) == 7_000_000_000_001], 10,
                              "a transform from a PoseArray with a dropped marker")
    np.testing.assert_allclose(tf_matrix(got[0]), np.linalg.inv(T_TRUE), atol=1e-9)
    # PointCloud2 with an id field: a shuffled subset of 5 markers.
    ids = np.array([6, 0, 4, 1, 3], dtype=np.uint32)
    arr = np.zeros(ids.size, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("id", "u4")])
    arr["x"], arr["y"], arr["z"] = q[ids].T
    arr["id"] = ids
    stamp = 7_000_000_000_002
    got = probe.publish_until(cloud_pub, array_to_cloud(arr, "tracker", stamp),
                              lambda: [m for _, m in tfs if stamp_ns(m) == stamp], 10, "a transform from ids")
    np.testing.assert_allclose(tf_matrix(got[0]), np.linalg.inv(T_TRUE), atol=1e-9)


def _bad_inputs(model: np.ndarray) -> dict[str, tuple[str, object]]:
    q = _measured(model)
    line = np.outer(np.linspace(-0.05, 0.05, model.shape[0]), [1.0, 2.0, 0.5]) + [0.1, 0.0, 1.4]
    all_nan = numpy_to_pose_array(q, frame_id="tracker")
    for p in all_nan.poses:
        p.position.x = math.nan
    two_left = numpy_to_pose_array(q, frame_id="tracker")
    for p in two_left.poses[2:]:
        p.position.z = math.nan
    truncated = create_cloud_xyz(q, "tracker")
    truncated.data = bytes(truncated.data)[:20]
    no_xyz = create_cloud_xyz(q, "tracker")
    no_xyz.fields = [PointField(name="a", offset=0, datatype=PointField.FLOAT32, count=1)]
    bad_ids = np.zeros(3, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("id", "i4")])
    bad_ids["x"], bad_ids["y"], bad_ids["z"] = q[:3].T
    bad_ids["id"] = [0, 1, 99]
    dup_ids = bad_ids.copy()
    dup_ids["id"] = [0, 1, 1]
    return {
        "collinear": ("poses", numpy_to_pose_array(line, frame_id="tracker")),
        "coincident": ("poses", numpy_to_pose_array(np.tile(q[0], (model.shape[0], 1)), frame_id="tracker")),
        "mismatched_count": ("poses", numpy_to_pose_array(q[:5], frame_id="tracker")),
        "too_many": ("poses", numpy_to_pose_array(np.vstack([q, q[:1] + 0.01]), frame_id="tracker")),
        "empty": ("poses", PoseArray()),
        "all_nan": ("poses", all_nan),
        "too_few_seen": ("poses", two_left),
        "malformed_cloud": ("cloud", truncated),
        "cloud_without_xyz": ("cloud", no_xyz),
        "empty_cloud": ("cloud", create_cloud_xyz(np.zeros((0, 3)), "tracker")),
        "unknown_marker_id": ("cloud", array_to_cloud(bad_ids, "tracker")),
        "duplicate_marker_id": ("cloud", array_to_cloud(dup_ids, "tracker")),
    }


BAD_KINDS = list(_bad_inputs(np.random.default_rng(0).uniform(-0.05, 0.05, (7, 3))))


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_bad_input_is_rejected_and_the_node_answers_the_next(paired, probe, tracker, kind) -> None:
    tfs = probe.collect(TransformStamped, TF)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pubs = {"poses": probe.publisher(PoseArray, MEASURED, 10), "cloud": probe.publisher(PointCloud2, CLOUD, 10)}
    for pub in pubs.values():
        probe.wait_matched(pub)
    base = 8_000_000_000_000 + BAD_KINDS.index(kind) * 10**10
    good0 = numpy_to_pose_array(_measured(tracker["model"]), frame_id="tracker", stamp_ns=base)
    probe.publish_until(pubs["poses"], good0, lambda: [m for _, m in tfs if stamp_ns(m) == base], 15,
                        "a transform for the first good measurement")
    topic, msg = _bad_inputs(tracker["model"])[kind]
    msg.header.stamp.sec = (base + 10**9) // 10**9
    pubs[topic].publish(msg)
    errors = probe.wait_for(lambda: [s for s in diag_status(diags, NODE, base + 10**9)
                                     if s.level == DiagnosticStatus.ERROR], 10, f"an ERROR diagnostic for {kind}")
    assert errors[0].message.startswith("rejected"), errors[0].message
    good = numpy_to_pose_array(_measured(tracker["model"]), frame_id="tracker", stamp_ns=base + 2 * 10**9)
    pubs["poses"].publish(good)
    got = _wait_tf(probe, tfs, base + 2 * 10**9)
    np.testing.assert_allclose(tf_matrix(got[0]), np.linalg.inv(T_TRUE), atol=1e-9)
    assert not [m for _, m in tfs if stamp_ns(m) == base + 10**9], f"{kind} was answered"
    assert paired.poll() is None, paired.describe()


def test_fre_above_max_fre_is_flagged_not_published(paired, probe, tracker) -> None:
    tfs = probe.collect(TransformStamped, TF)
    fres = probe.collect(Float64, FRE)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(PoseArray, MEASURED, 10)
    probe.wait_matched(pub)
    assert probe.set_parameters(NODE, {"max_fre": 1e-5})[0].successful
    try:
        noisy = _measured(tracker["model"]) + np.random.default_rng(1).normal(0, 1e-3, (7, 3))
        stamp = 9_000_000_000_000
        n_fre = len(fres)
        pub.publish(numpy_to_pose_array(noisy, frame_id="tracker", stamp_ns=stamp))
        warn = probe.wait_for(lambda: [s for s in diag_status(diags, NODE, stamp) if s.level == DiagnosticStatus.WARN],
                              10, "a WARN diagnostic for FRE above max_fre")
        assert "max_fre" in warn[0].message
        assert len(fres) > n_fre and fres[-1][1].data > 1e-5
        assert not [m for _, m in tfs if stamp_ns(m) == stamp]
    finally:
        assert probe.set_parameters(NODE, {"max_fre": 1e-3})[0].successful


def test_parameters_are_validated_on_set(paired, probe) -> None:
    for name, value in {"method": "svd", "min_points": 2, "max_fre": -1.0, "model_points": "/nonexistent/model.csv",
                        "target_points": [0.0, 1.0], "with_scale": "yes", "qos_depth": 10}.items():
        (result,) = probe.set_parameters(NODE, {name: value})
        assert not result.successful and result.reason, (name, result)
    assert probe.set_parameters(NODE, {"method": "horn"})[0].successful
    assert probe.set_parameters(NODE, {"method": "kabsch"})[0].successful


def _tf_at(items, stamp: int) -> list:
    """TransformStamped entries of collected TFMessages stamped ``stamp``."""
    return [t for _, m in items for t in m.transforms if stamp_ns(t) == stamp]


def test_tf_both_ways_round_and_via_base_frame(paired, probe, tracker) -> None:
    """/tf with the model as parent, inverted (the sensor keeps its parent), and for a base_frame whose link to the
    sensor comes from /tf_static; every transform is read back from the messages alone."""
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray

    from rbot_msgs_py.node_utils import TF_QOS, TF_STATIC_QOS

    tf_items = probe.collect(TFMessage, "/tf", TF_QOS)
    markers = probe.collect(MarkerArray, f"/{NODE}/markers")
    pub = probe.publisher(PoseArray, MEASURED, 10)
    probe.wait_matched(pub)
    q = _measured(tracker["model"])
    T_model_tracker = np.linalg.inv(T_TRUE)
    T_base_tracker = _T([0.0, 0.4, -0.1], [0.3, 0.0, 0.8])  # the tracker mounted on a robot base
    static = probe.publisher(TFMessage, "/tf_static", TF_STATIC_QOS)
    stamp = 11_000_000_000_000

    def solved(params: dict) -> list:
        nonlocal stamp
        assert all(r.successful for r in probe.set_parameters(NODE, params))
        stamp += 10**9
        msg = numpy_to_pose_array(q, frame_id="tracker", stamp_ns=stamp)
        return probe.publish_until(pub, msg, lambda: _tf_at(tf_items, stamp), 15, f"/tf for {params}")

    try:
        (t,) = solved({"publish_tf": True, "invert_tf": False})
        assert (t.header.frame_id, t.child_frame_id) == ("model", "tracker")
        np.testing.assert_allclose(tf_matrix(t), T_model_tracker, atol=1e-9)
        (t,) = solved({"invert_tf": True})
        assert (t.header.frame_id, t.child_frame_id) == ("tracker", "model")
        np.testing.assert_allclose(tf_matrix(t), T_TRUE, atol=1e-9)

        static.publish(TFMessage(transforms=[scipy_transform(T_base_tracker, "base_link", "tracker")]))
        (t,) = solved({"base_frame": "base_link", "invert_tf": False})
        assert (t.header.frame_id, t.child_frame_id) == ("model", "base_link")
        # tf2's composition from the messages alone: model -> base_link -> tracker is the measured pose
        np.testing.assert_allclose(tf_matrix(t) @ T_base_tracker, T_model_tracker, atol=1e-9)
        (t,) = solved({"invert_tf": True})
        assert (t.header.frame_id, t.child_frame_id) == ("base_link", "model")
        # base_link -> model beside base_link -> tracker: the tracker keeps its one parent
        np.testing.assert_allclose(np.linalg.inv(T_base_tracker) @ tf_matrix(t), T_TRUE, atol=1e-9)
    finally:
        assert all(r.successful for r in probe.set_parameters(
            NODE, {"publish_tf": False, "invert_tf": False, "base_frame": ""}))
    arr = probe.wait_for(lambda: [m for _, m in markers if stamp_ns(m.markers[0]) == stamp], 10, "markers")[0]
    by_ns = {m.ns: np.array([[p.x, p.y, p.z] for p in m.points]) for m in arr.markers}
    np.testing.assert_allclose(by_ns["model_fiducials"], tracker["model"], atol=1e-12)
    np.testing.assert_allclose(by_ns["measured_fiducials"], tracker["model"], atol=1e-9)  # exact data: on the model
    assert by_ns["residuals"].shape == (2 * tracker["model"].shape[0], 3)
    assert all(m.header.frame_id == "model" for m in arr.markers)


def test_publish_tf_off_sends_nothing_on_tf(paired, probe, tracker) -> None:
    from tf2_msgs.msg import TFMessage

    from rbot_msgs_py.node_utils import TF_QOS

    tf_items = probe.collect(TFMessage, "/tf", TF_QOS)
    tfs = probe.collect(TransformStamped, TF)
    pub = probe.publisher(PoseArray, MEASURED, 10)
    probe.wait_matched(pub)
    stamp = 12_000_000_000_000
    probe.publish_until(pub, numpy_to_pose_array(_measured(tracker["model"]), frame_id="tracker", stamp_ns=stamp),
                        lambda: [m for _, m in tfs if stamp_ns(m) == stamp], 10, "~/transform")
    assert not _tf_at(tf_items, stamp)
