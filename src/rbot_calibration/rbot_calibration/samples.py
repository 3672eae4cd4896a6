"""When to take a calibration sample: the robot has been still long enough, and has moved enough since the last.

:class:`StillSampler` is fed time-stamped robot poses (``T_base_flange``) and sensor readings
(``T_sensor_target``) in any interleaving: an executor may hand a node a burst of one topic before the other, so
a sensor reading waits until robot poses up to its stamp have arrived, and is then judged on the robot poses of
the ``still_time_s`` before it.  Only the stamps matter, never the order of arrival.  A reading may carry the
covariance its registration reported (left perturbation, sensor frame: :mod:`rbot_calibration.reading_noise`);
:meth:`StillSampler.covariances` hands them to :func:`rbot_calibration.calibrate`, which then weights by them.
"""
from __future__ import annotations

import bisect
import dataclasses
import math

import numpy as np

from rbot_geometry import se3

__all__ = ["StillSampler", "Sample", "pose_change"]


@dataclasses.dataclass(frozen=True)
class Sample:
    """One station; ``covariance``: (6, 6) of ``T_sensor_target`` as its registration reported it, or None."""

    stamp_ns: int
    T_base_flange: np.ndarray
    T_sensor_target: np.ndarray
    covariance: np.ndarray | None = None


def pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(rotation in degrees, translation in metres) between two poses."""
    d = se3.inverse(T_a) @ T_b
    cos = np.clip(0.5 * (np.trace(d[:3, :3]) - 1.0), -1.0, 1.0)
    return math.degrees(math.acos(cos)), float(np.linalg.norm(d[:3, 3]))


@dataclasses.dataclass
class StillSampler:
    """Automatic sampling.

    ``still_time_s``: how long before a sensor reading the flange must have stayed within ``still_deg`` /
    ``still_m`` of where it was.  ``min_motion_deg`` / ``min_motion_m``: how far the flange must have moved (either)
    since the last sample.  ``max_age_s``: the robot pose paired with a reading is at most this far from it in time.
    ``history_s``: how much robot history is kept, and how long a reading may wait for robot poses.
    """

    still_time_s: float = 0.5
    still_deg: float = 0.05
    still_m: float = 0.0005
    min_motion_deg: float = 5.0
    min_motion_m: float = 0.05
    max_age_s: float = 0.1
    history_s: float = 5.0
    samples: list[Sample] = dataclasses.field(default_factory=list)
    _stamps: list[int] = dataclasses.field(default_factory=list)
    _poses: list[np.ndarray] = dataclasses.field(default_factory=list)
    _pending: list[tuple] = dataclasses.field(default_factory=list)

    def add_robot(self, stamp_ns: int, T_base_flange: np.ndarray) -> list[Sample]:
        """Feed one robot pose; returns the samples that waiting readings made now that it is here."""
        k = bisect.bisect(self._stamps, stamp_ns)
        self._stamps.insert(k, int(stamp_ns))
        self._poses.insert(k, np.asarray(T_base_flange, dtype=float))
        cut = bisect.bisect(self._stamps, self._stamps[-1] - int(self.history_s * 1e9))
        del self._stamps[:cut], self._poses[:cut]
        ready = [p for p in self._pending if p[0] <= self._stamps[-1]]
        self._pending = [p for p in self._pending if p[0] > self._stamps[-1]
                         and p[0] > self._stamps[-1] - self.history_s * 1e9]
        return [s for s in (self._judge(*p) for p in ready) if s is not None]

    def add_sensor(self, stamp_ns: int, T_sensor_target: np.ndarray, covariance=None) -> Sample | None:
        """Feed one sensor reading (with its (6, 6) covariance, if its registration reported one); returns the new
        sample when this reading makes one now."""
        reading = (int(stamp_ns), np.asarray(T_sensor_target, dtype=float), covariance)
        if not self._stamps or reading[0] > self._stamps[-1]:
            self._pending.append(reading)  # judged once robot poses up to its stamp are in
            return None
        return self._judge(*reading)

    def _nearest(self, stamp_ns: int) -> int | None:
        k = bisect.bisect(self._stamps, stamp_ns)
        best = min((i for i in (k - 1, k) if 0 <= i < len(self._stamps)), key=lambda i: abs(self._stamps[i] - stamp_ns),
                   default=None)
        if best is None or abs(self._stamps[best] - stamp_ns) > self.max_age_s * 1e9:
            return None
        return best

    def _still_for(self, i: int) -> bool:
        """Whether the robot stayed within the still tolerance of pose ``i`` over the ``still_time_s`` before it."""
        begin = self._stamps[i] - int(self.still_time_s * 1e9)
        if not self._stamps or self._stamps[0] > begin:
            return False  # the history does not reach back that far
        T = self._poses[i]
        for j in range(i - 1, bisect.bisect_left(self._stamps, begin) - 2, -1):
            if j < 0:
                break
            rot, trans = pose_change(T, self._poses[j])
            if rot > self.still_deg or trans > self.still_m:
                return False
        return True

    def _judge(self, stamp_ns: int, T_sensor_target: np.ndarray, covariance=None) -> Sample | None:
        i = self._nearest(stamp_ns)
        if i is None or not self._still_for(i):
            return None
        if self.samples:
            rot, trans = pose_change(self.samples[-1].T_base_flange, self._poses[i])
            same_place = rot <= self.still_deg and trans <= self.still_m
            if same_place or (rot < self.min_motion_deg and trans < self.min_motion_m):
                return None
        return self._append(stamp_ns, self._poses[i], T_sensor_target, covariance)

    def _append(self, stamp_ns: int, T_robot: np.ndarray, T_sensor: np.ndarray, covariance=None) -> Sample:
        C = None if covariance is None else np.array(covariance, dtype=float).reshape(6, 6)
        s = Sample(int(stamp_ns), T_robot.copy(), np.asarray(T_sensor, dtype=float).copy(), C)
        self.samples.append(s)
        return s

    def take(self, stamp_ns: int, T_sensor_target: np.ndarray, covariance=None) -> Sample | None:
        """A sample now (a manual trigger), whatever the motion; None without a robot pose near ``stamp_ns``."""
        i = self._nearest(int(stamp_ns))
        return None if i is None else self._append(stamp_ns, self._poses[i], T_sensor_target, covariance)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_flange (N, 4, 4), T_sensor_target (N, 4, 4)) of the samples so far."""
        if not self.samples:
            return np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
        return (np.array([s.T_base_flange for s in self.samples]), np.array([s.T_sensor_target for s in self.samples]))

    def covariances(self) -> np.ndarray | None:
        """(N, 6, 6) the samples' reading covariances, or None unless every sample carries one."""
        if not self.samples or any(s.covariance is None for s in self.samples):
            return None
        return np.array([s.covariance for s in self.samples])
