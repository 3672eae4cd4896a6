"""Every launch file, launched for real: ``ros2 launch PKG FILE ARGS`` as a user types it, in a process group of its
own. Each node it starts comes up and answers on its outputs, every declared launch argument is given once (and
its effect seen), and a terminal's Ctrl-C (SIGINT to the whole group, then launch's own) ends it with exit code 0,
every process "finished cleanly" and no traceback. A URDF of another robot (example-robot-data's Panda) goes
through fk_node's ``model_path:=`` with the launch's default params file, and its frames are read back through the
real ``tf2_ros.Buffer`` and compared with pinocchio.

The composed bringup with ``sim:=true`` and its defaults is run by tests/launch/test_readme_quickstart.py, as the
README writes it; here it runs with its other arguments.
"""
from __future__ import annotations

import ast
import importlib.metadata
import json
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from _ros_tools import Launch, requires_ros_tools, ros2
from geometry_msgs.msg import PoseArray, PoseStamped, PoseWithCovarianceStamped, TransformStamped
from node_probe import tf_matrix
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.files import read_pcd, structured_to_xyz
from rbot_msgs_py.geometry import matrix_to_transform_stamped, numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS, TF_STATIC_QOS, sensor_qos
from rbot_msgs_py.pointcloud2 import create_cloud_xyz

pytestmark = [pytest.mark.live, requires_ros_tools]

SRC = pathlib.Path(__file__).resolve().parents[2] / "src"
LAUNCH_FILES = sorted(SRC.glob("*/launch/*.launch.py"))
UP_S = 60.0  # a node's start on a loaded 2-core machine (numba's cache load included); not a timing target


def declared_arguments(pkg: str, name: str) -> set[str]:
    tree = ast.parse((SRC / pkg / "launch" / name).read_text())
    return {c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call) and getattr(c.func, "id", "")
            == "DeclareLaunchArgument" and c.args and isinstance(c.args[0], ast.Constant)}


#: (package, launch file) -> the arguments the tests below give it (checked against what the file declares).
TRIED = {
    ("rbot_kinematics", "fk_node.launch.py"): {"model_path", "joint_states_topic", "params_file"},
    ("rbot_registration", "paired_registration_node.launch.py"): {
        "measured_topic", "model_topic", "publish_tf", "invert_tf", "base_frame", "params_file"},
    ("rbot_registration", "icp_node.launch.py"): {
        "model_path", "model_topic", "scan_topic", "publish_tf", "invert_tf", "base_frame", "params_file"},
    ("rbot_registration", "localize.launch.py"): {  # launched in tests/nodes/test_localization.py
        "map_path", "initial_pose", "scan_topic", "map_frame", "base_frame", "recovery", "lost_after", "params_file"},
    ("rbot_sim", "sim.launch.py"): {"duration", "seed", "truth_path"},
    ("rbot_sim", "sim_calibration.launch.py"): {"seed", "stations", "truth_path"},
    ("rbot_sim", "demo_cloud.launch.py"): {"path", "topic", "rate_hz"},
    ("rbot_calibration", "handeye_node.launch.py"): {"setup", "method", "publish_tf_static"},
    ("rbot_calibration", "publish_calibration.launch.py"): {"calibration_file", "frame_prefix"},
    ("rbot_bringup", "bringup.launch.py"): {"params_file", "nodes", "sim"},
}


def test_every_launch_file_and_every_argument_is_tried():
    have = {(p.parents[1].name, p.name) for p in LAUNCH_FILES}
    assert have <= set(TRIED), f"launch files with no test here: {sorted(have - set(TRIED))}"
    for key in sorted(have):
        assert declared_arguments(*key) == TRIED[key], (key, declared_arguments(*key) ^ TRIED[key])


def _run(tmp_path, pkg: str, name: str, *args: str) -> Launch:
    return Launch(pkg, name, *args, log=tmp_path / f"{name}.log").start()


def _ctrl_c(launch: Launch) -> None:
    launch.assert_clean_exit(launch.ctrl_c())


def _panda() -> pathlib.Path:
    dist = importlib.metadata.distribution("example-robot-data")
    (f,) = [f for f in dist.files or () if str(f).endswith("panda_description/urdf/panda.urdf")]
    return pathlib.Path(dist.locate_file(f))


