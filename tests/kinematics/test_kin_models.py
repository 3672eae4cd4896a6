"""Robot models: the shipped UR5e (YAML vs URDF vs published DH), the URDF importer's refusals, sub-chains."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rbot_geometry import se3
from rbot_kinematics import poe
from rbot_kinematics.errors import JointError, ModelError, UrdfError
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import data_path
from rbot_kinematics.urdf import model_from_urdf_file, model_from_urdf_string

UR5E_FRAMES = ("base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
               "wrist_3_link", "tool0")
UR5E_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")
# The UR5e's published DH parameters (Universal Robots): d, a, alpha.
UR5E_DH = [(0.1625, 0.0, np.pi / 2), (0.0, -0.425, 0.0), (0.0, -0.3922, 0.0), (0.1333, 0.0, np.pi / 2),
           (0.0997, 0.0, -np.pi / 2), (0.0996, 0.0, 0.0)]


def dh_fk(q: np.ndarray) -> np.ndarray:
    """Standard Denavit-Hartenberg product, with ur_description's base_link = DH base turned by π about z."""
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    for (d, a, al), th in zip(UR5E_DH, q):
        ct, st_, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st_ * ca, st_ * sa, a * ct], [st_, ct * ca, -ct * sa, a * st_],
                          [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def yaml_model():
    return load_model("ur5e")


@pytest.fixture(scope="module")
def urdf_model():
    return model_from_urdf_file(data_path("ur5e.urdf"))


def test_shipped_ur5e_names(yaml_model, urdf_model):
    for m in (yaml_model, urdf_model):
        assert m.frame_names == UR5E_FRAMES
        assert m.joint_names == UR5E_JOINTS
        assert m.base_frame == "base_link" and m.tip_frame == "tool0"
        assert m.joint_types == ("revolute",) * 6
        assert m.link_frames_home.shape == (8, 4, 4) and m.screw_axes.shape == (6, 6)


def test_yaml_ur5e_equals_urdf_import(yaml_model, urdf_model):
    np.testing.assert_allclose(yaml_model.screw_axes, urdf_model.screw_axes, atol=1e-12)
    np.testing.assert_allclose(yaml_model.link_frames_home, urdf_model.link_frames_home, atol=1e-12)
    np.testing.assert_allclose(yaml_model.M, urdf_model.M, atol=1e-12)
    assert yaml_model.frame_joint_count == urdf_model.frame_joint_count
    np.testing.assert_array_equal(yaml_model.lower, urdf_model.lower)
    np.testing.assert_array_equal(yaml_model.upper, urdf_model.upper)
    np.testing.assert_array_equal(yaml_model.velocity, urdf_model.velocity)
    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, (50, 6))
    np.testing.assert_allclose(poe.fk_all(yaml_model, Q), poe.fk_all(urdf_model, Q), atol=1e-12)


def test_ur5e_tool0_matches_published_dh(yaml_model):
    rng = np.random.default_rng(1)
    for q in rng.uniform(-np.pi, np.pi, (50, 6)):
        np.testing.assert_allclose(poe.fk_all(yaml_model, q)[-1], dh_fk(q), atol=1e-12)


def test_ur5e_urdf_matches_pinocchio_on_our_file(urdf_model):
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromXML(data_path("ur5e.urdf").read_text())
    pd = pm.createData()
    q = np.array([0.3, -1.2, 0.8, -0.4, 1.9, -2.5])
    pin.framesForwardKinematics(pm, pd, q)
    for name, T in zip(urdf_model.frame_names, poe.fk_all(urdf_model, q)):
        np.testing.assert_allclose(T, pd.oMf[pm.getFrameId(name)].homogeneous, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, 6, elements=st.floats(-np.pi, np.pi)), arrays(np.float64, 6, elements=st.floats(-1, 1)))
