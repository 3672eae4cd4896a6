"""A ray-cast depth camera with a Kinect-like noise model (the model and its parameters: docs/depth_sim.md).

A frame is made in four steps, all from the truth ``T_scene_camera`` and a seeded generator:

1. **Lateral noise.** Each pixel's ray is cast through the pixel centre moved by N(0, σ_L²) pixels per image
   axis (σ_L in pixels of the full-resolution sensor); the point is then reported at the *nominal* pixel, so a
   pixel sees a slightly wrong part of the surface (Nguyen, Izadi & Lovell 2012 measured σ_L ≈ 0.8 px).
2. **Ray casting** of the scene mesh (trimesh with Intel Embree through ``embreex``): the first hit along each
   ray, its depth ``z`` (along the optical axis) and its face normal.
3. **Invalid pixels become NaN**, as a Kinect reports them: no hit or ``z`` outside ``[min_range, max_range]``;
   grazing incidence (angle between the ray and the surface normal above ``max_incidence_deg``); depth edges
   (a 4-neighbour whose depth differs by more than ``edge_jump · z``, or that has no depth).
4. **Axial noise and quantization in disparity** (Khoshelham & Elberink 2012, eqs. 6-10): the sensor measures the
   disparity ``d = f b / z`` (``f`` the IR camera's focal length in pixels, ``b`` the projector baseline); we
   add N(0, σ_d²) to it and round it to the sensor's ``disparity_step_px`` (1/8 px), then ``z = f b / d``. The
   Gaussian part gives ``σ_z(z) = z² σ_d / (f b)``, quadratic in depth; ``σ_d`` is set from ``sigma_z_1m``
   (σ_z at 1 m, 1.4 mm by default). The rounding adds steps of ``z² · step / (f b)`` (2.9 mm at 1 m).

Points are ``(x, y, z) = (x_n z, y_n z, z)`` with ``(x_n, y_n)`` the nominal pixel's normalised coordinates, in
the camera's optical frame (z forward, x right, y down). Frame ``k`` with seed ``s`` draws its noise from
``numpy.random.default_rng([s, k])``: any frame can be remade on its own.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh

__all__ = ["Intrinsics", "KinectNoise", "DepthFrame", "DepthCamera", "frame_rng", "RayCastingUnavailable"]


class RayCastingUnavailable(RuntimeError):
    """Embree (the ``embreex`` package) is not installed, so the scene cannot be ray-cast."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the published image (pixels): ``u = fx x/z + cx``, ``v = fy y/z + cy``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def kinect(cls, decimation: int = 1, focal_px: float = 580.0) -> "Intrinsics":
        """The Kinect's 640x480 IR image, keeping every ``decimation``-th row and column (pixel ``(i, j)`` of the
        result is full-resolution pixel ``(i·d, j·d)``)."""
        if decimation < 1 or 480 % decimation or 640 % decimation:
            raise ValueError(f"decimation must divide 640 and 480, got {decimation!r}")
        d = float(decimation)
        return cls(640 // decimation, 480 // decimation, focal_px / d, focal_px / d, 319.5 / d, 239.5 / d)

    def normalised_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_n, y_n)``, each (height·width,) float64 in row-major pixel order: ``(u - cx)/fx``, ``(v - cy)/fy``."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return ((u - self.cx) / self.fx).ravel(), ((v - self.cy) / self.fy).ravel()


