"""POE FK and Jacobians against pinocchio (UR3/UR5/UR10 of example-robot-data) and modern_robotics' examples.

Boundary: pinocchio's spatial vectors are [v; ω] (linear first); rbot's are [ω; v].  ``to_rbot_order`` swaps
the two halves of a pinocchio Jacobian's rows.  Pinocchio's WORLD Jacobian is the space Jacobian with
respect to its world frame; its LOCAL Jacobian of a frame is that frame's body Jacobian.
"""
from __future__ import annotations

import modern_robotics as mr
import numpy as np
import pinocchio as pin
import pytest

from rbot_geometry import se3
from rbot_kinematics import poe
from rbot_kinematics.urdf import model_from_urdf_file, model_from_urdf_string

ROBOTS = ["ur3_robot.urdf", "ur5_robot.urdf", "ur10_robot.urdf"]


def to_rbot_order(J_pin: np.ndarray) -> np.ndarray:
    """Pinocchio [v; ω] rows -> rbot [ω; v] rows."""
    return np.vstack([J_pin[3:], J_pin[:3]])


def pin_q(model: pin.Model, names, q: np.ndarray) -> np.ndarray:
    """Pinocchio configuration vector from joint values by name (revolute nq = 1, continuous nq = 2)."""
    out = pin.neutral(model)
    for name, val in zip(names, q):
        j = model.joints[model.getJointId(name)]
        if j.nq == 1:
            out[j.idx_q] = val
        else:
            out[j.idx_q : j.idx_q + 2] = [np.cos(val), np.sin(val)]
    return out


@pytest.fixture(scope="module", params=ROBOTS)
def ur(request, erd_urdf_dir):
    path = erd_urdf_dir / request.param
    xml = path.read_text()
    ours = model_from_urdf_string(xml, base_frame="base_link", tip_frame="tool0")
    pm = pin.buildModelFromXML(xml)
    return ours, pm


