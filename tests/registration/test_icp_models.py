"""load_target: point clouds through rbot_msgs_py.files, meshes through trimesh; PLY mesh-vs-cloud by faces."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from rbot_msgs_py.files import read_points, structured_to_xyz, write_ply
from rbot_registration.errors import RegistrationError
from rbot_registration.icp import IcpSettings, icp
from rbot_registration.models import is_mesh_file, load_target


def test_pcd_cloud_with_stored_normals(data_dir):
    target = load_target(data_dir / "bun0.pcd", IcpSettings(method="point_to_plane"))
    arr = read_points(data_dir / "bun0.pcd")
    assert target.kind == "points" and target.points.shape == (397, 3)
    stored = np.stack([arr["normal_x"], arr["normal_y"], arr["normal_z"]], axis=1).astype(float)
    stored /= np.linalg.norm(stored, axis=1, keepdims=True)
    np.testing.assert_allclose(target.normals, stored, atol=1e-6)  # PCL's normals, used as they are


def test_pcd_cloud_without_normals_gets_estimated_ones_only_for_point_to_plane(data_dir):
    assert not load_target(data_dir / "bun4.pcd").has_normals  # the v0.5 header reads too
    t = load_target(data_dir / "bun4.pcd", IcpSettings(method="point_to_plane"))
    assert t.has_normals and t.points.shape == (361, 3)


def test_organized_kinect_frame_drops_nans(data_dir):
    t = load_target(data_dir / "kinect_seq_0.pcd", IcpSettings(voxel_size=0.02, downsample_target=True))
    assert np.isfinite(t.points).all() and t.points.shape[0] < 20000


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_mesh_files_become_triangle_meshes_and_register(tmp_path, suffix):
    mesh = trimesh.creation.icosphere(3)
    mesh.vertices = mesh.vertices * [0.1, 0.07, 0.04] + 0.01 * np.sin(5 * mesh.vertices[:, :1]) * mesh.vertices
    path = tmp_path / f"model{suffix}"
    mesh.export(path)
    assert is_mesh_file(path)
    target = load_target(path, IcpSettings(method="point_to_plane"))
    assert target.kind == "mesh" and target.surface is not None
    pts, _ = trimesh.sample.sample_surface(mesh, 800, seed=0)
    shift = np.array([0.004, -0.002, 0.003])
    res = icp(pts - shift, target, IcpSettings(method="point_to_plane"))
    np.testing.assert_allclose(res.T_target_source[:3, 3], shift, atol=1e-6)


def test_ply_without_faces_is_a_cloud(tmp_path, data_dir):
    arr = read_points(data_dir / "bun0.pcd")
    path = tmp_path / "cloud.ply"
    write_ply(path, arr)
    assert not is_mesh_file(path)
    target = load_target(path)
    np.testing.assert_allclose(target.points, structured_to_xyz(arr)[0])


def test_unknown_suffix_is_refused(tmp_path):
    p = tmp_path / "model.xyz"
    p.write_text("0 0 0\n")
    with pytest.raises(RegistrationError, match="unknown model file type"):
        load_target(p)
