"""The compiled FK/Jacobian loops (rbot_kinematics._kernels) and their numpy twins give the same answers."""
from __future__ import annotations

import numpy as np
import pytest

from rbot_kinematics import _kernels, poe
from rbot_kinematics.errors import JointError
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import data_path
from rbot_kinematics.urdf import model_from_urdf_file

pytest.importorskip("numba")  # without numba only the numpy twins exist, and the other tests run them

CHAIN_KERNELS = ("chain_fk", "chain_poses", "chain_jacobian", "chain_jacobian_body")


@pytest.fixture(scope="module", params=["ur5e-yaml", "ur5e-urdf", "ur10-sub"])
def model(request, erd_urdf_dir):
    if request.param == "ur5e-yaml":
        return load_model("ur5e")
    if request.param == "ur5e-urdf":
        return model_from_urdf_file(data_path("ur5e.urdf"))
    return model_from_urdf_file(erd_urdf_dir / "ur10_robot.urdf", "world", "ee_link").subchain("shoulder_link")


def _numpy(monkeypatch):
    for name in CHAIN_KERNELS:
        monkeypatch.setattr(_kernels, name, None)


def test_chain_kernels_are_compiled():
    assert all(getattr(_kernels, name) is not None for name in CHAIN_KERNELS + ("tree_fk", "tree_local", "tree_poses"))


def test_fk_and_jacobians_match_the_numpy_twins(model, monkeypatch):
    rng = np.random.default_rng(12)
    q1 = rng.uniform(-np.pi, np.pi, model.n_joints)
    qs = rng.uniform(-np.pi, np.pi, (3, 700, model.n_joints))  # > one numpy block of 256
    qd = rng.normal(size=model.n_joints)
    def every():
        return [poe.fk_all(model, q1), poe.fk_all(model, qs), poe.jacobian_space(model, q1),
                poe.jacobian_space(model, qs), poe.jacobian_body(model, q1), poe.jacobian_body(model, qs),
                poe.ee_twists(model, q1, qd)[1], *poe.poses_all(model, q1), *poe.poses_all(model, qs)]

    got = every()
    _numpy(monkeypatch)
    ref = every()
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)


@pytest.mark.parametrize("compiled", [True, False])
def test_bad_joint_values_raise_on_both_paths(compiled, monkeypatch):
    model = load_model("ur5e")
    if not compiled:
        _numpy(monkeypatch)
    for fn in (poe.fk_all, poe.poses_all, poe.jacobian_space, poe.jacobian_body):
        with pytest.raises(JointError, match="n = 6"):
            fn(model, np.zeros(5))
        with pytest.raises(JointError, match="NaN or inf"):
            fn(model, [0, 0, np.nan, 0, 0, 0])
        with pytest.raises(JointError, match="NaN or inf"):
            fn(model, np.r_[np.zeros((4, 6)), [[0, 0, 0, 0, 0, np.inf]]])


def test_compiled_quaternions_match_the_numpy_twin_on_half_turns_and_random_rotations():
    """Shepperd's row choice and the sign rule (w > 0; at w = 0 the first non-zero of x, y, z positive) of the
    compiled loop are those of rotations.quaternion_from_matrix, held to scipy in tests/geometry."""
    from scipy.spatial.transform import Rotation

    from rbot_geometry import rotations

    half_turns = [np.diag(d) for d in ([1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    axes = np.array([[1, 1, 0], [0, -1, 1], [-1, 0, 1], [1, -1, 1]]) / np.sqrt([[2], [2], [2], [3]])
    half_turns += list(Rotation.from_rotvec(np.pi * axes).as_matrix())
    R = np.array([np.eye(3), *half_turns, *Rotation.random(2000, random_state=4).as_matrix()])
    T = np.zeros((len(R), 4, 4))
    T[:, :3, :3], T[:, 3, 3] = R, 1.0
    got = np.empty((len(R), 4))
    for t, out in zip(T, got):
        _kernels._shepperd(t, out)
    np.testing.assert_allclose(got, rotations.quaternion_from_matrix(R), atol=1e-15, rtol=0)


def test_importing_the_package_does_not_import_numba():
    """numba is imported at the first compiled call, so rbot_msgs_py.geometry and --help do not pay for it."""
    import subprocess
    import sys

    code = ("import sys, rbot_kinematics, rbot_kinematics.tree, rbot_msgs_py.geometry; "
            "assert 'numba' not in sys.modules, 'numba imported'; "
            "rbot_kinematics.fk_all(rbot_kinematics.load_model('ur5e'), [0.0] * 6); "
            "assert 'numba' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