def test_jacobians_against_finite_differences(q, dq):
    """[V_s] = Ṫ T⁻¹ and [V_b] = T⁻¹ Ṫ (RBOT101 eqs. 5.7.9, 5.7.11) by central differences along q̇ = dq."""
    model = load_model("ur5e")
    h = 1e-6
    Tp, Tm, T = poe.fk_all(model, q + h * dq)[-1], poe.fk_all(model, q - h * dq)[-1], poe.fk_all(model, q)[-1]
    Tdot = (Tp - Tm) / (2 * h)
    Vs_fd = se3.vee(Tdot @ se3.inverse(T))
    Vb_fd = se3.vee(se3.inverse(T) @ Tdot)
    np.testing.assert_allclose(poe.jacobian_space(model, q) @ dq, Vs_fd, atol=1e-7)
    np.testing.assert_allclose(poe.jacobian_body(model, q) @ dq, Vb_fd, atol=1e-7)
    Vs, Vb = poe.ee_twists(model, q, dq)
    np.testing.assert_allclose(Vs, Vs_fd, atol=1e-7)
    np.testing.assert_allclose(Vb, Vb_fd, atol=1e-7)


def test_manipulability_is_zero_at_a_wrist_singularity_and_matches_det(yaml_model):
    J = poe.jacobian_space(yaml_model, np.array([0.1, -1.0, 1.2, 0.3, 0.0, 0.4]))  # q5 = 0: wrist singular
    assert poe.manipulability(J) < 1e-12
    J = poe.jacobian_body(yaml_model, np.array([0.1, -1.0, 1.2, 0.3, 1.0, 0.4]))
    np.testing.assert_allclose(poe.manipulability(J), np.sqrt(np.linalg.det(J @ J.T)), rtol=1e-9)


def test_subchain_and_prefix(yaml_model):
    rng = np.random.default_rng(2)
    q = rng.uniform(-3, 3, 6)
    full = poe.fk_all(yaml_model, q)
    sub = yaml_model.subchain("upper_arm_link", "wrist_2_link")
    assert sub.joint_names == UR5E_JOINTS[2:5]
    i, j = UR5E_FRAMES.index("upper_arm_link"), UR5E_FRAMES.index("wrist_2_link")
    expected = se3.inverse(full[i]) @ full[i : j + 1]
    np.testing.assert_allclose(poe.fk_all(sub, q[2:5]), expected, atol=1e-12)
    p = yaml_model.with_prefix("left_")
    assert p.frame_names[0] == "left_base_link" and p.tip_frame == "left_tool0"
    assert p.joint_names[0] == "left_shoulder_pan_joint"
    np.testing.assert_array_equal(poe.fk_all(p, q), full)


def test_model_is_immutable_and_never_aliases_inputs(yaml_model):
    with pytest.raises(ValueError):
        yaml_model.screw_axes[0, 0] = 2.0
    with pytest.raises(AttributeError):
        yaml_model.name = "other"
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    q0 = q.copy()
    poe.fk_all(yaml_model, q)
    poe.ee_twists(yaml_model, q, q)
    np.testing.assert_array_equal(q, q0)


def test_joint_errors(yaml_model):
    with pytest.raises(JointError, match=r"n = 6 joints, got \(5,\)"):
        poe.fk_all(yaml_model, np.zeros(5))
    with pytest.raises(JointError, match="NaN"):
        poe.jacobian_space(yaml_model, [0, 0, np.nan, 0, 0, 0])


