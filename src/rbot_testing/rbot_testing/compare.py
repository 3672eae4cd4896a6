"""Compare what a node published with the truth: rotation error in degrees, translation error in millimetres.

    from rbot_testing.compare import compare_to_truth
    report = compare_to_truth(got["/my_node/transform"], truth_by_stamp, deg=0.5, mm=1.0)
    assert report.ok, report          # the message names the worst frame (its stamp), the counts and both limits

The error of an estimate ``T_est`` of ``T_true`` (both ``T_target_source``, 4x4, metres; CONVENTIONS.md) is
``E = inv(T_true) @ T_est``: its rotation angle (the geodesic distance on SO(3), in degrees) and the distance between
the two translations (in mm). A message is matched with the truth by its ``header.stamp`` in ns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def rotation_angle(R: np.ndarray) -> float:
    """The rotation angle of ``R (3, 3)`` in radians, in [0, π]: atan2(|vee(R - Rᵀ)| / 2, (tr R - 1) / 2), which,
    unlike acos of the trace alone, keeps its precision near 0 and π."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"a rotation matrix is (3, 3), got {R.shape}")
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    c = 0.5 * (np.trace(R) - 1.0)
    return math.atan2(s, c)


def as_matrix(value: Any) -> np.ndarray:
    """A ``(4, 4)`` transform from a 4x4 array, a Pose/PoseStamped or a Transform/TransformStamped message."""
    from rbot_msgs_py import geometry

    if isinstance(value, np.ndarray) or isinstance(value, list | tuple):
        T = np.asarray(value, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"a transform is (4, 4), got {T.shape}")
        return T
    for attr, convert in (("pose", geometry.pose_to_matrix), ("transform", geometry.transform_to_matrix)):
        if hasattr(value, attr):
            return convert(getattr(value, attr))
    if hasattr(value, "position") and hasattr(value, "orientation"):
        return geometry.pose_to_matrix(value)
    if hasattr(value, "translation") and hasattr(value, "rotation"):
        return geometry.transform_to_matrix(value)
    raise TypeError(f"cannot read a transform from a {type(value).__name__}")


def stamp_ns(msg: Any) -> int:
    """``msg.header.stamp`` in ns."""
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def transform_error(T_est: Any, T_true: Any) -> tuple[float, float]:
    """``(rotation error in degrees, translation error in mm)`` of ``T_est`` against ``T_true``."""
    A, B = as_matrix(T_est), as_matrix(T_true)
    E = np.linalg.solve(B, A)  # inv(T_true) @ T_est
    return math.degrees(rotation_angle(E[:3, :3])), 1000.0 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def assert_transform_close(actual: Any, expected: Any, *, deg: float, mm: float, what: str = "transform") -> None:
    """AssertionError saying both errors and both limits when ``actual`` is off by more than ``deg`` or ``mm``."""
    e_deg, e_mm = transform_error(actual, expected)
    if not (e_deg <= deg and e_mm <= mm):
        raise AssertionError(f"{what} is off by {e_deg:.4g} deg (limit {deg}) and {e_mm:.4g} mm (limit {mm})")


@dataclass(frozen=True, repr=False)
class TruthReport:
    """How a topic's messages compare with the truth; ``ok`` when every message had a truth frame at its stamp,
    each is within both limits and at least ``min_matched`` truth frames were answered. ``str()`` says how."""

    deg: float
    mm: float
    matched: int
    truth_frames: int
    unmatched_stamps: tuple[int, ...]
    errors_deg: np.ndarray = field(repr=False)
    errors_mm: np.ndarray = field(repr=False)
    stamps: tuple[int, ...] = field(repr=False)
    min_matched: int = 1

    @property
    def max_deg(self) -> float:
        return float(self.errors_deg.max(initial=0.0))

    @property
    def max_mm(self) -> float:
        return float(self.errors_mm.max(initial=0.0))

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.errors_deg**2))) if self.matched else float("nan")

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.errors_mm**2))) if self.matched else float("nan")

    @property
    def ok(self) -> bool:
        return (self.matched >= self.min_matched and not self.unmatched_stamps
                and self.max_deg <= self.deg and self.max_mm <= self.mm)

    def __str__(self) -> str:
        lines = [f"{self.matched} of {self.truth_frames} truth frames matched (need {self.min_matched}); "
                 f"{len(self.unmatched_stamps)} messages had no truth at their stamp"]
        if self.matched:
            worst = int(np.argmax(np.maximum(self.errors_deg / max(self.deg, 1e-300),
                                             self.errors_mm / max(self.mm, 1e-300))))
            lines.append(f"rotation: max {self.max_deg:.4g} deg, rms {self.rms_deg:.4g} deg (limit {self.deg} deg)")
            lines.append(f"translation: max {self.max_mm:.4g} mm, rms {self.rms_mm:.4g} mm (limit {self.mm} mm)")
            lines.append(f"worst frame: stamp {self.stamps[worst]} ns, {self.errors_deg[worst]:.4g} deg, "
                         f"{self.errors_mm[worst]:.4g} mm")
        return "\n".join(lines)

    __repr__ = __str__  # pytest shows an assertion message object by its repr: `assert report.ok, report`


def compare_to_truth(
    items: Sequence[Any], truth: Mapping[int, Any], *, deg: float, mm: float, min_fraction: float = 1.0,
    invert: bool = False,
) -> TruthReport:
    """Compare each message of ``items`` (messages, or a collector's ``(receive_ns, msg)`` pairs) with
    ``truth[stamp_ns(msg)]`` (``{stamp ns: 4x4 or message}``). ``min_fraction`` of the truth's frames must be
    matched (1.0: every frame answered); a message whose stamp is not in the truth is counted, never skipped.

    ``invert``: compare the inverse of each message with the truth. The translation error is that of the
    transform's own translation, so compare in the direction whose origin matters: a tracker 1.5 m away puts
    0.5 degree of rotation error into 13 mm at its own origin, but into well under 1 mm at the model's."""
    if deg <= 0 or mm <= 0:
        raise ValueError(f"tolerances must be > 0, got deg={deg}, mm={mm}")
    msgs = [m[1] if isinstance(m, tuple) else m for m in items]
    errs_deg, errs_mm, stamps, unmatched = [], [], [], []
    for msg in msgs:
        stamp = stamp_ns(msg)
        if stamp not in truth:
            unmatched.append(stamp)
            continue
        T = as_matrix(msg)
        e_deg, e_mm = transform_error(np.linalg.inv(T) if invert else T, truth[stamp])
        errs_deg.append(e_deg)
        errs_mm.append(e_mm)
        stamps.append(stamp)
    return TruthReport(deg, mm, len(stamps), len(truth), tuple(unmatched), np.array(errs_deg), np.array(errs_mm),
                       tuple(stamps), max(1, math.ceil(min_fraction * len(truth))))
