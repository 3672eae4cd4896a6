"""The hand-eye calibration scenario's ground truth, as plain numpy.

A UR5e carries a marker (a rigid set of retro-reflective fiducials) on its flange (``tool0``); an optical tracker
fixed in the cell sees the fiducials.  The arm visits ``stations``: it moves for ``move_s`` (a cosine blend in
joint space) and dwells for ``dwell_s``.  Noise, per Polaris-class trackers and UR repeatability:

- tracker: each fiducial position gets isotropic Gaussian noise ``fle`` (default 0.25 mm RMS per axis);
- robot: each published joint angle gets Gaussian noise ``joint_noise`` (default 20 µrad);
- bad samples: at ``bad_stations`` the robot reports ``bad_joint_offset`` (rad, per joint) more than where the arm
  is for the whole dwell (a controller that reported its pose before settling), so the flange pose paired with
  the tracker's reading is wrong there by about a millimetre and half a degree; the tracker cannot see it.

Transforms are ``T_target_source``; the unknowns a calibration recovers are ``T_base_tracker`` and
``T_flange_marker`` (``T_base_flange · T_flange_marker = T_base_tracker · T_tracker_marker``).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from rbot_geometry import se3
from rbot_kinematics import load_model
from rbot_kinematics.poe import fk_all

__all__ = ["CalibrationScenario", "make_scenario", "UR5E_HOME"]

UR5E_HOME = np.array([0.0, -1.9, 1.6, -1.3, -1.57, 0.0])


def _transform(rotvec, t) -> np.ndarray:
    return se3.from_rotation_translation(Rotation.from_rotvec(rotvec).as_matrix(), t)


@dataclasses.dataclass(frozen=True)
class CalibrationScenario:
    joint_names: tuple[str, ...]
    stations: np.ndarray          # (S, 6) joint angles, rad
    move_s: float
    dwell_s: float
    T_base_tracker: np.ndarray    # (4, 4)
    T_flange_marker: np.ndarray   # (4, 4)
    marker_fiducials: np.ndarray  # (F, 3) in the marker frame, m
    fle: float
    joint_noise: float
    bad_stations: tuple[int, ...]
    bad_joint_offset: np.ndarray  # (6,) rad, added to the reported joints at bad stations

    @property
    def duration_s(self) -> float:
        return len(self.stations) * (self.move_s + self.dwell_s)

    def joints_at(self, t: float) -> tuple[np.ndarray, int, bool]:
        """(joint angles (6,), station index, dwelling?) at ``t`` s: move from the previous station, then dwell."""
        period = self.move_s + self.dwell_s
        k = min(int(t // period), len(self.stations) - 1)
        u = t - k * period
        prev = self.stations[k - 1] if k > 0 else UR5E_HOME
        if u < self.move_s:
            s = 0.5 - 0.5 * np.cos(np.pi * u / self.move_s)
            return prev + s * (self.stations[k] - prev), k, False
        return self.stations[k].copy(), k, True

    def T_base_flange(self, q: np.ndarray) -> np.ndarray:
        return fk_all(_UR5E, q)[-1]

    def fiducials_in_tracker(self, q: np.ndarray, station: int, dwelling: bool, rng) -> np.ndarray:
        """(F, 3) noisy fiducial positions the tracker reports for the arm at ``q``."""
        T_tracker_marker = se3.inverse(self.T_base_tracker) @ self.T_base_flange(q) @ self.T_flange_marker
        pts = self.marker_fiducials @ T_tracker_marker[:3, :3].T + T_tracker_marker[:3, 3]
        return pts + rng.normal(0.0, self.fle, pts.shape)

    def reported_joints(self, q: np.ndarray, station: int, dwelling: bool, rng) -> np.ndarray:
        """(6,) the joint angles the robot publishes for the arm at ``q``: encoder noise, and the bad offset."""
        out = q + rng.normal(0.0, self.joint_noise, 6)
        return out + self.bad_joint_offset if dwelling and station in self.bad_stations else out

    def truth(self) -> dict:
        return {
            "T_base_tracker": self.T_base_tracker.tolist(), "T_flange_marker": self.T_flange_marker.tolist(),
            "marker_fiducials": self.marker_fiducials.tolist(), "stations": self.stations.tolist(),
            "joint_names": list(self.joint_names), "move_s": self.move_s, "dwell_s": self.dwell_s,
            "fle_m": self.fle, "joint_noise_rad": self.joint_noise, "bad_stations": list(self.bad_stations),
            "bad_joint_offset_rad": self.bad_joint_offset.tolist(), "base_frame": "base_link", "flange_frame": "tool0",
            "tracker_frame": "tracker", "marker_frame": "marker",
        }


_UR5E = load_model("ur5e")


def _stations(rng, count: int) -> np.ndarray:
    """Joint configurations around a pose the tracker sees, with the wrist turned about different axes."""
    spread = np.array([0.35, 0.2, 0.25, 0.6, 0.6, 0.9])
    return UR5E_HOME + rng.uniform(-1.0, 1.0, (count, 6)) * spread


def make_scenario(seed: int = 7, stations: int = 16, move_s: float = 0.5, dwell_s: float = 0.8,
                  fle: float = 0.25e-3, joint_noise: float = 2e-5, bad: int = 2) -> CalibrationScenario:
    """A seeded scenario: the tracker ~1.6 m from the base looking at the work area, a 4-fiducial marker."""
    rng = np.random.default_rng(seed + 11)
    T_base_tracker = _transform([2.2, 0.3, -0.4], [1.2, 0.9, 0.7]) @ _transform(rng.normal(0, 0.05, 3),
                                                                                   rng.normal(0, 0.02, 3))
    T_flange_marker = _transform(rng.normal(0, 0.4, 3), [0.01, -0.02, 0.06] + rng.normal(0, 0.01, 3))
    marker = np.array([[0.0, 0.0, 0.0], [0.10, 0.0, 0.0], [0.0, 0.12, 0.0], [0.06, 0.05, 0.03]])
    # Stations 0 and 1 are never bad; with fewer than bad + 2 stations, every later one is (stations:=3 is allowed).
    bad_stations = tuple(int(k) for k in rng.choice(np.arange(2, stations), size=min(bad, stations - 2),
                                                    replace=False))
    return CalibrationScenario(
        joint_names=_UR5E.joint_names, stations=_stations(rng, stations), move_s=move_s, dwell_s=dwell_s,
        T_base_tracker=T_base_tracker, T_flange_marker=T_flange_marker, marker_fiducials=marker, fle=fle,
        joint_noise=joint_noise, bad_stations=tuple(sorted(bad_stations)),
        bad_joint_offset=np.array([0.0, 0.0, 0.0, 0.0, 0.01, 0.0]))
