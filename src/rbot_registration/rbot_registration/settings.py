"""How ICP runs: :class:`IcpSettings`, checked when made (RBOT101 §3.3; the loop is :mod:`rbot_registration.icp`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import RegistrationError
from .sensor_noise import NOISE_MODELS

__all__ = ["IcpSettings", "METHODS", "KERNELS", "NOISE_MODELS"]

METHODS = ("point_to_point", "point_to_plane", "gicp")
KERNELS = ("none", "huber", "tukey")


@dataclass(frozen=True)
class IcpSettings:
    """How ICP runs. The defaults register two overlapping scans of one object from a rough start.

    Attributes:
        method: ``"point_to_point"`` (Besl–McKay) or ``"point_to_plane"`` (needs target normals; estimated
            by kd-tree PCA when the target has none) or ``"gicp"`` (plane-to-plane, Segal et al. 2009: each
            point's covariance from its ``normal_k`` neighbours, regularised to a plane, in both clouds; a point
            cloud target; :mod:`rbot_registration.gicp`).
        max_correspondence_distance: matches farther than this (metres) are ignored; ``inf`` keeps all; ``None``
            derives it from the data at each call (:mod:`rbot_registration.spacing`: 20 median point spacings),
            the default of icp_node and ``rbot-register icp``.
        max_iterations: at most this many updates (>= 1).
        tolerance: RBOT101's ``τ``: stop when the mean-square residual changes by less than this (m²); 0 = off.
        transform_epsilon: stop when the update's twist norm ``|[ω; v]|`` is below this (rad, m); 0 = off.
        trim_fraction: keep this best fraction of the matches, in (0, 1]; 1.0 = no trimming.
        kernel: robust kernel on the residual: ``"none"``, ``"huber"`` or ``"tukey"``.
        kernel_scale: the kernel's threshold ``c`` in metres; ``None`` = adapt it from the residuals (MAD).
        noise_model: ``"none"`` (every residual counts alike) or a depth sensor's model from
            :data:`~rbot_registration.sensor_noise.NOISE_MODELS` (``"kinect_v1"``): point-to-plane only, the
            source in that sensor's optical frame (z forward); each residual is weighted by ``1/σᵢ²``, its variance
            along the normal under the model (axial noise ∝ z², disparity steps, lateral jitter), which makes
            the estimate maximum-likelihood (:mod:`rbot_registration.sensor_noise`). A kernel then acts on the
            residuals scaled by ``√wᵢ``.
        bidirectional: point-to-plane only: also match every target point to its nearest source point, on the
            source's normal (:mod:`rbot_registration.both_ways`), so that swapping source and target gives the
            inverse transform. For two overlapping scans (scan-to-scan), not for a whole model; needs a point
            cloud target, and the source's normals (estimated with ``normal_k`` unless the source is a
            :class:`~rbot_registration.target.Target`).
        voxel_size: voxel edge (metres) to downsample the source to before matching; 0 = off.
        downsample_target: also downsample the target (point clouds only) at ``voxel_size``.
        normal_k: neighbours for normal estimation and GICP's covariances (>= 3; the peers' GICP use 20).
        normal_radius: only neighbours within this distance (metres) for normals; ``None`` = k nearest only.
        degeneracy_threshold: relative eigenvalue below which a motion counts as unconstrained, in (0, 1).
    """

    method: str = "point_to_point"
    max_correspondence_distance: float | None = math.inf
    max_iterations: int = 50
    tolerance: float = 1e-12
    transform_epsilon: float = 1e-6
    trim_fraction: float = 1.0
    kernel: str = "none"
    kernel_scale: float | None = None
    noise_model: str = "none"
    bidirectional: bool = False
    voxel_size: float = 0.0
    downsample_target: bool = False
    normal_k: int = 30
    normal_radius: float | None = None
    degeneracy_threshold: float = 1e-3

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise RegistrationError(f"method must be one of {METHODS}, got {self.method!r}")
        d = self.max_correspondence_distance
        if d is not None and not (isinstance(d, (int, float)) and not math.isnan(d) and d > 0):
            raise RegistrationError(f"max_correspondence_distance must be > 0 metres (inf allowed) or None "
                                    f"(derived), got {d!r}")
        if isinstance(self.max_iterations, bool) or int(self.max_iterations) != self.max_iterations \
                or self.max_iterations < 1:
            raise RegistrationError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        for name in ("tolerance", "transform_epsilon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise RegistrationError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (0.0 < self.trim_fraction <= 1.0):
            raise RegistrationError(f"trim_fraction must be in (0, 1], got {self.trim_fraction!r}")
        if self.kernel not in KERNELS:
            raise RegistrationError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.kernel_scale is not None and not (math.isfinite(self.kernel_scale) and self.kernel_scale > 0):
            raise RegistrationError(f"kernel_scale must be > 0 metres or None, got {self.kernel_scale!r}")
        if self.noise_model not in NOISE_MODELS:
            raise RegistrationError(f"noise_model must be one of {tuple(NOISE_MODELS)}, got {self.noise_model!r}")
        if self.noise_model != "none" and self.method != "point_to_plane":
            raise RegistrationError(f"noise_model {self.noise_model!r} weighs point-to-plane residuals; method is "
                                    f"{self.method!r}")
        if not isinstance(self.bidirectional, bool):
            raise RegistrationError(f"bidirectional must be True or False, got {self.bidirectional!r}")
        if self.bidirectional and self.method != "point_to_plane":
            raise RegistrationError(f"bidirectional matches point-to-plane both ways; method is {self.method!r}")
        if not (math.isfinite(self.voxel_size) and self.voxel_size >= 0):
            raise RegistrationError(f"voxel_size must be >= 0 metres (0 = off), got {self.voxel_size!r}")
        if isinstance(self.normal_k, bool) or int(self.normal_k) != self.normal_k or self.normal_k < 3:
            raise RegistrationError(f"normal_k must be an integer >= 3, got {self.normal_k!r}")
        if self.normal_radius is not None and not (math.isfinite(self.normal_radius) and self.normal_radius > 0):
            raise RegistrationError(f"normal_radius must be > 0 metres or None, got {self.normal_radius!r}")
        if not (0.0 < self.degeneracy_threshold < 1.0):
            raise RegistrationError(f"degeneracy_threshold must be in (0, 1), got {self.degeneracy_threshold!r}")
