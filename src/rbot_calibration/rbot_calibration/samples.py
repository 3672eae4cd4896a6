"""When to take a calibration sample: the robot has been still long enough, and has moved enough since the last.

:class:`StillSampler` is fed time-stamped robot poses (``T_base_flange``) and sensor readings
(``T_sensor_target``) in stamp order, from a node's callbacks or a bag.  A sample pairs a sensor reading with the
robot pose of the same still period, so neither needs a synchronised clock to within more than ``max_age_s``.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rbot_kinematics import se3

__all__ = ["StillSampler", "Sample", "pose_change"]


@dataclasses.dataclass(frozen=True)
class Sample:
    stamp_ns: int
    T_base_flange: np.ndarray
    T_sensor_target: np.ndarray


def pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(rotation in degrees, translation in metres) between two poses."""
    d = se3.inverse(T_a) @ T_b
    cos = np.clip(0.5 * (np.trace(d[:3, :3]) - 1.0), -1.0, 1.0)
    return math.degrees(math.acos(cos)), float(np.linalg.norm(d[:3, 3]))


@dataclasses.dataclass
class StillSampler:
    """Automatic sampling.

    ``still_time_s``: how long the flange must stay within ``still_deg`` / ``still_m`` of where the still period
    began.  ``min_motion_deg`` / ``min_motion_m``: how far the flange must have moved (either) since the last
    sample.  ``max_age_s``: the newest robot pose may be at most this older than the sensor reading.
    """

    still_time_s: float = 0.5
    still_deg: float = 0.05
    still_m: float = 0.0005
    min_motion_deg: float = 5.0
    min_motion_m: float = 0.05
    max_age_s: float = 0.1
    samples: list[Sample] = dataclasses.field(default_factory=list)
    _anchor: tuple[int, np.ndarray] | None = None
    _latest: tuple[int, np.ndarray] | None = None
    _sampled_this_period: bool = False

    def add_robot(self, stamp_ns: int, T_base_flange: np.ndarray) -> None:
        T = np.asarray(T_base_flange, dtype=float)
        self._latest = (stamp_ns, T)
        if self._anchor is not None:
            rot, trans = pose_change(self._anchor[1], T)
            if rot <= self.still_deg and trans <= self.still_m:
                return
        self._anchor = (stamp_ns, T)
        self._sampled_this_period = False

    def still(self, stamp_ns: int) -> bool:
        """Whether the robot has been still for ``still_time_s`` at ``stamp_ns``, with a fresh pose."""
        if self._anchor is None or self._latest is None:
            return False
        fresh = stamp_ns - self._latest[0] <= self.max_age_s * 1e9
        return fresh and stamp_ns - self._anchor[0] >= self.still_time_s * 1e9

    def _moved_enough(self, T: np.ndarray) -> bool:
        if not self.samples:
            return True
        rot, trans = pose_change(self.samples[-1].T_base_flange, T)
        return rot >= self.min_motion_deg or trans >= self.min_motion_m

    def add_sensor(self, stamp_ns: int, T_sensor_target: np.ndarray) -> Sample | None:
        """Feed one sensor reading; returns the new sample when this reading makes one."""
        if self._sampled_this_period or not self.still(stamp_ns) or not self._moved_enough(self._latest[1]):
            return None
        return self.take(stamp_ns, T_sensor_target)

    def take(self, stamp_ns: int, T_sensor_target: np.ndarray) -> Sample | None:
        """A sample now (a manual trigger), whatever the motion; None without a fresh robot pose."""
        if self._latest is None or stamp_ns - self._latest[0] > self.max_age_s * 1e9:
            return None
        s = Sample(stamp_ns, self._latest[1].copy(), np.asarray(T_sensor_target, dtype=float).copy())
        self.samples.append(s)
        self._sampled_this_period = True
        return s

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_flange (N, 4, 4), T_sensor_target (N, 4, 4)) of the samples so far."""
        if not self.samples:
            return np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
        return (np.array([s.T_base_flange for s in self.samples]), np.array([s.T_sensor_target for s in self.samples]))
