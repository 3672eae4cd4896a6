"""Seeded hand-eye sample sets with a known truth, for both set-ups (benchmarks/bench_calibration.py, the tests,
and anyone who wants to see what the solver does with a given noise).

Each station is a view of the sensed object from the sensor, then the flange pose that gives it:

- ``eye_to_hand``: a tracker fixed in the cell, ~1.5 m from a 4-fiducial marker on the flange; the tracker reports
  each fiducial with isotropic noise ``fle`` (0.25 mm per axis, Polaris class);
- ``eye_in_hand``: a depth camera on the flange, 0.35-0.55 m from a 12-point target on the table; it reports each
  point with its lateral and depth noise in the camera frame (0.2 mm, 1.2 mm), so that its pose errors are
  anisotropic, and, seen from the target's corner (its origin), rotation and translation errors are correlated.

The sensor's reading ``T_sensor_target`` is the least-squares rigid fit (Kabsch, the SVD of the cross-covariance)
of the object's points to the noisy ones, and carries the covariance that fit's registration reports
(:func:`rbot_calibration.reading_noise.rigid_fit_covariance`, from the known point noise). The robot reports
its flange pose with right-multiplied noise (``robot_noise``: rad, m per axis, about what 20 µrad of joint noise
gives on a UR5e). ``kind``: ``wide`` (views
tilted up to ~35°), ``narrow`` (a poorly excited set: up to ~8°) or ``spoiled`` (wide, with two stations whose
robot pose is off by 0.5° and 1 mm, as when a controller reports its pose before it settled).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from rbot_geometry import se3

from .reading_noise import rigid_fit_covariance

__all__ = ["KINDS", "SampleSet", "sample_set", "rigid_fit"]

KINDS = ("wide", "narrow", "spoiled")
_TILT = {"wide": 0.6, "narrow": 0.14, "spoiled": 0.6}  # rad, spread of the view directions
_ROLL = {"wide": 1.5, "narrow": 0.2, "spoiled": 1.5}  # rad, spread of the roll about the line of sight
MARKER = np.array([[0.0, 0.0, 0.0], [0.10, 0.0, 0.0], [0.0, 0.12, 0.0], [0.06, 0.05, 0.03]])
TARGET = np.array([[0.04 * i, 0.04 * j, 0.0] for i in range(4) for j in range(3)])


@dataclasses.dataclass(frozen=True)
class SampleSet:
    """``A``: (N, 4, 4) reported ``T_base_flange``; ``readings``: (N, 4, 4) ``T_sensor_target``; the truth ``X``,
    ``Y`` of ``A_i X = Y B_i`` (:mod:`rbot_calibration.calibrate`'s names); ``spoiled``: the bad stations;
    ``covariances``: (N, 6, 6) each reading's covariance as its registration reports it
    (:func:`rbot_calibration.reading_noise.rigid_fit_covariance` at the fitted pose, from the sensor's known
    point noise; left perturbation, sensor frame); ``spoils``: (N, 6) the twist ``ξ`` that spoiled each robot
    pose, ``A_i = A_true,i exp(ξ_i)`` (zero for a good station), to say how far beyond the noise each spoil is."""

    setup: str
    kind: str
    A: np.ndarray
    readings: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    spoiled: tuple[int, ...]
    covariances: np.ndarray
    spoils: np.ndarray


def rigid_fit(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(4, 4) ``T`` with ``Q ≈ R P + t`` in least squares (Kabsch); P, Q: (n, 3)."""
    p0, q0 = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((Q - q0).T @ (P - p0))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return se3.from_rotation_translation(R, q0 - R @ p0)


def _T(rotvec, t) -> np.ndarray:
    return se3.from_rotation_translation(Rotation.from_rotvec(rotvec).as_matrix(), t)


def _look_at(eye: np.ndarray, centre: np.ndarray, roll: float) -> np.ndarray:
    """``T_object_sensor`` of a sensor at ``eye`` whose +z looks at ``centre`` (object frame), rolled by ``roll``."""
    z = (centre - eye) / np.linalg.norm(centre - eye)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    return se3.from_rotation_translation(R, eye)


def _views(rng, n: int, kind: str, points: np.ndarray, distance: tuple[float, float]) -> np.ndarray:
    """(n, 4, 4) ``T_object_sensor``: the sensor on a cap above the object's points, looking at their centre."""
    centre = points.mean(axis=0)
    out = []
    for _ in range(n):
        d = Rotation.from_rotvec(np.append(rng.normal(0.0, _TILT[kind], 2), 0.0)).apply([0.0, 0.0, 1.0])
        eye = centre + d * rng.uniform(*distance)
        out.append(_look_at(eye, centre, rng.normal(0.0, _ROLL[kind])))
    return np.array(out)


def sample_set(setup: str, kind: str, seed: int, n: int = 20,
               robot_noise: tuple[float, float] = (2e-5, 3e-5)) -> SampleSet:
    """A seeded set of ``n`` stations (see the module docstring); ``setup``: eye_to_hand or eye_in_hand."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    rng = np.random.default_rng(seed)
    if setup == "eye_to_hand":
        X = _T(rng.normal(0, 0.4, 3), [0.01, -0.02, 0.06] + rng.normal(0, 0.01, 3))  # T_flange_marker
        Y = _T([2.2, 0.3, -0.4], [1.2, 0.9, 0.7]) @ _T(rng.normal(0, 0.05, 3), rng.normal(0, 0.02, 3))
        points, sigma = MARKER, np.full(3, 0.25e-3)
        views = _views(rng, n, kind, points, (1.3, 1.7))  # T_marker_tracker
        true_readings = se3.inverse(views)  # T_tracker_marker
        A_true = Y @ true_readings @ se3.inverse(X)
    elif setup == "eye_in_hand":
        X = _T(rng.normal(0, 0.3, 3), [0.05, 0.0, 0.08] + rng.normal(0, 0.01, 3))  # T_flange_camera
        Y = _T([0.0, 0.0, rng.uniform(-3, 3)], [0.6, 0.1, 0.0] + rng.normal(0, 0.02, 3))  # T_base_target
        points, sigma = TARGET, np.array([0.2e-3, 0.2e-3, 1.2e-3])
        views = _views(rng, n, kind, points, (0.35, 0.55))  # T_target_camera
        true_readings = se3.inverse(views)  # T_camera_target
        A_true = Y @ views @ se3.inverse(X)
    else:
        raise ValueError(f"setup must be eye_to_hand or eye_in_hand, got {setup!r}")
    readings, covariances = [], []
    for T in true_readings:  # the sensor sees each point with its noise, in its own frame
        seen = points @ T[:3, :3].T + T[:3, 3]
        readings.append(rigid_fit(points, seen + rng.normal(0.0, 1.0, seen.shape) * sigma))
        covariances.append(rigid_fit_covariance(points, readings[-1], sigma**2))
    xi = np.concatenate([rng.normal(0, robot_noise[0], (n, 3)), rng.normal(0, robot_noise[1], (n, 3))], axis=1)
    A = A_true @ se3.exp(xi)
    spoiled: tuple[int, ...] = ()
    spoils = np.zeros((n, 6))
    if kind == "spoiled":
        spoiled = tuple(sorted(int(k) for k in rng.choice(np.arange(2, n), size=2, replace=False)))
        for k in spoiled:
            axis = rng.normal(size=3)
            spoils[k] = np.concatenate([np.radians(0.5) * axis / np.linalg.norm(axis),
                                        1e-3 * rng.normal(size=3) / np.sqrt(3)])
            A[k] = A[k] @ se3.exp(spoils[k])
    return SampleSet(setup=setup, kind=kind, A=A, readings=np.array(readings), X=X, Y=Y, spoiled=spoiled,
                     covariances=np.array(covariances), spoils=spoils)
