"""Preprocessing against Open3D's voxel_down_sample, a brute-force group-by, and numpy's isfinite."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rbot_msgs_py.files import read_points, structured_to_xyz
from rbot_registration.errors import EmptyInputError, RegistrationError
from rbot_registration.preprocess import remove_nonfinite, voxel_downsample

o3d = pytest.importorskip("open3d")


def _raw_xyz(path):
    return structured_to_xyz(read_points(path), remove_nonfinite=False)[0]


def test_remove_nonfinite_on_a_kinect_frame_keeps_exactly_the_finite_rows(data_dir):
    raw = _raw_xyz(data_dir / "kinect_seq_0.pcd")
    before = raw.copy()
    kept, mask = remove_nonfinite(raw, return_mask=True)
    assert raw.shape == (307200, 3)
    assert mask.sum() == np.isfinite(raw).all(axis=1).sum() == kept.shape[0]
    assert 0.8 < kept.shape[0] / raw.shape[0] < 0.95  # README: about 12 % NaN
    np.testing.assert_array_equal(kept, raw[np.isfinite(raw).all(axis=1)])
    np.testing.assert_array_equal(raw, before)  # the caller's array is not touched
    kept[0] = 99.0
    assert not np.shares_memory(kept, raw)


def test_remove_nonfinite_drops_inf_too():
    pts = np.array([[0.0, 0, 0], [np.inf, 0, 0], [1, np.nan, 0], [1, 2, 3]])
    np.testing.assert_array_equal(remove_nonfinite(pts), [[0, 0, 0], [1, 2, 3]])


@pytest.mark.parametrize("name", ["bun0.pcd", "kinect_seq_0.pcd", "milk.pcd"])
@pytest.mark.parametrize("voxel", [0.003, 0.01, 0.05])
def test_voxel_downsample_matches_open3d(data_dir, name, voxel):
    pts = remove_nonfinite(_raw_xyz(data_dir / name))
    ours = voxel_downsample(pts, voxel)
    theirs = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(voxel).points)
    assert ours.shape == theirs.shape
    dist, idx = cKDTree(theirs).query(ours)  # same set of centroids, in a different order
    assert dist.max() < 1e-12
    assert np.unique(idx).size == idx.size


def test_voxel_downsample_matches_a_brute_force_group_by():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.3, 0.7, size=(2000, 3))
    voxel = 0.1
    ours, inverse = voxel_downsample(pts, voxel, return_inverse=True)
    origin = pts.min(axis=0) - 0.5 * voxel
    groups: dict[tuple, list] = {}
    for p in pts:
        groups.setdefault(tuple(np.floor((p - origin) / voxel).astype(int)), []).append(p)
    brute = np.array([np.mean(v, axis=0) for v in groups.values()])
    assert ours.shape == brute.shape
    assert cKDTree(brute).query(ours)[0].max() < 1e-12
    # each centroid lies in its voxel, so within one voxel diagonal of each of its points
    assert np.linalg.norm(ours[inverse] - pts, axis=1).max() <= np.sqrt(3) * voxel


@pytest.mark.parametrize("voxel", [0.0, -0.1, np.nan, np.inf])
def test_voxel_downsample_rejects_bad_sizes(voxel):
    with pytest.raises(RegistrationError, match="voxel_size"):
        voxel_downsample(np.zeros((3, 3)), voxel)


def test_voxel_downsample_rejects_empty_and_nonfinite_and_bad_shapes():
    with pytest.raises(EmptyInputError):
        voxel_downsample(np.empty((0, 3)), 0.1)
    with pytest.raises(RegistrationError, match="remove_nonfinite"):
        voxel_downsample(np.array([[0.0, 0, 0], [np.nan, 0, 0]]), 0.1)
    with pytest.raises(RegistrationError, match=r"\(4, 2\)"):
        voxel_downsample(np.zeros((4, 2)), 0.1)