def test_load_model_errors(tmp_path):
    with pytest.raises(ModelError, match="expected 'ur5e'"):
        load_model("ur7")
    with pytest.raises(ModelError, match="cannot read"):
        load_model(str(tmp_path / "nope.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\njoints:\n  - {name: j, type: helical, axis: [0, 0, 1]}\nframes: [{name: b}]\n")
    with pytest.raises(ModelError, match="type must be one of"):
        load_model(str(bad))
    with pytest.raises(ModelError, match="frame 'nowhere' is not in model"):
        load_model("ur5e", tip="nowhere")


# ---------------------------------------------------------------- URDF importer refusals
CHAIN = """<robot name="t">
  <link name="a"/><link name="b"/><link name="c"/>{extra_links}
  <joint name="j1" type="{j1type}"><parent link="a"/><child link="b"/><origin xyz="0 0 1"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="1 0 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="1 0 0"/><limit lower="-0.5" upper="0.5" velocity="0.2" effort="1"/></joint>{extra_joints}
</robot>"""


def urdf(j1type="revolute", extra_links="", extra_joints=""):
    return CHAIN.format(j1type=j1type, extra_links=extra_links, extra_joints=extra_joints)


def test_urdf_small_chain_revolute_and_prismatic():
    m = model_from_urdf_string(urdf())
    assert m.joint_types == ("revolute", "prismatic") and m.frame_names == ("a", "b", "c")
    np.testing.assert_allclose(m.screw_axes[:, 0], [0, 0, 1, 0, 0, 0], atol=1e-15)  # axis through the origin
    np.testing.assert_allclose(m.screw_axes[:, 1], [0, 0, 0, 0, 0, -1], atol=1e-15)  # x of a frame pitched by π/2
    np.testing.assert_array_equal(m.lower, [-np.inf, -0.5])
    T = poe.fk_all(m, [np.pi / 2, 0.25])[-1]
    np.testing.assert_allclose(T[:3, 3], [0, 1, 1 - 0.25], atol=1e-12)


def test_urdf_continuous_unnormalised_axis_against_pinocchio():
    """A continuous joint with a non-unit, oblique axis, then a prismatic joint: frames agree with pinocchio."""
    pin = pytest.importorskip("pinocchio")
    xml = urdf(j1type="continuous").replace('<axis xyz="0 0 1"/>', '<axis xyz="0 2 2"/>', 1)
    m = model_from_urdf_string(xml)
    assert m.joint_types == ("revolute", "prismatic")
    assert m.lower[0] == -np.inf and m.upper[0] == np.inf
    pm = pin.buildModelFromXML(xml)
    pd = pm.createData()
    rng = np.random.default_rng(4)
    for _ in range(10):
        q = rng.uniform(-3, 3, 2)
        qp = pin.neutral(pm)
        j1 = pm.joints[pm.getJointId("j1")]
        j2 = pm.joints[pm.getJointId("j2")]
        qp[j1.idx_q : j1.idx_q + 2] = [np.cos(q[0]), np.sin(q[0])]  # continuous joints are (cos, sin) in pinocchio
        qp[j2.idx_q] = q[1]
        pin.framesForwardKinematics(pm, pd, qp)
        for name, T in zip(m.frame_names, poe.fk_all(m, q)):
            np.testing.assert_allclose(T, pd.oMf[pm.getFrameId(name)].homogeneous, atol=1e-12)


def test_urdf_rejects_floating_joint():
    with pytest.raises(UrdfError, match="'j1' is floating"):
        model_from_urdf_string(urdf(j1type="floating"))


def test_urdf_rejects_branching_without_tip_but_accepts_a_tip():
    xml = urdf(extra_links='<link name="d"/>',
               extra_joints='<joint name="j3" type="fixed"><parent link="b"/><child link="d"/></joint>')
    with pytest.raises(UrdfError, match="branches at link 'b'.*give tip_frame"):
        model_from_urdf_string(xml)
    assert model_from_urdf_string(xml, tip_frame="d").frame_names == ("a", "b", "d")


def test_urdf_rejects_missing_frames():
    with pytest.raises(UrdfError, match="tip frame 'tool9' is not a link"):
        model_from_urdf_string(urdf(), tip_frame="tool9")
    with pytest.raises(UrdfError, match="base frame 'zz' is not a link"):
        model_from_urdf_string(urdf(), base_frame="zz")
    with pytest.raises(UrdfError, match="not below base frame"):
        model_from_urdf_string(urdf(), base_frame="c", tip_frame="a")
    with pytest.raises(UrdfError, match="refers to link 'ghost'"):
        model_from_urdf_string(urdf(extra_joints='<joint name="x" type="fixed"><parent link="c"/>'
                                         '<child link="ghost"/></joint>'))


def test_urdf_refuses_entity_expansion():
    bomb = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol">'
            '<!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">'
            '<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>\n'
            '<robot name="&lol3;"><link name="a"/></robot>')
    with pytest.raises(UrdfError, match="unsafe XML"):
        model_from_urdf_string(bomb)
    external = '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]><robot name="&x;"/>'
    with pytest.raises(UrdfError, match="unsafe XML"):
        model_from_urdf_string(external)


def test_urdf_not_xml_or_not_robot():
    with pytest.raises(UrdfError, match="not well-formed"):
        model_from_urdf_string("<robot>")
    with pytest.raises(UrdfError, match="root element must be <robot>"):
        model_from_urdf_string("<sdf/>")


def test_model_does_not_import_the_urdf_importer():
    """The URDF importer depends on the model, never the reverse (no model <-> urdf cycle)."""
    import ast
    import inspect

    from rbot_kinematics import model

    tree = ast.parse(inspect.getsource(model))
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not {m for m in imported if m.split(".")[-1] in ("urdf", "tree", "loader")}, imported