def test_every_frame_matches_pinocchio(ur):
    ours, pm = ur
    pd = pm.createData()
    rng = np.random.default_rng(11)
    assert ours.n_joints == 6
    for _ in range(25):
        q = rng.uniform(-np.pi, np.pi, 6)
        pin.framesForwardKinematics(pm, pd, pin_q(pm, ours.joint_names, q))
        T_world_base = pd.oMf[pm.getFrameId("base_link")].homogeneous
        T_base_world = se3.inverse(T_world_base)
        ours_T = poe.fk_all(ours, q)
        for name, T in zip(ours.frame_names, ours_T):
            ref = T_base_world @ pd.oMf[pm.getFrameId(name)].homogeneous
            np.testing.assert_allclose(T, ref, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(poe.fk_space(ours.screw_axes, ours.M, q), ours_T[-1], atol=1e-12)
        np.testing.assert_allclose(poe.fk_body(ours.body_axes, ours.M, q), ours_T[-1], atol=1e-12)


def test_jacobians_match_pinocchio_world_and_local(ur):
    ours, pm = ur
    pd = pm.createData()
    rng = np.random.default_rng(12)
    tip = pm.getFrameId("tool0")
    cols = [pm.joints[pm.getJointId(n)].idx_v for n in ours.joint_names]
    for _ in range(25):
        q = rng.uniform(-np.pi, np.pi, 6)
        qp = pin_q(pm, ours.joint_names, q)
        pin.computeJointJacobians(pm, pd, qp)
        pin.updateFramePlacements(pm, pd)
        T_base_world = se3.inverse(pd.oMf[pm.getFrameId("base_link")].homogeneous)
        J_world = to_rbot_order(pin.getFrameJacobian(pm, pd, tip, pin.ReferenceFrame.WORLD))[:, cols]
        J_local = to_rbot_order(pin.getFrameJacobian(pm, pd, tip, pin.ReferenceFrame.LOCAL))[:, cols]
        np.testing.assert_allclose(poe.jacobian_space(ours, q), se3.adjoint(T_base_world) @ J_world, atol=1e-9)
        np.testing.assert_allclose(poe.jacobian_body(ours, q), J_local, atol=1e-9)
        np.testing.assert_allclose(poe.jacobian_body(ours.body_axes, q), J_local, atol=1e-9)
        # computeFrameJacobian (recomputes the kinematics itself) agrees too
        J_frame = to_rbot_order(pin.computeFrameJacobian(pm, pd, qp, tip, pin.ReferenceFrame.LOCAL))[:, cols]
        np.testing.assert_allclose(poe.jacobian_body(ours, q), J_frame, atol=1e-9)


def test_ee_twists_match_pinocchio_frame_velocity(ur):
    ours, pm = ur
    pd = pm.createData()
    rng = np.random.default_rng(13)
    tip = pm.getFrameId("tool0")
    q, qd = rng.uniform(-np.pi, np.pi, 6), rng.normal(size=6)
    v = np.zeros(pm.nv)
    for name, val in zip(ours.joint_names, qd):
        v[pm.joints[pm.getJointId(name)].idx_v] = val
    pin.forwardKinematics(pm, pd, pin_q(pm, ours.joint_names, q), v)
    pin.updateFramePlacements(pm, pd)
    Vb_pin = pin.getFrameVelocity(pm, pd, tip, pin.ReferenceFrame.LOCAL)
    Vs, Vb = poe.ee_twists(ours, q, qd)
    np.testing.assert_allclose(Vb, np.concatenate([Vb_pin.angular, Vb_pin.linear]), atol=1e-9)
    T = poe.fk_all(ours, q)[-1]
    np.testing.assert_allclose(Vs, se3.adjoint(T) @ Vb, atol=1e-12)


def test_batch_equals_one_by_one(erd_urdf_dir):
    ours = model_from_urdf_file(erd_urdf_dir / "ur10_robot.urdf", "base_link", "tool0")
    rng = np.random.default_rng(14)
    Q = rng.uniform(-np.pi, np.pi, (600, 6))  # more than one internal block
    T = poe.fk_all(ours, Q)
    J = poe.jacobian_space(ours, Q)
    Jb = poe.jacobian_body(ours, Q)
    for i in (0, 255, 256, 599):
        np.testing.assert_allclose(T[i], poe.fk_all(ours, Q[i]), atol=1e-15)
        np.testing.assert_allclose(J[i], poe.jacobian_space(ours, Q[i]), atol=1e-15)
        np.testing.assert_allclose(Jb[i], poe.jacobian_body(ours, Q[i]), atol=1e-15)
    assert poe.fk_all(ours, Q.reshape(20, 30, 6)).shape == (20, 30, len(ours.frame_names), 4, 4)


# ---------------------------------------------------------------- modern_robotics' textbook examples
# From the docstrings of modern_robotics.FKinBody / FKinSpace / JacobianBody / JacobianSpace (Lynch & Park,
# Modern Robotics, Examples 4.5 and 5.x): the 3-joint RRP... arm and the 4-joint arm.
MR_M = np.array([[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]], dtype=float)
MR_B = np.array([[0, 0, -1, 2, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0.1]], dtype=float).T
MR_S = np.array([[0, 0, 1, 4, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, -1, -6, 0, -0.1]], dtype=float).T
MR_Q = np.array([np.pi / 2.0, 3, np.pi])
MR_T = np.array([[0, 1, 0, -5], [1, 0, 0, 4], [0, 0, -1, 1.68584073], [0, 0, 0, 1]])


def test_fk_space_and_body_on_modern_robotics_example():
    np.testing.assert_allclose(poe.fk_space(MR_S, MR_M, MR_Q), MR_T, atol=1e-8)  # book's printed numbers
    np.testing.assert_allclose(poe.fk_body(MR_B, MR_M, MR_Q), MR_T, atol=1e-8)
    np.testing.assert_allclose(poe.fk_space(MR_S, MR_M, MR_Q), mr.FKinSpace(MR_M, MR_S, MR_Q), atol=1e-12)
    np.testing.assert_allclose(poe.fk_body(MR_B, MR_M, MR_Q), mr.FKinBody(MR_M, MR_B, MR_Q), atol=1e-12)


def test_jacobians_on_modern_robotics_example():
    S = np.array([[0, 0, 1, 0, 0.2, 0.2], [1, 0, 0, 2, 0, 3], [0, 1, 0, 0, 2, 1], [1, 0, 0, 0.2, 0.3, 0.4]]).T
    B = np.array([[0, 0, 1, 0, 0.2, 0.2], [1, 0, 0, 2, 0, 3], [0, 1, 0, 0, 2, 1], [1, 0, 0, 0.2, 0.3, 0.4]]).T
    q = np.array([0.2, 1.1, 0.1, 1.2])
    Js_book = np.array([[0, 0.98006658, -0.09011564, 0.95749426],
                        [0, 0.19866933, 0.4445544, 0.28487557],
                        [1, 0, 0.89120736, -0.04528405],
                        [0, 1.95218638, -2.21635216, -0.51161537],
                        [0.2, 0.43654132, -2.43712573, 2.77535713],
                        [0.2, 2.96026613, 3.23573065, 2.22512443]])
    Jb_book = np.array([[-0.04528405, 0.99500417, 0, 1],
                        [0.74359313, 0.09304865, 0.36235775, 0],
                        [-0.66709716, 0.03617541, -0.93203909, 0],
                        [2.32586047, 1.66809, 0.56410831, 0.2],
                        [-1.44321167, 2.94561275, 1.43306521, 0.3],
                        [-2.06639565, 1.82881722, -1.58868628, 0.4]])
    np.testing.assert_allclose(poe.jacobian_space(S, q), Js_book, atol=1e-7)
    np.testing.assert_allclose(poe.jacobian_body(B, q), Jb_book, atol=1e-7)
    np.testing.assert_allclose(poe.jacobian_space(S, q), mr.JacobianSpace(S, q), atol=1e-12)
    np.testing.assert_allclose(poe.jacobian_body(B, q), mr.JacobianBody(B, q), atol=1e-12)


def test_prismatic_joint_against_modern_robotics():
    """An RPR arm: revolute, prismatic (pure translation screw [0; v]), revolute."""
    S = np.array([[0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [0, 1, 0, -0.5, 0, 1.0]], dtype=float).T
    M = np.eye(4)
    M[:3, 3] = [1.0, 0.0, 0.5]
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(-2, 2, 3)
        np.testing.assert_allclose(poe.fk_space(S, M, q), mr.FKinSpace(M, S, q), atol=1e-12)
        np.testing.assert_allclose(poe.jacobian_space(S, q), mr.JacobianSpace(S, q), atol=1e-12)
