"""Bidirectional point-to-plane ICP (``IcpSettings(bidirectional=True)``, rbot_registration.both_ways): the reverse
rows' Jacobian against finite differences, the swap symmetry it exists for (on real Kinect frames), a known answer,
and the inputs it refuses."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rbot_geometry import se3
from rbot_msgs_py.files import read_points, structured_to_xyz
from rbot_registration.accuracy import angle_mm, forward_backward_error
from rbot_registration.both_ways import combined
from rbot_registration.closest import TriangleMesh
from rbot_registration.errors import RegistrationError
from rbot_registration.icp import IcpSettings, icp, prepare_target
from rbot_registration.matching import Matches
from rbot_registration.preprocess import voxel_downsample

BOTH = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05, max_iterations=60,
                   transform_epsilon=1e-10, tolerance=0.0, bidirectional=True)


def _rigid(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_reverse_rows_are_the_derivative_of_their_residual():
    """A reverse match (target point q, source point p, source normal n) has residual b·(Tp − q), b = R n; its row
    in ``combined`` must be d/dξ of that residual under T ← exp(ξ^) T, here by central differences."""
    rng = np.random.default_rng(4)
    n = 5
    T = _rigid([0.3, -0.2, 0.5], [0.1, 0.2, -0.3])
    q, p = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    ns = rng.normal(size=(n, 3))
    ns /= np.linalg.norm(ns, axis=1, keepdims=True)
    Ti = se3.inverse(T)
    x = q @ Ti[:3, :3].T + Ti[:3, 3]  # T⁻¹ q, the reverse way's moved point
    rows = np.empty((9, n))
    rows[3:6], rows[6:] = ns.T, p.T
    reverse = Matches(None, np.arange(n), np.zeros(n), rows=rows, pT=x.T.copy(), r=np.einsum("ij,ij->i", ns, x - p))
    forward = Matches(None, np.zeros(0, int), np.zeros(0), rows=np.empty((9, 0)), pT=np.empty((3, 0)), r=np.zeros(0))
    m = combined(forward, reverse, T, q, 2 * n)

    def residual(xi):
        U = se3.exp(xi) @ T
        return np.einsum("ij,ij->i", ns @ U[:3, :3].T, p @ U[:3, :3].T + U[:3, 3] - q)

    np.testing.assert_allclose(m.r, residual(np.zeros(6)), atol=1e-12)
    h = 1e-6
    numeric = np.stack([(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(6)])  # (6, n)
    J = np.vstack([np.cross(m.pT.T, m.rows[3:6].T).T, m.rows[3:6]])  # the solvers' [p × n; n] rows
    np.testing.assert_allclose(J, numeric, atol=1e-7)


@pytest.fixture(scope="module")
def kinect_pair(data_dir):
    clouds = [voxel_downsample(structured_to_xyz(read_points(data_dir / f"kinect_seq_{i}.pcd"))[0], 0.005)
              for i in (0, 1)]
    return [prepare_target(c, settings=BOTH) for c in clouds]


def test_swapping_the_clouds_gives_the_inverse_on_real_frames(kinect_pair):
    """The point of both ways: T_0←1 and T_1←0 from two calls are each other's inverse (to the stopping test),
    where one-way point-to-plane on the same frames, normals and gate is off by far more."""
    a, b = kinect_pair
    fb = forward_backward_error(icp(a, b, BOTH).T_target_source, icp(b, a, BOTH).T_target_source)
    assert fb[0] < 1e-5 and fb[1] < 1e-4, fb  # degrees, mm
    one = IcpSettings(**{**BOTH.__dict__, "bidirectional": False})
    fb_one = forward_backward_error(icp(a.points, b, one).T_target_source, icp(b.points, a, one).T_target_source)
    assert fb_one[0] > 100 * fb[0] and fb_one[1] > 100 * fb[1], (fb_one, fb)


def test_recovers_a_known_transform_between_two_samplings_of_a_scene():
    """Separate planar patches (point-to-plane is exact on planes whatever the sampling) sampled twice,
    independently, the second moved by a known T: from 3° and 3 cm off, the truth to 1e-6."""
    rng = np.random.default_rng(8)
    normals = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [1, -1, 0.5]], float)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centres = np.array([[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5], [-0.5, -0.5, 0.3], [0.4, 0.4, -0.4]])

    def sample(k):
        pts, nrm = [], []
        for c, nv in zip(centres, normals):
            u = np.cross(nv, [0.3, 0.5, 0.8])
            u /= np.linalg.norm(u)
            v = np.cross(nv, u)
            st = rng.uniform(-0.15, 0.15, size=(k, 2))
            pts.append(c + st[:, :1] * u + st[:, 1:] * v)
            nrm.append(np.tile(nv, (k, 1)))
        return np.vstack(pts), np.vstack(nrm)

    T_true = _rigid([0.02, -0.03, 0.01], [0.01, 0.02, -0.015])
    tp, tn = sample(800)
    sp, sn = sample(700)
    Ti = se3.inverse(T_true)
    source = prepare_target(sp @ Ti[:3, :3].T + Ti[:3, 3], sn @ Ti[:3, :3].T, BOTH)
    start = _rigid(np.radians(3) * np.array([1.0, 2.0, -2.0]) / 3, [0.02, -0.02, 0.01]) @ T_true  # 3°, 3 cm off
    res = icp(source, prepare_target(tp, tn, BOTH), BOTH, init=start)
    deg, mm = angle_mm(np.asarray(res.T_target_source) @ Ti)
    assert res.converged and deg < 1e-6 and mm < 1e-6, (deg, mm)
    assert math.isclose(res.fitness, 1.0) and res.num_inliers == 800 * 5 + 700 * 5


def test_refuses_what_it_cannot_do():
    pts = np.random.default_rng(1).normal(size=(200, 3))
    with pytest.raises(RegistrationError, match="bidirectional matches point-to-plane"):
        IcpSettings(bidirectional=True)
    with pytest.raises(RegistrationError, match="bidirectional must be True or False"):
        IcpSettings(method="point_to_plane", bidirectional=1)
    mesh = TriangleMesh(np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(RegistrationError, match="point cloud target"):
        icp(pts, prepare_target(mesh), BOTH)
    with pytest.raises(RegistrationError, match="source's normals"):
        icp(prepare_target(pts), prepare_target(pts, settings=BOTH), BOTH)
    with pytest.raises(RegistrationError, match="a Target source"):
        icp(prepare_target(pts, settings=BOTH), prepare_target(pts, settings=BOTH),
            IcpSettings(method="point_to_plane"))
