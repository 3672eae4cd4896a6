"""What the launch_testing files (tests/launch/lt_*.py) check after replaying a fixture bag, each against the
truth file rbot-sim wrote beside the bag, or against pinocchio. Each function raises AssertionError naming what
was off; ``got`` is :func:`rbot_testing.playback.play_and_collect`'s result."""
from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "nodes"))
from node_probe import FIXTURES, pose_matrix, stamp_ns, tf_matrix, truth  # noqa: E402

import rbot_kinematics  # noqa: E402

__all__ = ["FIXTURES", "tf_matrix", "check_tracker", "check_depth", "check_arm"]


def check_tracker(got, topic: str) -> int:
    """Every paired transform within 2.5x the 3-sigma bound of a least-squares fit at the fiducials' centroid
    (tests/nodes/test_paired_registration_node.py derives it); at least 97 % of the frames. Returns the count."""
    t = truth("tracker")["tracker"]
    frames = {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in t["frames"] if not f["dropped"]}
    model, sigma = np.array(t["model_fiducials"]), t["noise_sigma_per_axis_m"]
    tfs = got[topic]
    assert len(tfs) >= 0.97 * len(frames), (len(tfs), len(frames), got.player_output)
    c = model.mean(axis=0)
    bound = 2.5 * 3 * sigma / math.sqrt(len(model))
    for _, msg in tfs:
        assert (msg.header.frame_id, msg.child_frame_id) == ("model", "tracker"), msg
        E = tf_matrix(msg) @ frames[stamp_ns(msg)]  # estimated T_model_tracker @ true T_tracker_model
        err = np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c)
        assert err < bound, (stamp_ns(msg), err, bound)
    return len(tfs)


def check_depth(got, transform_topic: str, pose_topic: str) -> int:
    """Every registered frame of the model's own scan (kinect_seq_0) within 1 mm and 0.1 deg of the truth, on
    both outputs; at least 4 such frames. Returns their count."""
    frames = {f["stamp_ns"]: (f["scan"], np.array(f["T_camera_scan"])) for f in truth("depth")["camera"]["frames"]}
    tfs = {stamp_ns(m): m for _, m in got[transform_topic]}
    poses = {stamp_ns(m): m for _, m in got[pose_topic]}
    exact = [s for s, (scan, _) in frames.items() if scan == "kinect_seq_0.pcd" and s in tfs and s in poses]
    assert len(exact) >= 4, (len(exact), len(tfs), len(poses), got.player_output)
    for s in exact:
        for T in (tf_matrix(tfs[s]), pose_matrix(poses[s].pose.pose)):
            E = T @ frames[s][1]  # estimated T_model_camera @ true T_camera_scan: identity when exact
            dt, dr = np.linalg.norm(E[:3, 3]), np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude())
            assert dt < 1e-3 and dr < 0.1, (s, dt, dr)
    return len(exact)


def pinocchio_tool0(names: list[str], positions: list[float]) -> np.ndarray:
    """T_base_link_tool0 by pinocchio from the shipped UR5e URDF."""
    import pinocchio as pin

    urdf = pathlib.Path(rbot_kinematics.__file__).parent / "data" / "ur5e.urdf"
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    q = pin.neutral(model)
    for name, v in zip(names, positions):
        q[model.joints[model.getJointId(name)].idx_q] = v
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("tool0")].homogeneous


def check_arm(got, topic: str) -> int:
    """An ee_pose for at least 97 % of the JointStates; each of a complete JointState equal to pinocchio's tool0
    at the truth's joint values (1e-9). Returns the count checked."""
    arm = truth("arm")["arm"]
    complete = {m["stamp_ns"]: m["position"] for m in arm["messages"] if m["missing"] is None}
    poses = {stamp_ns(m): m for _, m in got[topic]}
    assert len(poses) >= 0.97 * len(arm["messages"]), (len(poses), len(arm["messages"]), got.player_output)
    checked = [s for s in poses if s in complete]
    assert len(checked) >= 0.97 * len(complete), (len(checked), len(complete))
    for s in checked:
        assert poses[s].header.frame_id == "base_link", poses[s].header
        np.testing.assert_allclose(pose_matrix(poses[s].pose), pinocchio_tool0(arm["names"], complete[s]), atol=1e-9)
    return len(checked)
