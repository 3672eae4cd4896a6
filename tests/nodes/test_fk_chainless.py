"""fk_node on a URDF whose frames are not the chain its params ask for (issue 20): started as
``fk_node.launch.py model_path:=panda.urdf`` starts it, with the package's default params file (base_frame
base_link, tip_frame tool0, UR's names) and example-robot-data's Panda, it keeps running, publishes /tf_static
and /tf as robot_state_publisher would, and says once in its log and on /diagnostics that the chain outputs are
off. A chain set later at runtime turns them on (checked against pinocchio); a chain end that names no link is
refused and changes nothing.
"""
from __future__ import annotations

import importlib.metadata
import pathlib

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from node_probe import diag_status, node_argv, node_running, pose_matrix, stamp_ns
from sensor_msgs.msg import JointState
from test_fk_node_tf import pinocchio_poses, urdf_joints
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.node_utils import TF_QOS, TF_STATIC_QOS

pytestmark = pytest.mark.live

PARAMS = pathlib.Path(__file__).resolve().parents[2] / "src" / "rbot_kinematics" / "config" / "fk_node.yaml"


def panda_path() -> pathlib.Path:
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).endswith("panda_description/urdf/panda.urdf"):
            return pathlib.Path(dist.locate_file(f))
    raise FileNotFoundError("example-robot-data has no panda.urdf")


@pytest.fixture(scope="module")
def panda(probe):
    path = panda_path()
    argv = node_argv("rbot_kinematics.nodes.fk_node", "--params-file", str(PARAMS), "-p", f"model_path:={path}",
                     "-p", "ignore_timestamp:=true")
    static = probe.collect(TFMessage, "/tf_static", TF_STATIC_QOS)
    diags = probe.collect(DiagnosticArray, "/diagnostics")
    with node_running(argv) as proc:
        yield {"proc": proc, "urdf": path.read_text(), "static": static, "diags": diags}


def _state(names: list[str], q: np.ndarray, sec: int) -> JointState:
    msg = JointState(name=names, position=q.tolist())
    msg.header.stamp.sec = sec
    return msg


def test_default_ur_chain_on_a_panda_keeps_tf_and_says_chain_off(panda, probe):
    proc, urdf = panda["proc"], panda["urdf"]
    moving, _, _, fixed_children = urdf_joints(urdf)
    probe.wait_for(lambda: [m for _, m in panda["static"]
                            if {t.child_frame_id for t in m.transforms} == fixed_children], 20,
                   f"/tf_static with {sorted(fixed_children)}")
    tf = probe.collect(TFMessage, "/tf", TF_QOS)
    pub = probe.publisher(JointState, "/joint_states", 10)
    probe.wait_matched(pub)
    msg = _state(moving, np.full(len(moving), 0.3), 500)
    probe.publish_until(pub, msg, lambda: [m for _, m in tf if m.transforms and stamp_ns(m.transforms[0])
                                           == 500 * 10**9], 20, "/tf for the Panda's joints")
    warn = probe.wait_for(lambda: [s for s in diag_status(panda["diags"], "fk_node")
                                   if s.level == DiagnosticStatus.WARN and "chain outputs off" in s.message],
                          10, "a WARN saying the chain outputs are off")
    assert "base_link" in warn[-1].message, warn[-1].message
    log = proc.output_text()
    assert log.count("chain outputs off") == 1, log
    assert proc.poll() is None, proc.describe()


def test_a_chain_set_at_runtime_turns_the_outputs_on_and_a_bad_end_is_refused(panda, probe):
    proc, urdf = panda["proc"], panda["urdf"]
    (bad,) = probe.set_parameters("/fk_node", {"tip_frame": "no_such_link"})
    assert not bad.successful and "no_such_link" in bad.reason, bad.reason
    ok = probe.set_parameters("/fk_node", {"base_frame": "panda_link0", "tip_frame": "panda_hand"})  # one by one
    assert all(r.successful for r in ok), ok
    proc.wait_for_output(r"chain panda_link0 -> panda_hand", 20)
    moving, mimic, _, _ = urdf_joints(urdf)
    q = np.random.default_rng(3).uniform(-1.0, 1.0, len(moving))
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    pub = probe.publisher(JointState, "/joint_states", 10)
    got = probe.publish_until(pub, _state(moving, q, 600), lambda: [m for _, m in poses if stamp_ns(m)
                                                                   == 600 * 10**9], 20, "~/ee_pose")
    values = dict(zip(moving, q))
    values.update({m: k * values[src] + off for m, (src, k, off) in mimic.items()})
    expected = pinocchio_poses(urdf, values)
    T = np.linalg.inv(expected["panda_link0"]) @ expected["panda_hand"]
    np.testing.assert_allclose(pose_matrix(got[0].pose), T, atol=1e-9)
    assert got[0].header.frame_id == "panda_link0"
    assert proc.poll() is None, proc.describe()
