"""Regression tests of issue 13's defects 1 and 3 and of the output-quality rule (rbot_registration.sanity).

Defect 1: a float marker id >= 2**63 wrapped to -2**63 in the int64 cast, passed the ``>= n`` check, and
``model[ids]`` raised IndexError, which killed paired_registration_node.
Defect 3: icp_node published random-byte scans, a lying big-endian flag, overlapping x/y/z fields and three
collinear points as good (status OK, translations up to 6.6e37 m) and then tracked from them.

The answers are checked against transforms drawn here, not computed by our code.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from harness import LiveNodes, make_scene
from node_probe import diag_status, stamp_ns, tf_matrix
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from strategies import _xyz_cloud, raw_cloud

from rbot_msgs_py.pointcloud2 import PointCloudError, cloud_to_xyz, fiducials_from_cloud
from rbot_registration.errors import MismatchedPointsError
from rbot_registration.nodes.paired_registration_node import pair_by_id
from rbot_registration.sanity import icp_problems, points_problems, scene_bounds


# ------------------------------------------------------------------------------------------------ unit level
@pytest.mark.parametrize("bad_id", [2.0**63, 2.0**64, 1e19, -(2.0**63)])
def test_a_fiducial_id_beyond_int64_is_a_point_cloud_error(bad_id: float) -> None:
    xyz = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    cloud = _xyz_cloud(xyz, ("id", np.array([0.0, 1.0, bad_id])))
    with pytest.raises(PointCloudError, match="non-negative integers"):
        fiducials_from_cloud(cloud)


def test_pairing_refuses_negative_ids_instead_of_indexing_with_them() -> None:
    model = np.eye(3)
    with pytest.raises(MismatchedPointsError, match="negative"):
        pair_by_id(model, model, np.array([0, 1, -(2**63)]), None)


@pytest.mark.parametrize("offsets", [(0, 0, 0), (0, 4, 4), (0, 2, 8)])
def test_overlapping_xyz_fields_are_a_point_cloud_error(offsets) -> None:
    cloud = raw_cloud([("x", offsets[0], 7, 1), ("y", offsets[1], 7, 1), ("z", offsets[2], 7, 1)], bytes(120), 10)
    with pytest.raises(PointCloudError, match="overlap"):
        cloud_to_xyz(cloud)


class _Result:  # the fields of IcpResult that the rule reads
    def __init__(self, T, rmse, degenerate=False):
        self.T_target_source, self.inlier_rmse = T, rmse
        self.degeneracy = type("D", (), {"is_degenerate": degenerate, "unconstrained": ("x",) if degenerate else ()})


def test_the_rule_judges_against_the_scene_not_the_solver() -> None:
    model = np.random.default_rng(0).uniform(0, 1, (500, 3))
    bounds = scene_bounds(model)
    far = np.eye(4)
    far[:3, 3] = [6.6e37, 0, 0]
    assert icp_problems(_Result(far, 0.0), model, bounds, max_correspondence_distance=math.inf, min_overlap=0.3)
    assert icp_problems(_Result(np.eye(4), 0.5), model, bounds, max_correspondence_distance=math.inf, min_overlap=0.3)
    assert icp_problems(_Result(np.eye(4), 0.0, True), model, bounds, max_correspondence_distance=0.05,
                        min_overlap=0.3)
    assert not icp_problems(_Result(np.eye(4), 0.004), model, bounds, max_correspondence_distance=math.inf,
                            min_overlap=0.3)
    assert points_problems(np.outer(np.arange(5.0), [1, 2, 3]), 3)  # collinear
    assert points_problems(model[:5], 10)  # too few
    assert points_problems(model * 1e30, 10)  # implausible size
    assert not points_problems(model, 10)


# ------------------------------------------------------------------------------------------------ live
@pytest.fixture(scope="module")
def nodes(probe, data_dir):
    scene, urdf = make_scene(data_dir)
    live = LiveNodes(probe, scene, urdf, {"icp_node": ["-p", "max_correspondence_distance:=inf"]})
    try:
        for n in ("paired_registration_node", "icp_node"):
            live.start(n)
            live.wait_model(n)
        yield live
    finally:
        live.stop_all()


def _rigid(rng, angle_deg: float, shift: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) / math.sqrt(3) * math.radians(angle_deg)).as_matrix()
    T[:3, 3] = rng.uniform(-shift, shift, 3)
    return T


def _stamped(msg, stamp: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
    msg.header.frame_id = "sensor"
    return msg


def _err(T: np.ndarray, expect: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(expect) @ T
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))


@pytest.mark.live
def test_paired_node_survives_ids_beyond_int64_and_answers_the_next(nodes, probe) -> None:
    model = nodes.scene.fiducials
    tfs = probe.collect(TransformStamped, nodes.topic("/paired_registration_node/transform"))
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(PointCloud2, nodes.topic("/paired_registration_node/measured_cloud"))
    probe.wait_matched(pub)
    rng = np.random.default_rng(3)
    T = _rigid(rng, 40.0, 0.5)
    measured = (model - T[:3, 3]) @ T[:3, :3]  # model = R measured + t
    base = 1_900_000_000 * 10**9
    prime = _stamped(_xyz_cloud(measured, ("id", np.arange(model.shape[0], dtype=np.float64))), base - 1)
    probe.publish_until(pub, prime, lambda: any(stamp_ns(m) == base - 1 for _, m in tfs), 20.0,
                        "a first answer (the subscription matched both ways)")
    for k in range(10):  # the 10 of 10 crashes
        ids = np.arange(model.shape[0], dtype=np.float64)
        ids[k % model.shape[0]] = 2.0**63
        pub.publish(_stamped(_xyz_cloud(measured, ("id", ids)), base + k))
    good = _stamped(_xyz_cloud(measured, ("id", np.arange(model.shape[0], dtype=np.float64))), base + 100)
    probe.publish_until(pub, good, lambda: any(stamp_ns(m) == base + 100 for _, m in tfs), 20.0, "the good answer")
    assert nodes.alive("paired_registration_node"), nodes.procs["paired_registration_node"].describe()
    errors = [s for s in diag_status(diags, "paired_registration_node") if s.level == DiagnosticStatus.ERROR]
    assert len(errors) >= 10 and all("non-negative integers" in s.message for s in errors[:10])
    msg = next(m for _, m in tfs if stamp_ns(m) == base + 100)
    dt, dr = _err(tf_matrix(msg), T)
    assert dt < 1e-5 and dr < 1e-3
    assert not [m for _, m in tfs if base <= stamp_ns(m) < base + 10]


def _garbage_scans(model: np.ndarray) -> list[tuple[str, PointCloud2]]:
    rng = np.random.default_rng(7)
    lying = _xyz_cloud(model[::10])
    lying.is_bigendian = True
    overlap = raw_cloud([("x", 0, 7, 1), ("y", 0, 7, 1), ("z", 8, 7, 1)],
                        model[:500].astype("<f4").tobytes(), 500)
    return [("random bytes", raw_cloud([("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)], rng.bytes(12 * 800), 800)),
            ("lying big-endian flag", lying), ("overlapping fields", overlap),
            ("3 collinear points", _xyz_cloud(np.array([[0.0, 0, 1], [0, 0, 1.5], [0, 0, 2]]))),
            ("noise in the model's box", _xyz_cloud(rng.uniform(model.min(0), model.max(0), (400, 3))))]


@pytest.mark.live
def test_icp_node_never_publishes_garbage_as_good_nor_tracks_from_it(nodes, probe) -> None:
    """max_correspondence_distance = inf (fitness is always 1.0) and tracking on: each garbage scan is an ERROR
    with no transform, and the real scans after it still come out right."""
    model = nodes.scene.icp_model
    tfs = probe.collect(TransformStamped, nodes.topic("/icp_node/transform"))
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(PointCloud2, nodes.topic("/icp_node/scan"))
    probe.wait_matched(pub)
    rng = np.random.default_rng(11)
    base = 1_910_000_000 * 10**9
    T_prev = np.eye(4)
    for i, (label, garbage) in enumerate(_garbage_scans(model)):
        s_bad, s_good = base + 2 * i * 10**6, base + (2 * i + 1) * 10**6
        probe.publish_until(pub, _stamped(garbage, s_bad),
                            lambda s=s_bad: diag_status(diags, "icp_node", s), 60.0, f"the {label} diagnostic")
        status = diag_status(diags, "icp_node", s_bad)[-1]
        assert status.level == DiagnosticStatus.ERROR, (label, status.message)
        assert not [m for _, m in tfs if stamp_ns(m) == s_bad], label
        T = T_prev @ _rigid(rng, 3.0, 0.02)  # a small step from the last good pose, as tracking expects
        scan = (model[rng.choice(model.shape[0], 2000, replace=False)] - T[:3, 3]) @ T[:3, :3]
        probe.publish_until(pub, _stamped(_xyz_cloud(scan), s_good),
                            lambda s=s_good: diag_status(diags, "icp_node", s), 60.0, f"the scan after {label}")
        status = diag_status(diags, "icp_node", s_good)[-1]
        assert status.level == DiagnosticStatus.OK, (label, status.message)
        # ~/transform and /diagnostics are two DDS writers: under load the status can arrive first (a stress run)
        got = probe.wait_for(lambda s=s_good: [m for _, m in tfs if stamp_ns(m) == s], 10.0,
                             f"the transform of the scan after {label}")
        dt, dr = _err(tf_matrix(got[-1]), T)
        assert dt < 2e-3 and dr < 0.2, (label, dt, dr)
        T_prev = T
    assert nodes.alive("icp_node"), nodes.procs["icp_node"].describe()
