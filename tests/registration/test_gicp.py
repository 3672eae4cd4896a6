"""GICP (rbot_registration.gicp, ``IcpSettings(method="gicp")``) against what we did not write: finite differences
of its own cost, small_gicp's and Open3D's GICP on the same frames, a brute-force inverse, and the compiled
loops against their numpy twins.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from rbot_registration import _gicp_kernels, gicp
from rbot_registration.accuracy import angle_mm
from rbot_registration.errors import RegistrationError
from rbot_registration.icp import IcpSettings, icp, prepare_target

GATE = 0.03


def _hat(xi):
    X = np.zeros((4, 4))
    X[:3, :3] = [[0, -xi[2], xi[1]], [xi[2], 0, -xi[0]], [-xi[1], xi[0], 0]]
    X[:3, 3] = xi[3:]
    return X


def _sheet(n=3000, seed=0):
    """A wavy sheet with a bump, and a rotated, shifted, noisy half of it as the source."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.2, 0.2, size=(n, 2))
    z = 0.02 * np.sin(12 * xy[:, 0]) * np.cos(9 * xy[:, 1]) + 0.05 * np.exp(-40 * (xy ** 2).sum(axis=1))
    target = np.column_stack([xy, 1.0 + z])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix()
    T[:3, 3] = [0.004, -0.003, 0.002]
    src = (target[::2] - T[:3, 3]) @ T[:3, :3] + rng.normal(0, 2e-4, (n // 2, 3))  # T maps src onto target
    return src, target, T


def _matches(src, target, T):
    settings = IcpSettings(method="gicp", max_correspondence_distance=GATE, normal_k=20)
    tgt = prepare_target(target, settings=settings)
    P = src @ T[:3, :3].T + T[:3, 3]
    return P, gicp.GicpMatcher(src, tgt, settings).match(P, T), settings


def _cost(P, m, xi, c):
    """½ Σ eᵢ(ξ)ᵀ Mᵢ eᵢ(ξ), the matches' points moved by exp(ξ^) about ``c`` (M held, as the step holds it)."""
    U = expm(_hat(xi))
    p = (P[m.sel] - c) @ U[:3, :3].T + U[:3, 3] + c
    e = p - (P[m.sel] - m.e)  # the matched target points are P - e
    return 0.5 * np.einsum("ni,nij,nj->", e, gicp._full(m.M), e)


def test_gradient_and_hessian_against_finite_differences_of_the_cost():
    src, target, T = _sheet()
    T_off = expm(_hat(np.array([0.004, -0.003, 0.002, 0.002, 0.001, -0.002]))) @ T
    P, m, _ = _matches(src, target, T_off)
    c = P[m.sel].mean(axis=0)
    H, g, _ = gicp._system(P, m, None, c, False)
    h = 1e-6
    g_fd = np.array([(_cost(P, m, h * d, c) - _cost(P, m, -h * d, c)) / (2 * h) for d in np.eye(6)])
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-9 * np.abs(g).max())
    # Gauss-Newton's H is the cost's Hessian where the residuals vanish: move each match's target onto its point
    m0 = m._replace(e=np.zeros_like(m.e))
    H0, _, _ = gicp._system(P, m0, None, c, False)
    step = 1e-4
    H_fd = np.empty((6, 6))
    for a, da in enumerate(np.eye(6)):
        for b, db in enumerate(np.eye(6)):
            H_fd[a, b] = (_cost(P, m0, step * (da + db), c) - _cost(P, m0, step * (da - db), c)
                          - _cost(P, m0, step * (db - da), c) + _cost(P, m0, -step * (da + db), c)) / (4 * step ** 2)
    np.testing.assert_allclose(H0, H_fd, rtol=1e-5, atol=1e-6 * np.abs(H0).max())
    np.testing.assert_allclose(H, H0)  # H does not depend on the residuals


def test_information_is_the_inverse_of_the_combined_plane_covariances():
    src, target, T = _sheet()
    P, m, settings = _matches(src, target, T)
    tgt_normals = prepare_target(target, settings=settings).normals[m.feature]
    src_normals = gicp.estimate_normals(src, k=20, viewpoint=None)[m.sel] @ T[:3, :3].T
    C = gicp.plane_covariance(tgt_normals) + gicp.plane_covariance(src_normals)
    for i in range(0, m.sel.size, 97):
        # eigenvalues (1, 1, 1e-3) about the normal, as small_gicp and Open3D regularise
        np.testing.assert_allclose(np.linalg.eigvalsh(gicp.plane_covariance(tgt_normals[i:i + 1])[0]),
                                   [1e-3, 1.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(gicp._full(m.M[i:i + 1])[0] @ C[i], np.eye(3), atol=1e-9)
        assert m.r[i] ** 2 == pytest.approx(m.e[i] @ np.linalg.solve(C[i], m.e[i]), rel=1e-9)


def test_numpy_twins_give_the_compiled_answer(monkeypatch):
    if _gicp_kernels.gicp_terms is None:
        pytest.skip("numba is not installed: only the numpy twins exist")
    src, target, T = _sheet()
    init = expm(_hat(np.array([0.01, 0.0, -0.01, 0.005, 0.0, 0.0]))) @ T
    settings = IcpSettings(method="gicp", max_correspondence_distance=GATE, normal_k=20)
    compiled = icp(src, target, settings, init)
    monkeypatch.setattr(_gicp_kernels, "gicp_terms", None)
    monkeypatch.setattr(_gicp_kernels, "gicp_system", None)
    monkeypatch.setattr(_gicp_kernels, "gicp_terms_serial", None)
    monkeypatch.setattr(_gicp_kernels, "gicp_system_serial", None)
    twin = icp(src, target, settings, init)
    np.testing.assert_allclose(twin.T_target_source, compiled.T_target_source, atol=1e-10)
    np.testing.assert_allclose(twin.covariance, compiled.covariance, rtol=1e-6, atol=1e-18)
    np.testing.assert_allclose(twin.hessian, compiled.hessian, rtol=1e-8)


def test_recovers_the_transform_with_every_result_field():
    src, target, T = _sheet()
    init = expm(_hat(np.array([0.03, -0.02, 0.02, 0.01, -0.01, 0.005]))) @ T
    r = icp(src, target, IcpSettings(method="gicp", max_correspondence_distance=GATE, normal_k=20), init)
    deg, mm = angle_mm(r.T_target_source @ np.linalg.inv(T))
    assert deg < 0.02 and mm < 0.05, (deg, mm)
    assert r.converged and r.fitness > 0.99 and r.num_inliers == round(r.fitness * src.shape[0])
    assert r.inlier_rmse < 1e-3 and not r.degeneracy.unconstrained
    assert r.covariance.shape == (6, 6) and np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert r.degeneracy.basis.startswith("plane-to-plane")


def test_a_flat_plane_is_reported_degenerate():
    rng = np.random.default_rng(1)
    plane = np.column_stack([rng.uniform(-0.2, 0.2, (2000, 2)), np.ones(2000)])
    r = icp(plane[::2] + [0, 0, 0.002], plane, IcpSettings(method="gicp", max_correspondence_distance=GATE))
    assert r.degeneracy.unconstrained
    assert abs(r.T_target_source[2, 3] + 0.002) < 1e-4  # the constrained motion is found


@pytest.mark.parametrize("bad", [{"noise_model": "kinect_v1"}, {"bidirectional": True}])
def test_settings_gicp_refuses_point_to_plane_only_options(bad):
    with pytest.raises(RegistrationError):
        IcpSettings(method="gicp", **bad)


def test_gicp_needs_a_point_cloud_target():
    from rbot_registration.closest import TriangleMesh

    mesh = TriangleMesh(np.array([[0, 0, 1.0], [1, 0, 1], [0, 1, 1]]), np.array([[0, 1, 2]]))
    with pytest.raises(RegistrationError, match="point cloud target"):
        icp(np.array([[0.1, 0.1, 1.0]] * 10), mesh, IcpSettings(method="gicp"))


def _rendered_pairs(count):
    from rbot_sim.depth_camera import frame_rng
    from rbot_sim.sim_depth import SimulatedDepth

    sim = SimulatedDepth(seed=21, decimation=4)
    frames = []
    for k in range(count + 1):
        T = sim.path.at(0.66 * k)
        xyz = sim.camera.render(T, frame_rng(sim.seed, k)).points.reshape(-1, 3).astype(np.float64)
        frames.append((xyz[np.isfinite(xyz).all(axis=1)], T))
    return frames


@pytest.mark.slow
def test_agrees_with_small_gicp_and_open3d_gicp_on_rendered_scan_pairs():
    """Frame k+1 onto frame k of the simulated depth camera, from the truth moved by ~3°/3 cm: the same estimator
    as small_gicp's GICP (20 neighbours, ε = 1e-3, the same gate), so the same minimum within rounding of the
    covariances; Open3D's stops by its relative criteria, so it is held to a looser bound."""
    import open3d as o3d
    import small_gicp

    reg = o3d.pipelines.registration
    frames = _rendered_pairs(4)
    for k in range(4):
        (a, Ta), (b, Tb) = frames[k], frames[k + 1]
        T_true = np.linalg.inv(Ta) @ Tb
        init = expm(_hat(np.radians(3.0) * np.array([1, -2, 2, 0, 0, 0]) / 3 + [0, 0, 0, 0.02, -0.02, 0.01])) @ T_true
        settings = IcpSettings(method="gicp", max_correspondence_distance=GATE, max_iterations=100, normal_k=20,
                               transform_epsilon=1e-9, tolerance=0.0)
        ours = icp(b, a, settings, init).T_target_source
        tg, sr = small_gicp.PointCloud(a), small_gicp.PointCloud(b)
        for cloud in (tg, sr):
            small_gicp.estimate_normals_covariances(cloud, num_neighbors=20)
        sg = small_gicp.align(tg, sr, small_gicp.KdTree(tg), init_T_target_source=init, registration_type="GICP",
                              max_correspondence_distance=GATE, max_iterations=100, rotation_epsilon=1e-9,
                              translation_epsilon=1e-9).T_target_source
        ot, os_ = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x)) for x in (a, b))
        for cloud in (ot, os_):
            cloud.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(20))
        o3 = np.asarray(reg.registration_generalized_icp(os_, ot, GATE, init,
                                                         reg.TransformationEstimationForGeneralizedICP(),
                                                         reg.ICPConvergenceCriteria(1e-12, 1e-12, 100)).transformation)
        deg, mm = angle_mm(ours @ np.linalg.inv(sg))
        assert deg < 0.005 and mm < 0.05, (k, deg, mm)
        deg, mm = angle_mm(ours @ np.linalg.inv(o3))
        assert deg < 0.1 and mm < 1.0, (k, deg, mm)
        deg, mm = angle_mm(ours @ np.linalg.inv(T_true))
        assert deg < 0.1 and mm < 1.0, (k, deg, mm)


