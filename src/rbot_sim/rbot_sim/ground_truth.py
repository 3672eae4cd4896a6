"""The simulator's ground truth, as plain numpy: fiducial model, rigid trajectories, arm joint trajectory.

Transforms follow the repo convention: ``T_target_source`` maps source points into the target frame,
``T_a_b @ T_b_c == T_a_c``; homogeneous (4, 4) float64. Rotations are built with scipy's ``Rotation``
(rotation vector = axis * angle). Everything is a deterministic function of time ``t`` (s since the
simulation started) and the seed, so a test can recompute any frame from the truth file's parameters.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation


def model_fiducials(count: int, seed: int) -> np.ndarray:
    """(count, 3) float64 marker positions in the model frame, metres: a non-symmetric spread of ~10 cm.

    Drawn once from the seed; the first three are pinned far apart so the set is never near-collinear.
    """
    if not 3 <= count <= 32:
        raise ValueError(f"count must be in [3, 32], got {count}")
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.06, 0.06, size=(count, 3))
    pts[:3] = [[0.07, 0.0, 0.0], [-0.02, 0.06, 0.01], [-0.03, -0.04, 0.05]]
    return pts


@dataclasses.dataclass(frozen=True)
class RigidTrajectory:
    """``T(t)``: translation ``center + amplitude * sin(2π f t + phase)`` per axis, rotation
    ``R0 · exp(rotvec_amplitude * sin(2π f_rot t))`` (scipy rotation vectors, radians)."""

    center: tuple[float, float, float]
    amplitude: tuple[float, float, float]
    frequency_hz: tuple[float, float, float]
    phase: tuple[float, float, float]
    rotvec0: tuple[float, float, float]
    rotvec_amplitude: tuple[float, float, float]
    rot_frequency_hz: float

    def at(self, t: float) -> np.ndarray:
        """(4, 4) float64 transform at time ``t`` seconds."""
        c, a, f, p = (np.asarray(v, dtype=np.float64)
                      for v in (self.center, self.amplitude, self.frequency_hz, self.phase))
        T = np.eye(4)
        T[:3, 3] = c + a * np.sin(2 * np.pi * f * t + p)
        wobble = np.asarray(self.rotvec_amplitude) * np.sin(2 * np.pi * self.rot_frequency_hz * t)
        T[:3, :3] = (Rotation.from_rotvec(self.rotvec0) * Rotation.from_rotvec(wobble)).as_matrix()
        return T


def tracker_trajectory(seed: int) -> RigidTrajectory:
    """``T_tracker_model(t)``: the tracked body ~1.5 m in front of the tracker, moving a few cm."""
    rng = np.random.default_rng(seed + 1)
    return RigidTrajectory(
        center=(0.1, -0.05, 1.5), amplitude=(0.03, 0.02, 0.04), frequency_hz=(0.2, 0.3, 0.15),
        phase=tuple(rng.uniform(0, 2 * np.pi, 3)), rotvec0=tuple(rng.normal(0, 0.6, 3)),
        rotvec_amplitude=(0.1, 0.05, 0.08), rot_frequency_hz=0.25,
    )


def camera_trajectory(seed: int) -> RigidTrajectory:
    """``T_camera_scan(t)``: applied to the scan's points (camera frame at scan time) to give the published ones."""
    rng = np.random.default_rng(seed + 2)
    return RigidTrajectory(
        center=(0.0, 0.0, 0.0), amplitude=(0.02, 0.01, 0.015), frequency_hz=(0.5, 0.4, 0.3),
        phase=tuple(rng.uniform(0, 2 * np.pi, 3)), rotvec0=(0.0, 0.0, 0.0),
        rotvec_amplitude=(0.02, 0.03, 0.01), rot_frequency_hz=0.5,
    )


@dataclasses.dataclass(frozen=True)
class ArmTrajectory:
    """Joint ``j``: ``q_j(t) = q0_j + A_j sin(2π f_j t + φ_j)`` rad; velocity is its derivative.

    ``names`` is the published order (deliberately neither alphabetical nor the chain order).
    """

    names: tuple[str, ...]
    q0: tuple[float, ...]
    amplitude: tuple[float, ...]
    frequency_hz: tuple[float, ...]
    phase: tuple[float, ...]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """((n,) positions rad, (n,) velocities rad/s) at ``t`` seconds, in ``names`` order."""
        q0, a, f, p = (np.asarray(v, dtype=np.float64)
                       for v in (self.q0, self.amplitude, self.frequency_hz, self.phase))
        w = 2 * np.pi * f
        return q0 + a * np.sin(w * t + p), a * w * np.cos(w * t + p)


#: UR5e joints in a published order that is not alphabetical and not the chain order.
UR5E_PUBLISHED_ORDER = ("wrist_3_joint", "shoulder_pan_joint", "elbow_joint", "wrist_1_joint",
                        "shoulder_lift_joint", "wrist_2_joint")


def arm_trajectory(seed: int, names: tuple[str, ...] = UR5E_PUBLISHED_ORDER) -> ArmTrajectory:
    rng = np.random.default_rng(seed + 3)
    n = len(names)
    home = {"shoulder_pan_joint": 0.0, "shoulder_lift_joint": -1.57, "elbow_joint": 1.2,
            "wrist_1_joint": -1.2, "wrist_2_joint": -1.57, "wrist_3_joint": 0.0}
    return ArmTrajectory(
        names=tuple(names), q0=tuple(home.get(nm, 0.0) for nm in names),
        amplitude=tuple(rng.uniform(0.2, 0.6, n)), frequency_hz=tuple(rng.uniform(0.1, 0.5, n)),
        phase=tuple(rng.uniform(0, 2 * np.pi, n)),
    )


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) ``T @ [p; 1]`` for points (N, 3) (NaN rows stay NaN)."""
    return points @ T[:3, :3].T + T[:3, 3]
