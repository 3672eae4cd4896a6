"""The simulated depth sequence as ``rbot-sim`` publishes it: scene, camera, path, noise, and each frame's truth.

No ROS here: :class:`SimulatedDepth` turns (frame index, time) into an organized (height, width, 3) float32
cloud and its truth ``T_scene_camera``; ``sim_node`` converts and publishes. The truth file's ``camera`` section
(:meth:`SimulatedDepth.truth_header`) holds every parameter needed to rebuild the sequence, plus the scene mesh
written as a PLY beside it (``mesh_file``) so that the model does not depend on this code.
"""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from .depth_camera import DepthCamera, Intrinsics, KinectNoise, frame_rng
from .scene import CameraPath, SceneSpec, build_scene

__all__ = ["SimulatedDepth", "MODEL_SPACING", "MODEL_SEED"]

#: The ICP model of the scene: points drawn on the mesh, one per MODEL_SPACING² of area (seeded), exact normals.
#: The sampling leaves a bias at the scene's edges (a scan point matched to a sample on the other face) that
#: shrinks with the spacing: at 2.5 mm it is about a quarter of the noise-driven σ of the pose (5 mm: ~0.8 σ).
MODEL_SPACING = 0.0025
MODEL_SEED = 1


class SimulatedDepth:
    """Frames of the table scene seen by a Kinect-like camera moving on :class:`CameraPath`."""

    def __init__(self, seed: int, decimation: int = 4, noise: KinectNoise = KinectNoise(),
                 path: CameraPath = CameraPath(), spec: SceneSpec = SceneSpec()) -> None:
        self.seed, self.noise, self.path, self.spec = seed, noise, path, spec
        self.mesh = build_scene(spec)
        self.intrinsics = Intrinsics.kinect(decimation, noise.focal_px)
        self.camera = DepthCamera(self.mesh, self.intrinsics, noise)

    @property
    def shape(self) -> tuple[int, int]:
        return self.intrinsics.height, self.intrinsics.width

    def frame(self, index: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(points (height, width, 3) float32 with NaN pixels, T_scene_camera (4, 4))`` of frame ``index`` at
        ``t`` seconds (noise from :func:`~rbot_sim.depth_camera.frame_rng` of the seed and the index)."""
        T = self.path.at(t)
        return self.camera.render(T, frame_rng(self.seed, index)).points, T

    def write_mesh(self, path: pathlib.Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.mesh.export(str(path), file_type="ply")

    def truth_header(self, mesh_file: str) -> dict:
        """The parameters of the sequence, for the truth file (``mesh_file`` as it should be recorded)."""
        return {
            "source": "simulated", "seed": self.seed, "frame_id": "camera_depth_optical_frame",
            "model_frame_id": "scene", "mesh_file": mesh_file,
            "model_sampling": {"spacing_m": MODEL_SPACING, "seed": MODEL_SEED,
                               "rule": "rbot_sim.scene.sample_model(mesh, spacing, seed): uniform on the "
                                       "surface, exact face normals"},
            "intrinsics": dataclasses.asdict(self.intrinsics), "noise": self.noise.as_dict(),
            "noise_rule": "frame k: numpy.random.default_rng([seed, k]); see docs/depth_sim.md",
            "scene": dataclasses.asdict(self.spec), "trajectory_T_scene_camera": self.path.as_dict(),
            "organized_shape": list(self.shape), "fields": "x y z (float32); NaN pixels kept",
            "frames": [],
        }
