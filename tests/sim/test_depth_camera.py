"""The simulated depth camera: its ray casting against Open3D's RaycastingScene, and each part of the noise model
against the formulas it claims (Khoshelham & Elberink 2012: σ_z = z² σ_d / (f b), disparity steps of 1/8 px)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from rbot_sim.depth_camera import DepthCamera, Intrinsics, KinectNoise, frame_rng
from rbot_sim.scene import CameraPath, SceneSpec, build_scene, look_at

QUIET = KinectNoise(sigma_z_1m=0.0, disparity_step_px=0.0, lateral_sigma_px=0.0)


def _wall(distance: float, tilt_deg: float = 0.0, size: float = 20.0) -> trimesh.Trimesh:
    """A thin square box whose front face is the plane z = distance (camera at the origin, looking along +z),
    turned by ``tilt_deg`` about the y axis through the point (0, 0, distance)."""
    T = trimesh.transformations.rotation_matrix(math.radians(tilt_deg), [0, 1, 0], [0, 0, distance])
    T = T @ trimesh.transformations.translation_matrix([0, 0, distance + 0.005])
    return trimesh.creation.box(extents=(size, size, 0.01), transform=T)


def test_noise_free_depth_matches_open3d_raycasting() -> None:
    import open3d as o3d

    mesh = build_scene(SceneSpec())
    intr = Intrinsics.kinect(4)
    T = CameraPath().at(0.7)
    frame = DepthCamera(mesh, intr, QUIET).render(T, frame_rng(0, 0))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    xn, yn = intr.normalised_grid()
    d = np.stack([xn, yn, np.ones_like(xn)], axis=1) @ T[:3, :3].T  # z component 1: t_hit is the depth
    rays = np.hstack([np.broadcast_to(T[:3, 3], d.shape), d]).astype(np.float32)
    theirs = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(intr.height, intr.width)
    ours = frame.true_depth
    both = np.isfinite(ours) & np.isfinite(theirs)
    assert (np.isfinite(ours) == np.isfinite(theirs)).mean() > 0.999
    assert both.sum() > 5000
    assert np.abs(ours[both] - theirs[both]).max() < 1e-4  # Open3D casts in float32
    valid = frame.valid
    assert np.allclose(frame.points[valid][:, 2], ours[valid], atol=1e-6)


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_axial_noise_grows_with_z_squared(z) -> None:
    noise = dataclasses.replace(QUIET, sigma_z_1m=1.4e-3)
    cam = DepthCamera(_wall(z), Intrinsics.kinect(2), noise)
    frame = cam.render(np.eye(4), frame_rng(3, 1))
    err = frame.points[frame.valid][:, 2] - z
    assert err.size > 50000
    expected = 1.4e-3 * z**2  # K&E eq. 10: σ_z = z² σ_d / (f b)
    assert abs(err.std() / expected - 1.0) < 0.03
    assert abs(err.mean()) < 4 * expected / math.sqrt(err.size) + 1e-6 * z  # unbiased (up to d -> 1/d curvature)


def test_disparity_is_quantized_to_an_eighth_of_a_pixel() -> None:
    noise = dataclasses.replace(QUIET, disparity_step_px=0.125)
    cam = DepthCamera(_wall(1.3, tilt_deg=30.0), Intrinsics.kinect(4), noise)
    frame = cam.render(np.eye(4), frame_rng(0, 0))
    z = frame.points[frame.valid][:, 2].astype(np.float64)
    steps = noise.focal_px * noise.baseline_m / z / 0.125
    assert np.abs(steps - np.round(steps)).max() < 1e-3  # float32 points: ~1e-4 of a step
    # Step at 1.3 m: z² · step / (f b) ≈ 4.9 mm; the tilted wall spans many of them.
    assert np.unique(np.round(steps)).size > 20


def test_lateral_noise_moves_points_on_a_tilted_plane_only() -> None:
    noise = dataclasses.replace(QUIET, lateral_sigma_px=0.8)
    flat = DepthCamera(_wall(1.5), Intrinsics.kinect(4), noise).render(np.eye(4), frame_rng(0, 0))
    assert np.abs(flat.points[flat.valid][:, 2] - 1.5).max() < 1e-5
    tilted = DepthCamera(_wall(1.5, 45.0), Intrinsics.kinect(4), noise).render(np.eye(4), frame_rng(0, 0))
    clean = DepthCamera(_wall(1.5, 45.0), Intrinsics.kinect(4), QUIET).render(np.eye(4), frame_rng(0, 0))
    both = tilted.valid & clean.valid
    dz = tilted.points[both][:, 2] - clean.points[both][:, 2]
    # On z = 1.5 + x (45°), a ray moved by δ normalised units hits a depth changed by about z·δ/(1 - x/z):
    # σ ≈ z · 0.8 / 580 ≈ 2 mm near the centre.
    assert 0.5e-3 < dz.std() < 6e-3


def test_invalid_pixels_beyond_range_at_grazing_angles_and_at_depth_edges() -> None:
    intr = Intrinsics.kinect(4)
    far = DepthCamera(_wall(4.5), intr, QUIET).render(np.eye(4), frame_rng(0, 0))
    assert not far.valid.any() and (far.reason == 1).all()
    # A wall turned by 80° (incidence > 75° at the centre) is dropped, one turned by 60° is kept.
    steep = DepthCamera(_wall(1.5, 80.0), intr, QUIET).render(np.eye(4), frame_rng(0, 0))
    centre = steep.reason[intr.height // 2, intr.width // 2 - 10:intr.width // 2 + 10]
    assert (centre == 2).all()
    mild = DepthCamera(_wall(1.5, 60.0), intr, QUIET).render(np.eye(4), frame_rng(0, 0))
    assert mild.valid[intr.height // 2, intr.width // 2 - 10:intr.width // 2 + 10].all()
    # A box 0.5 m in front of a wall: its silhouette is a ring of depth-edge NaNs, inside and outside valid.
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.2),
                               transform=trimesh.transformations.translation_matrix([0, 0, 1.1]))
    frame = DepthCamera(trimesh.util.concatenate([_wall(1.5), box]), intr, QUIET).render(np.eye(4), frame_rng(0, 0))
    edge = frame.reason == 3
    assert edge.sum() > 50
    assert np.isnan(frame.points[edge]).all()
    z = frame.true_depth
    assert np.nanmin(z[edge]) < 1.05 and np.nanmax(z[edge]) > 1.45  # both sides of the jump
    assert frame.valid[intr.height // 2, intr.width // 2] and frame.valid[5, 5]


def test_frames_are_reproducible_from_seed_and_index() -> None:
    cam = DepthCamera(build_scene(), Intrinsics.kinect(4))
    T = look_at([1.0, -0.8, 0.9], [0, 0, 0.05])
    a = cam.render(T, frame_rng(7, 3)).points
    b = cam.render(T, frame_rng(7, 3)).points
    c = cam.render(T, frame_rng(7, 4)).points
    np.testing.assert_array_equal(a, b)
    assert np.isfinite(a).sum() > 10000
    assert not np.array_equal(a, c, equal_nan=True)


def test_bad_noise_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="sigma_z_1m"):
        KinectNoise(sigma_z_1m=-1.0)
    with pytest.raises(ValueError, match="min_range"):
        KinectNoise(min_range=3.0, max_range=2.0)
    with pytest.raises(ValueError, match="decimation"):
        Intrinsics.kinect(7)