@dataclasses.dataclass(frozen=True)
class KinectNoise:
    """The noise model's parameters (defaults: Kinect v1, Khoshelham & Elberink 2012; docs/depth_sim.md).

    Attributes:
        sigma_z_1m: σ of the axial (depth) noise at 1 m, metres; it grows with z².
        focal_px: IR camera focal length of the full-resolution sensor, pixels (K&E: ~580).
        baseline_m: IR projector-to-camera baseline, metres (K&E: ~7.5 cm).
        disparity_step_px: disparity quantization step, pixels (the Kinect stores 1/8 px); 0 = no quantization.
        lateral_sigma_px: σ of the lateral ray jitter per image axis, full-resolution pixels; 0 = off.
        min_range, max_range: depths outside this range (metres) are NaN.
        max_incidence_deg: rays hitting a surface more obliquely than this (from the normal) are NaN.
        edge_jump: a pixel is NaN when a 4-neighbour's depth differs by more than ``edge_jump · z``.
    """

    sigma_z_1m: float = 1.4e-3
    focal_px: float = 580.0
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    lateral_sigma_px: float = 0.5
    min_range: float = 0.5
    max_range: float = 4.0
    max_incidence_deg: float = 75.0
    edge_jump: float = 0.02

    def __post_init__(self) -> None:
        for name in ("sigma_z_1m", "disparity_step_px", "lateral_sigma_px", "edge_jump"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (self.focal_px > 0 and self.baseline_m > 0):
            raise ValueError(f"focal_px and baseline_m must be > 0, got {self.focal_px!r}, {self.baseline_m!r}")
        if not (0 < self.min_range < self.max_range):
            raise ValueError(f"need 0 < min_range < max_range, got {self.min_range!r}, {self.max_range!r}")
        if not (0 < self.max_incidence_deg <= 90):
            raise ValueError(f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg!r}")

    @property
    def sigma_disparity_px(self) -> float:
        """σ_d of the disparity noise, pixels: ``sigma_z_1m · f b / (1 m)²`` (K&E eq. 10 solved for σ_d)."""
        return self.sigma_z_1m * self.focal_px * self.baseline_m

    def sigma_z(self, z) -> np.ndarray:
        """σ of the Gaussian part of the axial noise at depth ``z`` (metres): ``sigma_z_1m · z²``."""
        return self.sigma_z_1m * np.square(np.asarray(z, dtype=np.float64))

    def measure_depth(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy, quantized depths for true depths ``z`` (any shape, metres, all finite and > 0)."""
        fb = self.focal_px * self.baseline_m
        d = fb / z + rng.normal(0.0, self.sigma_disparity_px, np.shape(z))
        if self.disparity_step_px > 0:
            d = self.disparity_step_px * np.round(d / self.disparity_step_px)
        return fb / d

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class DepthFrame:
    """One simulated frame. ``points`` (height, width, 3) float32 in the camera frame, NaN where invalid;
    ``true_depth`` (height, width) float64 noise-free depth of the hit (NaN where nothing was hit);
    ``reason`` (height, width) uint8: 0 valid, 1 no hit or out of range, 2 grazing, 3 depth edge."""

    points: np.ndarray
    true_depth: np.ndarray
    reason: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.reason == 0


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of frame ``index``: independent of every other frame's."""
    return np.random.default_rng([int(seed), int(index)])


class DepthCamera:
    """Renders frames of a mesh scene. ``mesh`` in the scene frame; see the module docstring for the model."""

    def __init__(self, mesh: trimesh.Trimesh, intrinsics: Intrinsics, noise: KinectNoise = KinectNoise()) -> None:
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector
        except ImportError as exc:  # trimesh raises ImportError when embreex is missing
            raise RayCastingUnavailable(f"ray casting needs the embreex package (pip install embreex): {exc}") \
                from None
        self.mesh, self.intrinsics, self.noise = mesh, intrinsics, noise
        self._intersector = RayMeshIntersector(mesh)
        self._xn, self._yn = intrinsics.normalised_grid()

    def render(self, T_scene_camera: np.ndarray, rng: np.random.Generator) -> DepthFrame:
        """The frame seen from ``T_scene_camera`` (4, 4), noise drawn from ``rng``."""
        nz, intr = self.noise, self.intrinsics
        T = np.asarray(T_scene_camera, dtype=np.float64)
        xn, yn = self._xn, self._yn
        if nz.lateral_sigma_px > 0:  # jitter in normalised coordinates: σ_L pixels of the full-resolution sensor
            s = nz.lateral_sigma_px / nz.focal_px
            xj, yj = xn + rng.normal(0.0, s, xn.shape), yn + rng.normal(0.0, s, yn.shape)
        else:
            xj, yj = xn, yn
        rays_cam = np.stack([xj, yj, np.ones_like(xj)], axis=1)
        rays_cam /= np.linalg.norm(rays_cam, axis=1, keepdims=True)
        z, cos_incidence = self._cast(T, rays_cam)
        reason = np.zeros(z.shape, dtype=np.uint8)
        reason[~((z >= nz.min_range) & (z <= nz.max_range))] = 1
        reason[(reason == 0) & (cos_incidence < math.cos(math.radians(nz.max_incidence_deg)))] = 2
        shape = (intr.height, intr.width)
        reason = reason.reshape(shape)
        z_img = z.reshape(shape)
        reason[(reason == 0) & _depth_edges(z_img, nz.edge_jump)] = 3
        valid = reason == 0
        z_meas = np.full(shape, np.nan)
        z_meas[valid] = nz.measure_depth(z_img[valid], rng)
        points = np.stack([xn.reshape(shape) * z_meas, yn.reshape(shape) * z_meas, z_meas], axis=-1)
        return DepthFrame(points.astype(np.float32), z_img, reason)

    def _cast(self, T: np.ndarray, rays_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First-hit depth along the optical axis (inf: no hit) and |cos| of the incidence angle, per ray."""
        n = rays_cam.shape[0]
        directions = rays_cam @ T[:3, :3].T
        origins = np.broadcast_to(T[:3, 3], directions.shape)
        tri, ray, loc = self._intersector.intersects_id(origins, directions, multiple_hits=False,
                                                        return_locations=True)
        z = np.full(n, np.inf)
        cos_inc = np.zeros(n)
        if ray.size:
            z[ray] = (loc - T[:3, 3]) @ T[:3, 2]
            cos_inc[ray] = np.abs(np.einsum("ij,ij->i", self.mesh.face_normals[tri], directions[ray]))
        return z, cos_inc


def _depth_edges(z: np.ndarray, jump: float) -> np.ndarray:
    """(h, w) bool: a 4-neighbour's depth differs by more than ``jump · z`` or is missing (inf/NaN)."""
    edge = np.zeros(z.shape, dtype=bool)
    zz = np.where(np.isfinite(z), z, np.inf)
    for axis in (0, 1):
        a = np.take(zz, np.arange(zz.shape[axis] - 1), axis=axis)
        b = np.take(zz, np.arange(1, zz.shape[axis]), axis=axis)
        with np.errstate(invalid="ignore"):
            diff = np.abs(a - b)
            bad = ~(diff <= jump * np.minimum(a, b))  # inf - inf is NaN: bad too
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        edge[tuple(lo)] |= bad
        edge[tuple(hi)] |= bad
    return edge
