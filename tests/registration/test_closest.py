"""Closest-point operators against brute force, scipy optimisation, Open3D's RaycastingScene and analytic distances."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from rbot_registration.closest import SegmentSet, TriangleMesh, closest_point_on_segments, closest_point_on_triangle
from rbot_registration.closest_analytic import (
    Cylinder,
    ImplicitSurface,
    Plane,
    Sphere,
    closest_point_on_curve,
    closest_point_on_surface,
)
from rbot_registration.errors import EmptyInputError, MismatchedPointsError, NonFiniteError, RegistrationError


def _brute_segments(q, a, b):
    p = closest_point_on_segments(q[:, None], a[None], b[None])
    d = np.linalg.norm(p - q[:, None], axis=2)
    return d.min(1)


def _brute_triangles(q, a, b, c):
    p = closest_point_on_triangle(q[:, None], a[None], b[None], c[None])
    d = np.linalg.norm(p - q[:, None], axis=2)
    return d.min(1)


# ------------------------------------------------------------------------------------------------ segments
def test_segment_closed_form_against_scipy_bounded_minimisation():
    rng = np.random.default_rng(1)
    q, a, b = rng.normal(size=(3, 200, 3))
    p = closest_point_on_segments(q, a, b)
    for i in range(0, 200, 10):
        ref = minimize(lambda u: np.sum((a[i] + u[0] * (b[i] - a[i]) - q[i]) ** 2), [0.5], bounds=[(0, 1)],
                       method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
        assert np.linalg.norm(p[i] - q[i]) <= np.sqrt(ref.fun) + 1e-9
        assert np.linalg.norm(p[i] - q[i]) == pytest.approx(np.sqrt(ref.fun), abs=1e-6)
    # zero-length segment: its one point
    np.testing.assert_array_equal(closest_point_on_segments([1.0, 2, 3], [0.0, 0, 0], [0.0, 0, 0]), [0, 0, 0])


@pytest.mark.parametrize("seed", range(4))
def test_segment_set_is_exact_against_brute_force(seed):
    rng = np.random.default_rng(10 + seed)
    n = 300
    a = rng.uniform(size=(n, 3))
    # lengths spanning three orders of magnitude, so several radius buckets are used
    b = a + rng.normal(size=(n, 3)) * np.exp(rng.uniform(np.log(1e-3), np.log(1.0), size=(n, 1)))
    segs = SegmentSet(a, b)
    q = rng.uniform(-1, 2, size=(1500, 3))
    res = segs.closest(q)
    ref = _brute_segments(q, a, b)
    np.testing.assert_allclose(res.distances, ref, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(res.points - q, axis=1), res.distances, atol=1e-12)
    own = closest_point_on_segments(q, a[res.index], b[res.index])  # the reported segment gives the point
    np.testing.assert_allclose(own, res.points, atol=1e-12)
    lim = segs.closest(q, max_distance=0.1)
    np.testing.assert_array_equal(lim.found, ref <= 0.1)


# ------------------------------------------------------------------------------------------------ triangles
def test_triangle_closed_form_regions():
    a, b, c = np.array([0.0, 0, 0]), np.array([2.0, 0, 0]), np.array([0.0, 1, 0])
    cases = {  # query -> expected closest point, one per Voronoi region, plus off-plane offsets
        "vertex A": ([-1.0, -1.0, 0.5], a),
        "vertex B": ([3.0, -0.5, -2.0], b),
        "vertex C": ([-0.3, 2.0, 1.0], c),
        "edge AB": ([1.0, -1.0, 0.7], [1.0, 0, 0]),
        "edge AC": ([-2.0, 0.5, -0.3], [0.0, 0.5, 0]),
        "edge BC": ([1.0 + 1.0, 0.5 + 2.0, 0.1], [1.0, 0.5, 0]),  # midpoint of BC + outward normal (1, 2)
        "face": ([0.5, 0.25, 3.0], [0.5, 0.25, 0]),
    }
    for name, (q, expect) in cases.items():
        got = closest_point_on_triangle(q, a, b, c)
        np.testing.assert_allclose(got, expect, atol=1e-14, err_msg=name)


def test_triangle_closed_form_against_dense_sampling_and_kkt():
    rng = np.random.default_rng(2)
    q, a, b, c = rng.normal(size=(4, 400, 3))
    q *= 2
    p = closest_point_on_triangle(q, a, b, c)
    n = 300
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    u, v = i[keep] / n, j[keep] / n
    for k in range(0, 400, 8):
        samples = a[k] + u[:, None] * (b[k] - a[k]) + v[:, None] * (c[k] - a[k])
        dmin = np.linalg.norm(samples - q[k], axis=1).min()
        ours = np.linalg.norm(p[k] - q[k])
        assert ours <= dmin + 1e-12          # never worse than any sample
        assert ours >= dmin - 0.02           # and the sampling is within its resolution
    # optimality: moving the answer towards any vertex does not decrease the distance (convex set, KKT)
    for vert in (a, b, c):
        g = np.einsum("ki,ki->k", p - q, vert - p)
        assert (g >= -1e-9).all()


def test_degenerate_triangles_fall_back_to_edges():
    a = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 1, 1]])
    b = np.array([[1.0, 0, 0], [0.0, 0, 0], [1.0, 1, 1]])
    c = np.array([[3.0, 0, 0], [2.0, 0, 0], [1.0, 1, 1]])  # collinear, two coincident, all coincident
    q = np.array([[2.0, 1.0, 0], [1.0, -1.0, 0], [0.0, 0, 0]])
    p = closest_point_on_triangle(q, a, b, c)
    np.testing.assert_allclose(p, [[2.0, 0, 0], [1.0, 0, 0], [1.0, 1, 1]], atol=1e-15)


@pytest.mark.parametrize("seed", range(4))
def test_triangle_mesh_is_exact_against_brute_force(seed):
    rng = np.random.default_rng(20 + seed)
    v = rng.uniform(size=(80, 3)) * rng.uniform(0.05, 5, size=(80, 1))
    f = rng.integers(0, 80, size=(250, 3))
    if seed % 2:
        v = np.round(v * 4) / 4  # shared centres and ties between faces
    mesh = TriangleMesh(v, f)
    q = rng.uniform(-2, 4, size=(1200, 3))
    if seed % 2:
        q = np.round(q * 4) / 4
    ref = _brute_triangles(q, mesh.vertices[f[:, 0]], mesh.vertices[f[:, 1]], mesh.vertices[f[:, 2]])
    res = mesh.closest(q)
    np.testing.assert_allclose(res.distances, ref, atol=1e-12)
    tri = mesh.vertices[mesh.faces[res.index]]
    np.testing.assert_allclose(closest_point_on_triangle(q, tri[:, 0], tri[:, 1], tri[:, 2]), res.points, atol=1e-12)
    lim = mesh.closest(q, max_distance=0.2)
    np.testing.assert_array_equal(lim.found, ref <= 0.2)
    np.testing.assert_allclose(lim.distances[lim.found], ref[lim.found], atol=1e-12)


def test_far_queries_are_exact():
    """Queries far from dense models need hundreds of candidates (the search's radius-query path)."""
    rng = np.random.default_rng(30)
    tm = trimesh.creation.icosphere(subdivisions=4)
    mesh = TriangleMesh(tm.vertices, tm.faces)
    q = rng.normal(size=(300, 3))
    q *= 4.0 / np.linalg.norm(q, axis=1, keepdims=True)
    ref = _brute_triangles(q, mesh.vertices[tm.faces[:, 0]], mesh.vertices[tm.faces[:, 1]],
                           mesh.vertices[tm.faces[:, 2]])
    np.testing.assert_allclose(mesh.closest(q).distances, ref, atol=1e-12)
    np.testing.assert_allclose(mesh.closest(q, max_distance=3.5).distances, ref, atol=1e-12)
    a = rng.uniform(size=(3000, 3))
    segs = SegmentSet(a, a + rng.normal(size=(3000, 3)) * 0.02)
    np.testing.assert_allclose(segs.closest(q).distances, _brute_segments(q, segs.a, segs.b), atol=1e-12)


def _open3d_closest(vertices, faces, q):
    o3d = pytest.importorskip("open3d")
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, dtype=np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    out = scene.compute_closest_points(o3d.core.Tensor(np.asarray(q, dtype=np.float32)))
    return out["points"].numpy().astype(np.float64), out["primitive_ids"].numpy().astype(np.int64)


@pytest.mark.parametrize("shape", ["icosphere", "box", "random"])
def test_triangle_mesh_agrees_with_open3d(shape):
    rng = np.random.default_rng(5)
    if shape == "icosphere":
        tm = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    elif shape == "box":
        tm = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    else:
        # Embree drops degenerate faces, so give every face three distinct vertices
        faces = np.array([rng.choice(60, size=3, replace=False) for _ in range(120)])
        tm = trimesh.Trimesh(rng.uniform(size=(60, 3)), faces, process=False)
    q = rng.normal(size=(5000, 3)) * 0.6
    res = TriangleMesh(tm.vertices, tm.faces).closest(q)
    pts, ids = _open3d_closest(tm.vertices, tm.faces, q)
    d_o3d = np.linalg.norm(pts - q, axis=1)
    np.testing.assert_allclose(res.distances, d_o3d, atol=2e-6)  # Open3D works in float32
    # Points (and faces) may differ only at ties: several faces share the closest point (a vertex or an edge),
    # or a query inside the shape is equidistant from two faces. Then Open3D's face is exactly as close as ours.
    differ = np.linalg.norm(res.points - pts, axis=1) > 2e-6
    assert differ.mean() < 0.01
    tri = tm.vertices[tm.faces[ids]]
    d_their_face = np.linalg.norm(closest_point_on_triangle(q, tri[:, 0], tri[:, 1], tri[:, 2]) - q, axis=1)
    np.testing.assert_allclose(d_their_face, res.distances, atol=2e-6)


def test_mesh_from_file_stl_ply_obj(tmp_path):
    tm = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    q = np.random.default_rng(6).normal(size=(200, 3)) * 0.3
    ref = TriangleMesh(tm.vertices, tm.faces).closest(q).distances
    for ext in ("stl", "ply", "obj"):
        path = tmp_path / f"sphere.{ext}"
        tm.export(path)
        got = TriangleMesh.from_file(path).closest(q).distances
        np.testing.assert_allclose(got, ref, atol=1e-6, err_msg=ext)  # STL/PLY store float32
    with pytest.raises((RegistrationError, OSError, ValueError)):
        TriangleMesh.from_file(tmp_path / "missing.stl")


def test_face_normals_and_barycentric():
    tm = trimesh.creation.box(extents=[1, 2, 3])
    mesh = TriangleMesh(tm.vertices, tm.faces)
    np.testing.assert_allclose(mesh.face_normals, tm.face_normals, atol=1e-12)
    q = np.random.default_rng(7).normal(size=(100, 3)) * 3
    res = mesh.closest(q)
    bary = mesh.barycentric(res.points, res.index)
    assert (bary >= -1e-12).all()
    np.testing.assert_allclose(np.einsum("kj,kji->ki", bary, mesh.vertices[mesh.faces[res.index]]), res.points,
                               atol=1e-12)


def test_closest_input_errors():
    with pytest.raises(EmptyInputError):
        SegmentSet(np.empty((0, 3)), np.empty((0, 3)))
    with pytest.raises(MismatchedPointsError):
        SegmentSet(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(NonFiniteError):
        SegmentSet([[0, 0, np.nan], [1, 1, 1]], np.zeros((2, 3)))
    with pytest.raises(MismatchedPointsError):
        SegmentSet(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(MismatchedPointsError):
        TriangleMesh(np.zeros((3, 3)), [[0, 1, 3]])
    ps = SegmentSet(np.eye(3), 2 * np.eye(3))
    with pytest.raises(NonFiniteError):
        ps.closest([[np.inf, 0, 0]])
    with pytest.raises(RegistrationError):
        ps.closest([[0, 0, 0]], max_distance=0.0)
    assert ps.closest(np.empty((0, 3))).points.shape == (0, 3)


# ------------------------------------------------------------------------------------------------ parametric
def _circle(R):
    return (lambda t: np.stack([R * np.cos(t), R * np.sin(t), 0 * t], 1),
            lambda t: np.stack([-R * np.sin(t), R * np.cos(t), 0 * t], 1),
            lambda t: np.stack([-R * np.cos(t), -R * np.sin(t), 0 * t], 1))


def test_curve_circle_against_analytic_distance():
    rng = np.random.default_rng(8)
    R = 1.5
    q = rng.normal(size=(500, 3)) * 2
    q = q[np.hypot(q[:, 0], q[:, 1]) > 0.05]  # on the axis every circle point is closest
    res = closest_point_on_curve(q, *_circle(R), (0.0, 2 * np.pi), n_init=16, periodic=True)
    analytic = np.sqrt((np.hypot(q[:, 0], q[:, 1]) - R) ** 2 + q[:, 2] ** 2)
    np.testing.assert_allclose(res.distances, analytic, atol=1e-12)
    assert res.converged.all()
    np.testing.assert_allclose(res.points[:, :2] / R, q[:, :2] / np.hypot(q[:, 0], q[:, 1])[:, None], atol=1e-9)


def test_curve_helix_against_dense_sampling_and_endpoints():
    rng = np.random.default_rng(9)
    a, c = 1.0, 0.3  # r(t) = (a cos t, a sin t, c t), t in [0, 4 pi]
    def f(t):
        return np.stack([a * np.cos(t), a * np.sin(t), c * t], 1)
    def df(t):
        return np.stack([-a * np.sin(t), a * np.cos(t), c + 0 * t], 1)
    def ddf(t):
        return np.stack([-a * np.cos(t), -a * np.sin(t), 0 * t], 1)
    q = rng.uniform([-2, -2, -1], [2, 2, 5], size=(300, 3))
    res = closest_point_on_curve(q, f, df, ddf, (0.0, 4 * np.pi), n_init=64)
    ts = np.linspace(0, 4 * np.pi, 200001)
    d, _ = cKDTree(f(ts)).query(q)
    assert (res.distances <= d + 1e-12).all()
    np.testing.assert_allclose(res.distances, d, atol=1e-6)
    # interior optima satisfy r'(t).(r - p) = 0; the rest sit on an end of the range
    interior = (res.params > 1e-9) & (res.params < 4 * np.pi - 1e-9)
    g = np.einsum("ki,ki->k", df(res.params), res.points - q)
    assert np.abs(g[interior]).max() < 1e-9
    assert (~interior).any()


def _torus(Rt, rt):
    def f(u, v):
        return np.stack([(Rt + rt * np.cos(v)) * np.cos(u), (Rt + rt * np.cos(v)) * np.sin(u), rt * np.sin(v)], 1)

    def fu(u, v):
        return np.stack([-(Rt + rt * np.cos(v)) * np.sin(u), (Rt + rt * np.cos(v)) * np.cos(u), 0 * u], 1)

    def fv(u, v):
        return np.stack([-rt * np.sin(v) * np.cos(u), -rt * np.sin(v) * np.sin(u), rt * np.cos(v)], 1)

    def fuu(u, v):
        return np.stack([-(Rt + rt * np.cos(v)) * np.cos(u), -(Rt + rt * np.cos(v)) * np.sin(u), 0 * u], 1)

    def fuv(u, v):
        return np.stack([rt * np.sin(v) * np.sin(u), -rt * np.sin(v) * np.cos(u), 0 * u], 1)

    def fvv(u, v):
        return np.stack([-rt * np.cos(v) * np.cos(u), -rt * np.cos(v) * np.sin(u), -rt * np.sin(v)], 1)

    return f, fu, fv, fuu, fuv, fvv


def test_surface_torus_against_analytic_distance():
    rng = np.random.default_rng(10)
    Rt, rt = 2.0, 0.6
    q = rng.normal(size=(600, 3)) * 2
    rho = np.hypot(q[:, 0], q[:, 1])
    q = q[(rho > 0.1) & (np.hypot(rho - Rt, q[:, 2]) > 0.05)]  # off the symmetry axis and the core circle
    res = closest_point_on_surface(q, *_torus(Rt, rt), (0, 2 * np.pi), (0, 2 * np.pi), n_init=24,
                                   periodic=(True, True))
    analytic = np.abs(np.hypot(np.hypot(q[:, 0], q[:, 1]) - Rt, q[:, 2]) - rt)
    np.testing.assert_allclose(res.distances, analytic, atol=1e-12)
    assert res.converged.all()


def test_surface_sphere_parametrisation_against_analytic_distance():
    rng = np.random.default_rng(11)
    R = 0.8  # r(u, v) = R (cos u sin v, sin u sin v, cos v), poles at v = 0, pi
    def f(u, v):
        return R * np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], 1)
    def fu(u, v):
        return R * np.stack([-np.sin(u) * np.sin(v), np.cos(u) * np.sin(v), 0 * u], 1)
    def fv(u, v):
        return R * np.stack([np.cos(u) * np.cos(v), np.sin(u) * np.cos(v), -np.sin(v)], 1)
    def fuu(u, v):
        return R * np.stack([-np.cos(u) * np.sin(v), -np.sin(u) * np.sin(v), 0 * u], 1)
    def fuv(u, v):
        return R * np.stack([-np.sin(u) * np.cos(v), np.cos(u) * np.cos(v), 0 * u], 1)
    def fvv(u, v):
        return R * np.stack([-np.cos(u) * np.sin(v), -np.sin(u) * np.sin(v), -np.cos(v)], 1)
    q = rng.normal(size=(400, 3))
    res = closest_point_on_surface(q, f, fu, fv, fuu, fuv, fvv, (0, 2 * np.pi), (0, np.pi), n_init=(32, 16),
                                   periodic=(True, False))
    analytic = np.abs(np.linalg.norm(q, axis=1) - R)
    np.testing.assert_allclose(res.distances, analytic, atol=1e-9)


# ------------------------------------------------------------------------------------------------ implicit
@pytest.mark.parametrize("shape", ["sphere", "plane", "cylinder"])
def test_implicit_shapes_against_analytic_distance(shape):
    rng = np.random.default_rng(12)
    q = rng.normal(size=(800, 3)) * 2
    if shape == "sphere":
        surf, c, rho = Sphere([0.5, -1.0, 2.0], 1.3), np.array([0.5, -1.0, 2.0]), 1.3
        analytic = np.abs(np.linalg.norm(q - c, axis=1) - rho)
        q = q[np.linalg.norm(q - c, axis=1) > 0.05]
        analytic = np.abs(np.linalg.norm(q - c, axis=1) - rho)
    elif shape == "plane":
        n = np.array([1.0, -2.0, 0.5])
        surf = Plane([0.0, 0.0, 1.0], n)
        analytic = np.abs((q - [0, 0, 1.0]) @ n) / np.linalg.norm(n)
    else:
        axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
        surf, c, rho = Cylinder([0.0, 0.0, 0.5], axis, 0.7), np.array([0.0, 0.0, 0.5]), 0.7
        rel = q - c
        radial = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        q, radial = q[radial > 0.05], radial[radial > 0.05]
        analytic = np.abs(radial - rho)
    res = surf.closest(q)
    assert res.converged.all()
    np.testing.assert_allclose(res.distances, analytic, atol=1e-10)
    np.testing.assert_allclose(surf.g(res.points), 0.0, atol=1e-10)


def test_implicit_lagrange_from_tessellated_start_with_finite_difference_hessian():
    """An ellipsoid given only g and grad g (Hessian by finite differences), started from a mesh (RBOT101 §3.1.2)."""
    rng = np.random.default_rng(13)
    ax = np.array([1.0, 2.0, 0.5])
    ell = ImplicitSurface(lambda r: ((r / ax) ** 2).sum(1) - 1.0, lambda r: 2.0 * r / ax ** 2)
    ico = trimesh.creation.icosphere(subdivisions=3)
    q = rng.normal(size=(300, 3)) * 1.5
    start = TriangleMesh(ico.vertices * ax, ico.faces).closest(q).points
    res = ell.closest(q, r0=start)
    assert res.converged.all() and res.iterations > 1
    np.testing.assert_allclose(ell.g(res.points), 0.0, atol=1e-10)
    # KKT: p - r is parallel to grad g at r
    grad = ell.grad(res.points)
    cross = np.cross(q - res.points, grad)
    assert np.abs(cross).max() < 1e-8
    # and never farther than a dense sampling of the surface, within that sampling's resolution
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 1200), np.linspace(0, np.pi, 600))
    dense = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1).reshape(-1, 3) * ax
    d, _ = cKDTree(dense).query(q)
    assert (res.distances <= d + 1e-12).all() and (d - res.distances).max() < 1e-2
