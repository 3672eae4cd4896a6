"""ICP models from files: point clouds (PCD, PLY, CSV) and triangle meshes (STL, OBJ, PLY).

Point files are read by :mod:`rbot_msgs_py.files` (no ROS import); meshes by ``trimesh`` into the exact
closest-point :class:`~rbot_registration.closest.TriangleMesh`. A PLY file is a mesh when it holds a non-empty
``face`` element, else a point cloud. Point-cloud normals stored in the file (PCL's ``normal_x/y/z`` or PLY's
``nx/ny/nz``) are used as they are; otherwise point-to-plane estimates them (:func:`prepare_target`).
"""
from __future__ import annotations

import os
import pathlib
from typing import Union

import numpy as np

from .closest import TriangleMesh
from .errors import EmptyInputError, RegistrationError
from .icp import IcpSettings, Target, prepare_target

__all__ = ["load_target", "load_points", "is_mesh_file"]

PathLike = Union[str, "os.PathLike[str]"]
_CLOUD_SUFFIXES = {".pcd", ".csv"}
_MESH_SUFFIXES = {".stl", ".obj", ".off", ".glb", ".gltf"}
_NORMAL_FIELDS = (("normal_x", "normal_y", "normal_z"), ("nx", "ny", "nz"))


def is_mesh_file(path: PathLike) -> bool:
    """True for STL/OBJ (and other trimesh formats), and for a PLY with at least one face; False for clouds."""
    p = pathlib.Path(path)
    suffix = p.suffix.lower()
    if suffix in _MESH_SUFFIXES:
        return True
    if suffix in _CLOUD_SUFFIXES:
        return False
    if suffix == ".ply":
        import plyfile

        try:
            ply = plyfile.PlyData.read(str(p))
        except Exception as exc:  # plyfile raises several kinds on malformed files
            raise RegistrationError(f"{p}: cannot parse PLY: {type(exc).__name__}: {exc}") from exc
        names = [e.name for e in ply.elements]
        return "face" in names and ply["face"].count > 0
    raise RegistrationError(f"unknown model file type {suffix!r} for {p}: expected .pcd, .ply, .csv, .stl or .obj")


def load_points(path: PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a point file into ``(points (N, 3) float64, normals (N, 3) or None)``, non-finite points dropped."""
    from rbot_msgs_py.files import read_points, structured_to_xyz

    arr = read_points(path)
    xyz, mask = structured_to_xyz(arr, remove_nonfinite=True)
    if xyz.shape[0] == 0:
        raise EmptyInputError(f"{path}: no finite points")
    names = arr.dtype.names or ()
    for fields in _NORMAL_FIELDS:
        if all(f in names for f in fields):
            flat = arr.reshape(-1)
            normals = np.stack([np.asarray(flat[f], dtype=np.float64) for f in fields], axis=1)[mask.reshape(-1)]
            return xyz, normals
    return xyz, None


def load_target(path: PathLike, settings: IcpSettings = IcpSettings()) -> Target:
    """Load an ICP model file and prepare it (kd-tree, normals) for :func:`~rbot_registration.icp.icp`.

    Args:
        path: .pcd / .csv / point .ply (clouds), .stl / .obj / .ply with faces (meshes).
        settings: passed to :func:`~rbot_registration.icp.prepare_target` (method, voxel, normals).

    Raises:
        RegistrationError: unknown or unreadable file (``rbot_msgs_py.files`` raises its own ``PointFileError``,
            also a ``ValueError``, for malformed point files).
        EmptyInputError: no finite points / no triangles.
    """
    if is_mesh_file(path):
        return prepare_target(TriangleMesh.from_file(path), settings=settings)
    points, normals = load_points(path)
    return prepare_target(points, normals=normals, settings=settings)