@pytest.mark.slow
def test_converges_on_the_kinect_pair_where_open3ds_gicp_diverges():
    """kinect_seq_1 onto kinect_seq_0 at full resolution, 5 cm, from identity: Open3D 0.18's GICP returns a NaN
    transform here; ours must give a finite, converged answer that agrees with small_gicp's GICP."""
    os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")
    import open3d as o3d
    import small_gicp

    from rbot_msgs_py.data import data_file
    from rbot_msgs_py.files import read_points, structured_to_xyz

    a, b = (structured_to_xyz(read_points(data_file(f"kinect_seq_{i}.pcd")))[0] for i in (0, 1))
    reg = o3d.pipelines.registration
    ot, os_ = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x)) for x in (a, b))
    for cloud in (ot, os_):
        cloud.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(20))
    o3 = np.asarray(reg.registration_generalized_icp(os_, ot, 0.05, np.eye(4),
                                                     reg.TransformationEstimationForGeneralizedICP(),
                                                     reg.ICPConvergenceCriteria(1e-9, 1e-9, 50)).transformation)
    # Ours is held to small_gicp whatever Open3D does; Open3D's answer (NaN with 0.18) is only reported.
    r = icp(b, a, IcpSettings(method="gicp", max_correspondence_distance=0.05, normal_k=20))
    assert np.isfinite(r.T_target_source).all() and r.converged and r.fitness > 0.99, (r.stop_reason, o3)
    tg, sr = small_gicp.PointCloud(a), small_gicp.PointCloud(b)
    for cloud in (tg, sr):
        small_gicp.estimate_normals_covariances(cloud, num_neighbors=20)
    sg = small_gicp.align(tg, sr, small_gicp.KdTree(tg), registration_type="GICP", max_correspondence_distance=0.05,
                          max_iterations=50, rotation_epsilon=1e-9, translation_epsilon=1e-9).T_target_source
    deg, mm = angle_mm(r.T_target_source @ np.linalg.inv(sg))
    assert deg < 0.01 and mm < 0.1, (deg, mm)
