"""rbot-bringup over real DDS: one process, three nodes, one standard params file; each node answers its input
with the parameters from the file; a bad params file stops the process with a one-line error.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, PoseStamped, TransformStamped
from node_probe import node_argv, node_running, stamp_ns, start_node, tf_matrix
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2

from rbot_kinematics.loader import load_model
from rbot_kinematics.poe import fk_all
from rbot_msgs_py.files import read_pcd, structured_to_xyz
from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_msgs_py.pointcloud2 import create_cloud_xyz
from rbot_testing.processes import NodeProcess

pytestmark = pytest.mark.live

PARAMS = """\
fk_node:
  ros__parameters:
    model_path: ur5e
    frame_prefix: "arm/"
paired_registration_node:
  ros__parameters:
    method: horn
    max_fre: 0.01
icp_node:
  ros__parameters:
    model_path: {model}
    method: point_to_point
    max_correspondence_distance: 0.05
"""


def _bringup_argv(params, executor: str) -> list[str]:
    return [sys.executable, "-m", "rbot_bringup.bringup", str(params), "--executor", executor, "--ros-args",
            "-r", "paired_registration_node:~/measured:=/bringup_test/fiducials",
            "-r", "icp_node:~/scan:=/bringup_test/scan"]


@pytest.fixture(scope="module", params=["single", "multi"])
def bringup(request, tmp_path_factory, data_dir):
    params = tmp_path_factory.mktemp("bringup") / "params.yaml"
    params.write_text(PARAMS.format(model=data_dir / "bun0.pcd"))
    with node_running(_bringup_argv(params, request.param), ready=r"composed in one process") as proc:
        proc.wait_for_output(r"model prepared", 30)
        yield proc


def test_every_composed_node_answers_with_the_file_parameters(bringup, probe, data_dir) -> None:
    # fk_node: model_path and frame_prefix from the file.
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    js = probe.publisher(JointState, "/joint_states", 10)
    probe.wait_matched(js)
    model = load_model("ur5e")
    q = np.array([0.1, -0.4, 0.8, -0.2, 0.3, 0.5])
    m = JointState(name=list(model.joint_names), position=q.tolist())
    m.header.stamp.sec = 1000
    got = probe.publish_until(js, m, lambda: [p for _, p in poses if p.header.stamp.sec == 1000], 20, "ee_pose")
    assert got[0].header.frame_id == "arm/base_link"
    p = got[0].pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], fk_all(model, q)[-1][:3, 3], atol=1e-9)

    # paired_registration_node: method horn from the file, the model latched on its conventional name (rbot-bringup's
    # default wiring), the measurement on the test's own remap (a user's rule wins over the default).
    rng = np.random.default_rng(3)
    fid = rng.uniform(-0.05, 0.05, (6, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    T[:3, 3] = [0.3, 0.1, 1.0]
    probe.publisher(PoseArray, "/tracker/model_fiducials", LATCHED_QOS).publish(
        numpy_to_pose_array(fid, frame_id="model"))
    tfs = probe.collect(TransformStamped, "/paired_registration_node/transform")
    meas = probe.publisher(PoseArray, "/bringup_test/fiducials", 10)
    probe.wait_matched(meas)
    msg = numpy_to_pose_array(fid @ T[:3, :3].T + T[:3, 3], frame_id="tracker", stamp_ns=2000 * 10**9)
    got = probe.publish_until(meas, msg, lambda: [t for _, t in tfs if stamp_ns(t) == 2000 * 10**9], 20, "transform")
    np.testing.assert_allclose(tf_matrix(got[0]), np.linalg.inv(T), atol=1e-9)
    assert "ready: horn" in bringup.output_text()

    # icp_node: the bunny model from the file, point_to_point.
    xyz, _ = structured_to_xyz(read_pcd(data_dir / "bun0.pcd"))
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec([0.0, 0.02, 0.01]).as_matrix()
    S[:3, 3] = [0.002, -0.001, 0.001]
    icp_tfs = probe.collect(TransformStamped, "/icp_node/transform")
    scan = probe.publisher(PointCloud2, "/bringup_test/scan", 10)
    probe.wait_matched(scan)
    cloud = create_cloud_xyz(xyz @ S[:3, :3].T + S[:3, 3], "cam", 3000 * 10**9)
    got = probe.publish_until(scan, cloud, lambda: [t for _, t in icp_tfs if stamp_ns(t) == 3000 * 10**9], 30,
                              "icp transform")
    E = tf_matrix(got[0]) @ S
    assert np.linalg.norm(E[:3, 3]) < 1e-3 and Rotation.from_matrix(E[:3, :3]).magnitude() < np.radians(0.1)
    assert "ready: point_to_point" in bringup.output_text()


@pytest.mark.parametrize("text, needle", [
    ("not_a_node:\n  ros__parameters:\n    a: 1\n", "unknown nodes"),
    ("paired_registration_node:\n  ros__parameters:\n    method: svd\n", "method"),
    ("icp_node:\n  ros__parameters:\n    model_path: /nonexistent/model.pcd\n", "model_path"),
])
def test_a_bad_params_file_is_one_clear_error(tmp_path, text, needle) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text(text)
    proc = NodeProcess([sys.executable, "-m", "rbot_bringup.bringup", str(params)]).start()
    try:
        assert proc.wait(timeout=60) == 1, proc.describe()
    finally:
        proc.stop(5.0)
    err = proc.stderr_text()
    assert needle in err and "Traceback" not in err, err


def test_a_node_alone_reads_the_same_params_file(tmp_path, data_dir, probe) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS.format(model=data_dir / "bun0.pcd"))
    proc = start_node(node_argv("rbot_registration.nodes.paired_registration_node", "--params-file", str(params)))
    try:
        assert "ready: horn" in proc.output_text()
    finally:
        assert proc.stop(10.0) == 0, proc.describe()
