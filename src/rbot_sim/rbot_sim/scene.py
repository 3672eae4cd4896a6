"""The simulated depth camera's world: a table, boxes, a can and a UR5e made of primitives, plus the camera's path.

Frames: ``scene`` has its origin at the centre of the table top, z up. The camera frame is the optical frame of
REP 103's camera convention (z forward, x right, y down). ``T_scene_camera`` maps camera points into the scene:
it is the pose of the camera in the scene and exactly what ICP of a scan against the scene's model returns
(``T_target_source`` with target = scene, source = camera; CONVENTIONS.md).

Everything here is a deterministic function of its arguments (no hidden random state), so the truth file's
parameters rebuild the same scene and path.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

__all__ = ["SceneSpec", "build_scene", "ur5e_primitives", "sample_model", "look_at", "CameraPath"]

#: The UR5e's pose for the scene (rad, chain order shoulder_pan .. wrist_3): reaching over the table.
UR5E_POSE = (0.6, -1.9, 1.6, -1.3, -1.57, 0.0)


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """What is in the scene. Boxes are ``(size_x, size_y, size_z, centre_x, centre_y, yaw_deg)`` standing on the
    table top (metres, degrees); the can is ``(radius, height, centre_x, centre_y)``."""

    table_size: tuple[float, float, float] = (1.2, 0.8, 0.04)
    boxes: tuple[tuple[float, ...], ...] = (
        (0.25, 0.18, 0.12, -0.22, 0.12, 20.0),
        (0.14, 0.14, 0.26, 0.22, -0.12, -35.0),
        (0.32, 0.10, 0.07, 0.08, 0.26, 62.0),
        (0.10, 0.20, 0.16, -0.05, -0.22, 5.0),
    )
    can: tuple[float, float, float, float] = (0.04, 0.15, 0.33, 0.18)
    robot: bool = True
    robot_base_xy: tuple[float, float] = (-0.45, -0.28)
    robot_pose: tuple[float, ...] = UR5E_POSE


def ur5e_primitives(base_xy=(0.0, 0.0), q=UR5E_POSE) -> list[trimesh.Trimesh]:
    """The UR5e as primitives: a base cylinder, then a capsule between each pair of successive link origins of
    :func:`rbot_kinematics.poe.fk_all` at joints ``q``. The shipped URDF is kinematics-only (no meshes), so the
    link meshes are these primitives."""
    from rbot_kinematics.model import RobotModel, data_path
    from rbot_kinematics.poe import fk_all

    model = RobotModel.from_yaml(data_path("ur5e.yaml"))
    origins = fk_all(model, np.asarray(q, dtype=np.float64))[:, :3, 3] + [base_xy[0], base_xy[1], 0.0]
    parts = [trimesh.creation.cylinder(radius=0.075, height=0.09,
                                       transform=trimesh.transformations.translation_matrix(
                                           [base_xy[0], base_xy[1], 0.045]))]
    for a, b in zip(origins[:-1], origins[1:]):
        length = float(np.linalg.norm(b - a))
        if length < 1e-3:
            continue
        radius = 0.055 if length > 0.3 else 0.045
        parts.append(trimesh.creation.capsule(height=length, radius=radius, count=[12, 12])
                     .apply_transform(_segment_frame(a, b)))
    return parts


def _segment_frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) taking trimesh's z-axis capsule (from z=0 to z=height) onto the segment a → b."""
    z = (b - a) / np.linalg.norm(b - a)
    rot, _ = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = a
    return T


def build_scene(spec: SceneSpec = SceneSpec()) -> trimesh.Trimesh:
    """One triangle mesh of the whole scene (scene frame, metres)."""
    sx, sy, sz = spec.table_size
    parts = [trimesh.creation.box(extents=(sx, sy, sz),
                                  transform=trimesh.transformations.translation_matrix([0.0, 0.0, -sz / 2]))]
    for leg_x in (-1, 1):
        for leg_y in (-1, 1):
            centre = [leg_x * (sx / 2 - 0.05), leg_y * (sy / 2 - 0.05), -sz - 0.35]
            parts.append(trimesh.creation.box(extents=(0.05, 0.05, 0.7),
                                              transform=trimesh.transformations.translation_matrix(centre)))
    for bx, by, bz, cx, cy, yaw in spec.boxes:
        T = trimesh.transformations.rotation_matrix(math.radians(yaw), [0, 0, 1])
        T[:3, 3] = [cx, cy, bz / 2]
        parts.append(trimesh.creation.box(extents=(bx, by, bz), transform=T))
    r, h, cx, cy = spec.can
    parts.append(trimesh.creation.cylinder(radius=r, height=h, sections=48,
                                           transform=trimesh.transformations.translation_matrix([cx, cy, h / 2])))
    if spec.robot:
        parts += ur5e_primitives(spec.robot_base_xy, spec.robot_pose)
    return trimesh.util.concatenate(parts)


def sample_model(mesh: trimesh.Trimesh, spacing: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(points (M, 3), normals (M, 3))`` float64: the ICP model, points drawn uniformly on the surface (one per
    ``spacing²`` of area, seeded) with the exact face normals."""
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0 metres, got {spacing!r}")
    count = int(math.ceil(mesh.area / spacing**2))
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) ``T_scene_camera`` of an optical frame (z forward, x right, y down) at ``eye`` looking at
    ``target`` with the scene's ``up`` pointing up in the image."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


@dataclasses.dataclass(frozen=True)
class CameraPath:
    """``T_scene_camera(t)``: the camera on a sphere about ``target``, ``radius`` metres away, its azimuth sweeping
    ``azimuth_deg[0] + azimuth_rate_deg_s · t`` and its elevation ``elevation_deg + elevation_amp_deg ·
    sin(2π f t)``, looking at the target, then rolled about its optical axis by ``roll_amp_deg · sin(2π f t)``."""

    target: tuple[float, float, float] = (0.0, 0.0, 0.08)
    radius: float = 1.25
    azimuth_deg: float = -120.0
    azimuth_rate_deg_s: float = 6.0
    elevation_deg: float = 42.0
    elevation_amp_deg: float = 3.0
    roll_amp_deg: float = 2.0
    frequency_hz: float = 0.4

    def at(self, t: float) -> np.ndarray:
        """(4, 4) float64 ``T_scene_camera`` at ``t`` seconds."""
        az = math.radians(self.azimuth_deg + self.azimuth_rate_deg_s * t)
        wave = math.sin(2 * math.pi * self.frequency_hz * t)
        el = math.radians(self.elevation_deg + self.elevation_amp_deg * wave)
        c = np.asarray(self.target)
        eye = c + self.radius * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        T = look_at(eye, c)
        roll = np.eye(4)
        roll[:3, :3] = Rotation.from_rotvec([0.0, 0.0, math.radians(self.roll_amp_deg * wave)]).as_matrix()
        return T @ roll

    def as_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