def _pinocchio_poses(urdf: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    q = pin.neutral(model)
    for joint_name, v in values.items():
        q[model.joints[model.getJointId(joint_name)].idx_q] = v
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return {f.name: data.oMf[i].homogeneous.copy() for i, f in enumerate(model.frames) if f.type == pin.BODY}


def test_fk_node_on_a_panda_with_the_default_params_file(tmp_path, probe):
    import tf2_ros
    from rclpy.duration import Duration
    from rclpy.time import Time

    urdf_path = _panda()
    urdf = urdf_path.read_text()
    rng = np.random.default_rng(5)
    q = {j.get("name"): rng.uniform(-1.0, 1.0) if j.get("type") == "revolute" else 0.02  # fingers: 0..0.04 m
         for j in ET.fromstring(urdf).findall("joint")
         if j.get("type") in ("revolute", "prismatic") and j.find("mimic") is None}
    buffer = tf2_ros.Buffer()
    listener = tf2_ros.TransformListener(buffer, probe.node, spin_thread=False)
    js = probe.publisher(JointState, "/panda/joint_states", 10)
    try:
        with _run(tmp_path, "rbot_kinematics", "fk_node.launch.py", f"model_path:={urdf_path}",
                  "joint_states_topic:=/panda/joint_states") as launch:
            launch.wait_for_output(r"chain outputs off", UP_S)
            probe.wait_matched(js, UP_S)
            msg = JointState(name=list(q), position=list(q.values()))

            def looked_up():
                return buffer.can_transform("panda_link0", "panda_hand", Time(), Duration(seconds=0))

            probe.publish_until(js, msg, looked_up, 20, "panda_link0 -> panda_hand through tf2_ros.Buffer")
            want = _pinocchio_poses(urdf, q)
            for frame in ("panda_link4", "panda_link8", "panda_hand", "panda_leftfinger"):
                got = tf_matrix(buffer.lookup_transform("panda_link0", frame, Time()))
                np.testing.assert_allclose(got, want[frame], atol=1e-9, err_msg=frame)
            _ctrl_c(launch)
    finally:
        listener.unregister()


def test_fk_node_with_its_own_params_file(tmp_path, probe):
    default = SRC / "rbot_kinematics" / "config" / "fk_node.yaml"
    params = yaml.safe_load(default.read_text())
    params["fk_node"]["ros__parameters"]["frame_prefix"] = "left/"
    path = tmp_path / "fk.yaml"
    path.write_text(yaml.safe_dump(params))
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    js = probe.publisher(JointState, "/joint_states", 10)
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    msg = JointState(name=names, position=[0.1, -0.5, 0.7, 0.0, 0.3, 0.2])
    msg.header.stamp.sec = 4242
    with _run(tmp_path, "rbot_kinematics", "fk_node.launch.py", f"params_file:={path}") as launch:
        probe.wait_matched(js, UP_S)
        got = probe.publish_until(js, msg, lambda: [p for _, p in poses if p.header.stamp.sec == 4242], 20,
                                  "ee_pose")
        assert got[0].header.frame_id == "left/base_link"
        _ctrl_c(launch)


def test_fk_node_takes_the_urdf_from_the_topic_with_model_path_topic(tmp_path, probe):
    """``model_path:=topic``: the URDF comes from the latched /robot_description (ros2 launch takes no empty
    value); the frames on /tf are pinocchio's for that URDF, not the built-in ur5e's."""
    urdf = _panda().read_text()
    # not probe.publisher: this latched panda must not outlive the test (later ones here start other robots)
    description = probe.node.create_publisher(String, "/robot_description", LATCHED_QOS)
    description.publish(String(data=urdf))
    tfs = probe.collect(TFMessage, "/tf", 100)
    js = probe.publisher(JointState, "/joint_states", 10)
    q = {f"panda_joint{k}": 0.1 * k for k in range(1, 8)}
    msg = JointState(name=list(q), position=list(q.values()))
    msg.header.stamp.sec = 4343

    def link1():
        return [t for _, m in tfs for t in m.transforms
                if t.child_frame_id == "panda_link1" and t.header.stamp.sec == 4343]

    try:
        with _run(tmp_path, "rbot_kinematics", "fk_node.launch.py", "model_path:=topic") as launch:
            launch.wait_for_output(r"tree 'panda'", UP_S)
            probe.wait_matched(js, UP_S)
            got = probe.publish_until(js, msg, link1, 20, "panda_link0 -> panda_link1 on /tf")[0]
            assert got.header.frame_id == "panda_link0", got.header
            np.testing.assert_allclose(tf_matrix(got), _pinocchio_poses(urdf, q)["panda_link1"], atol=1e-9)
            _ctrl_c(launch)
    finally:
        probe.node.destroy_publisher(description)
    assert "waiting for the latched robot_description topic" in launch.output(), launch.describe()


def _fiducials():
    rng = np.random.default_rng(3)
    fid = rng.uniform(-0.05, 0.05, (6, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    T[:3, 3] = [0.3, 0.1, 1.0]
    return fid, T


def test_paired_registration_node_launch(tmp_path, probe):
    default = SRC / "rbot_registration" / "config" / "paired_registration_node.yaml"
    params = yaml.safe_load(default.read_text())
    params["paired_registration_node"]["ros__parameters"]["method"] = "horn"
    path = tmp_path / "paired.yaml"
    path.write_text(yaml.safe_dump(params))
    fid, T = _fiducials()
    tfs = probe.collect(TransformStamped, "/paired_registration_node/transform")
    tf = probe.collect(TFMessage, "/tf")
    # base_frame:=tracker_base, linked to the measurement frame by /tf_static: /tf then carries its pose.
    B = np.eye(4)
    B[:3, :3], B[:3, 3] = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix(), [0.1, 0.0, -0.2]
    link = matrix_to_transform_stamped(B, "tracker", "tracker_base", 0)
    probe.publisher(TFMessage, "/tf_static", TF_STATIC_QOS).publish(TFMessage(transforms=[link]))
    with _run(tmp_path, "rbot_registration", "paired_registration_node.launch.py", f"params_file:={path}",
              "measured_topic:=/lt/fiducials", "model_topic:=/lt/model", "publish_tf:=true", "invert_tf:=true",
              "base_frame:=tracker_base") as launch:
        launch.wait_for_output(r"ready: horn", UP_S)
        probe.publisher(PoseArray, "/lt/model", LATCHED_QOS).publish(numpy_to_pose_array(fid, frame_id="model"))
        meas = probe.publisher(PoseArray, "/lt/fiducials", 10)
        probe.wait_matched(meas, UP_S)
        msg = numpy_to_pose_array(fid @ T[:3, :3].T + T[:3, 3], frame_id="tracker", stamp_ns=7 * 10**9)
        got = probe.publish_until(meas, msg, lambda: tfs, 20, "paired transform")
        np.testing.assert_allclose(tf_matrix(got[0][1]), np.linalg.inv(T), atol=1e-9)
        inverted = probe.publish_until(meas, msg, lambda: [t for _, m in tf for t in m.transforms
                                                           if t.header.frame_id == "tracker_base"], 20,
                                       "/tf tracker_base -> model (base_frame, invert_tf)")
        assert inverted[0].child_frame_id == "model"
        np.testing.assert_allclose(tf_matrix(inverted[0]), np.linalg.inv(B) @ T, atol=1e-9)
        # As a consumer reads it: tf2_ros composes the extrinsic tracker -> tracker_base with the node's output.
        import tf2_ros
        from rclpy.time import Time

        buffer = tf2_ros.Buffer()
        listener = tf2_ros.TransformListener(buffer, probe.node, spin_thread=False)
        try:
            probe.publish_until(meas, msg, lambda: buffer.can_transform("tracker", "model", Time()), 20,
                                "tracker -> model through tf2_ros.Buffer")
            np.testing.assert_allclose(tf_matrix(buffer.lookup_transform("tracker", "model", Time())), T, atol=1e-9)
        finally:
            listener.unregister()
        _ctrl_c(launch)


def test_icp_node_launch(tmp_path, probe, data_dir):
    default = SRC / "rbot_registration" / "config" / "icp_node.yaml"
    params = yaml.safe_load(default.read_text())
    params["icp_node"]["ros__parameters"]["method"] = "point_to_point"
    path = tmp_path / "icp.yaml"
    path.write_text(yaml.safe_dump(params))
    xyz, _ = structured_to_xyz(read_pcd(data_dir / "bun0.pcd"))
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec([0.0, 0.02, 0.01]).as_matrix()
    S[:3, 3] = [0.002, -0.001, 0.001]
    cloud = create_cloud_xyz(xyz @ S[:3, :3].T + S[:3, 3], "cam", 9 * 10**9)
    tfs = probe.collect(TransformStamped, "/icp_node/transform")
    poses = probe.collect(PoseWithCovarianceStamped, "/icp_node/pose")
    tf = probe.collect(TFMessage, "/tf")
    for model_args in ([f"model_path:={data_dir / 'bun0.pcd'}"], ["model_topic:=/lt/icp_model"]):
        del tfs[:], poses[:]
        with _run(tmp_path, "rbot_registration", "icp_node.launch.py", f"params_file:={path}", *model_args,
                  "scan_topic:=/lt/scan", "publish_tf:=true", "invert_tf:=true", "base_frame:=cam") as launch:
            launch.wait_for_output(r"ready: point_to_point", UP_S)
            if model_args[0].startswith("model_topic"):
                model = probe.publisher(PointCloud2, "/lt/icp_model", LATCHED_QOS)
                model.publish(create_cloud_xyz(xyz, "bunny", 0))
            scan = probe.publisher(PointCloud2, "/lt/scan", 10)
            probe.wait_matched(scan, UP_S)
            got = probe.publish_until(scan, cloud, lambda: poses and tfs, 60, "icp transform and pose")
            E = tf_matrix(got[0][1]) @ S
            assert np.linalg.norm(E[:3, 3]) < 1e-3 and Rotation.from_matrix(E[:3, :3]).magnitude() < 1e-3
            probe.wait_for(lambda: [t for _, m in tf for t in m.transforms if t.header.frame_id == "cam"], 20,
                           "/tf cam -> model (invert_tf, base_frame)")
            _ctrl_c(launch)


def test_sim_launch_stops_after_its_duration_and_writes_its_truth(tmp_path, probe):
    topics = {"/tracker/fiducials": PoseArray, "/camera/depth/points": PointCloud2, "/joint_states": JointState}
    got = {t: probe.collect(cls, t, sensor_qos(100)) for t, cls in topics.items()}  # best effort matches both
    latched = {t: probe.collect(cls, t, LATCHED_QOS) for t, cls in (
        ("/tracker/model_fiducials", PoseArray), ("/camera/depth/model_points", PointCloud2),
        ("/robot_description", String))}
    truth = tmp_path / "truth.json"
    launch = _run(tmp_path, "rbot_sim", "sim.launch.py", "duration:=4.0", "seed:=5", f"truth_path:={truth}")
    try:
        probe.wait_for(lambda: all(got.values()) and all(latched.values()), UP_S, f"every topic of {list(got)}")
        code = launch.wait(UP_S)  # duration: the simulator stops by itself, and launch with it
    finally:
        launch.close()
    launch.assert_clean_exit(code)
    doc = json.loads(truth.read_text())
    assert doc["seed"] == 5 and doc["camera"]["model_topic"] == "/camera/depth/model_points"
    t_last = max(f["t"] for f in doc["tracker"]["frames"])
    assert 3.9 <= t_last <= 4.1, t_last


def test_sim_calibration_launch(tmp_path, probe):
    js = probe.collect(JointState, "/joint_states", sensor_qos(100))  # the simulator's sensor QoS (best effort)
    fids = probe.collect(PoseArray, "/tracker/marker_fiducials", sensor_qos(100))
    truth = tmp_path / "cal.json"
    with _run(tmp_path, "rbot_sim", "sim_calibration.launch.py", "seed:=3", "stations:=3",
              f"truth_path:={truth}") as launch:
        launch.wait_for_output(r"ready: 3 stations", UP_S)
        probe.wait_for(lambda: js and fids, UP_S, "/joint_states and /tracker/marker_fiducials")
        _ctrl_c(launch)
    doc = json.loads(truth.read_text())
    assert doc["seed"] == 3 and len(doc["dwells"]) == 3


def test_demo_cloud_launch(tmp_path, probe, data_dir):
    clouds = probe.collect(PointCloud2, "/lt/cloud", sensor_qos(10))  # the demo pair's best-effort QoS
    with _run(tmp_path, "rbot_sim", "demo_cloud.launch.py", f"path:={data_dir / 'bun0.pcd'}", "topic:=/lt/cloud",
              "rate_hz:=5.0") as launch:
        summary = json.loads(launch.wait_for_output(r"\{\"[^\n]*points[^\n]*\}", UP_S).group(0))
        n, _ = structured_to_xyz(read_pcd(data_dir / "bun0.pcd"))
        assert summary["points"] == len(n)
        probe.wait_for(lambda: len(clouds) >= 2, 10, "two clouds on /lt/cloud at 5 Hz")
        _ctrl_c(launch)


def test_handeye_node_launch(tmp_path):
    with _run(tmp_path, "rbot_calibration", "handeye_node.launch.py", "setup:=eye_in_hand", "method:=tsai",
              "publish_tf_static:=true") as launch:
        launch.wait_for_output(r"\bready\b", UP_S)
        for name, value in (("setup", "eye_in_hand"), ("method", "tsai"), ("publish_tf_static", "True")):
            out = ros2("param", "get", "--no-daemon", "--timeout", "30", "/handeye_node", name, timeout=60).stdout
            assert value in out, (name, out)
        answer = ros2("service", "call", "/handeye_node/take_sample", "std_srvs/srv/Trigger", timeout=60).stdout
        assert "success=False" in answer, answer  # no robot pose or sensor reading yet, and it says so
        _ctrl_c(launch)


def test_publish_calibration_launch(tmp_path, probe):
    from rbot_calibration import calibrate, io

    rng = np.random.default_rng(4)
    X, Y = np.tile(np.eye(4), (2, 1, 1))
    X[:3, :3], Y[:3, :3] = Rotation.random(2, random_state=4).as_matrix()
    X[:3, 3], Y[:3, 3] = rng.uniform(-0.2, 0.2, 3), rng.uniform(-1, 1, 3)
    A = np.tile(np.eye(4), (8, 1, 1))  # exact samples of A_i X = Y B_i: the solve returns X and Y
    A[:, :3, :3] = Rotation.random(8, random_state=5).as_matrix()
    A[:, :3, 3] = rng.uniform(-0.5, 0.5, (8, 3))
    res = calibrate(A, np.linalg.inv(Y) @ A @ X, leave_one_out=False)
    path = tmp_path / "cell.yaml"
    io.save_result(path, res, {"flange": "tool0", "base": "base_link", "sensor": "polaris", "target": "tool_marker"})
    static = probe.collect(TFMessage, "/tf_static", TF_STATIC_QOS)
    with _run(tmp_path, "rbot_calibration", "publish_calibration.launch.py", f"calibration_file:={path}",
              "frame_prefix:=cell2/") as launch:
        got = probe.wait_for(lambda: {(t.header.frame_id, t.child_frame_id): tf_matrix(t) for _, m in static
                                      for t in m.transforms if t.header.frame_id.startswith("cell2/")}, UP_S,
                             "/tf_static with cell2/ frames")
        np.testing.assert_allclose(got[("cell2/tool0", "cell2/tool_marker")], X, atol=1e-6)
        np.testing.assert_allclose(got[("cell2/base_link", "cell2/polaris")], Y, atol=1e-6)
        _ctrl_c(launch)


def test_bringup_launch_with_a_subset_and_a_params_file(tmp_path, probe):
    default = SRC / "rbot_bringup" / "config" / "rbot_bringup.yaml"
    params = yaml.safe_load(default.read_text())
    params["fk_node"]["ros__parameters"]["frame_prefix"] = "sim/"
    path = tmp_path / "bringup.yaml"
    path.write_text(yaml.safe_dump(params))
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    icp = probe.collect(TransformStamped, "/icp_node/transform")
    del poses[:], icp[:]  # the module's probe heard earlier tests' nodes
    with _run(tmp_path, "rbot_bringup", "bringup.launch.py", "sim:=true", "nodes:=fk_node,icp_node",
              f"params_file:={path}") as launch:
        probe.wait_for(lambda: poses and icp, UP_S, "fk_node's ee_pose and icp_node's transform")
        assert poses[-1][1].header.frame_id == "sim/base_link"
        assert "paired_registration_node" not in ros2("node", "list", "--no-daemon", "--spin-time", "2").stdout
        _ctrl_c(launch)
