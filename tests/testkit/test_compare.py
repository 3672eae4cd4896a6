"""rbot_testing.compare against scipy: the rotation angle and the error of a transform, read from 4x4 arrays and
from messages written field by field with scipy's quaternion (tests/_reference.py), and the truth report's
verdicts on planted errors (the limits are the requirement: degrees and millimetres, every frame answered)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from _reference import scipy_transform
from geometry_msgs.msg import PoseStamped
from scipy.spatial.transform import Rotation

from rbot_testing.compare import as_matrix, assert_transform_close, compare_to_truth, rotation_angle, transform_error

RNG = np.random.default_rng(20)


def _T(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _stamped(T: np.ndarray, stamp: int):
    msg = scipy_transform(T, "model", "tracker")
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
    return msg


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, math.pi - 1e-6, math.pi])
def test_rotation_angle_is_scipys_magnitude(angle):
    for _ in range(20):
        axis = RNG.normal(size=3)
        r = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle)
        assert rotation_angle(r.as_matrix()) == pytest.approx(r.magnitude(), abs=1e-12)


def test_transform_error_in_degrees_and_millimetres():
    for _ in range(50):
        T_true = _T(RNG.normal(size=3), RNG.normal(size=3))
        d_rot, d_t = Rotation.from_rotvec(RNG.normal(size=3) * 0.01), RNG.normal(size=3) * 0.002
        T_est = T_true.copy()
        T_est[:3, :3] = T_true[:3, :3] @ d_rot.as_matrix()
        T_est[:3, 3] += d_t
        deg, mm = transform_error(T_est, T_true)
        assert deg == pytest.approx(math.degrees(d_rot.magnitude()), rel=1e-9)
        assert mm == pytest.approx(1000 * np.linalg.norm(d_t), rel=1e-9)


def test_messages_are_read_as_their_transform():
    T = _T([0.3, -1.2, 2.5], [0.1, -0.2, 1.5])
    tf = scipy_transform(T, "a", "b")
    pose = PoseStamped()
    p, q = tf.transform.translation, tf.transform.rotation
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = p.x, p.y, p.z
    pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = (
        q.x, q.y, q.z, q.w)
    for value in (tf, tf.transform, pose, pose.pose):
        np.testing.assert_allclose(as_matrix(value), T, atol=1e-12)
    with pytest.raises(TypeError, match="str"):
        as_matrix("not a transform")
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        as_matrix(np.eye(3))


def test_assert_transform_close_names_both_errors_and_limits():
    T = _T([0.1, 0.2, 0.3], [0, 0, 1])
    off = T.copy()
    off[:3, 3] += [0.002, 0, 0]  # 2 mm
    assert_transform_close(off, T, deg=0.1, mm=2.5)
    with pytest.raises(AssertionError, match=r"T_model_tracker is off by \S+ deg \(limit 0.1\) and 2 mm \(limit 1.5\)"):
        assert_transform_close(off, T, deg=0.1, mm=1.5, what="T_model_tracker")


def _truth(n=30):
    start = 1_797_000_000_000_000_000
    return {start + k * 16_666_667: _T(RNG.normal(size=3), RNG.normal(size=3) * 0.1) for k in range(n)}


def test_truth_report_passes_exact_answers_and_names_the_worst_frame():
    truth = _truth()
    stamps = sorted(truth)
    msgs = [(0, _stamped(truth[s], s)) for s in stamps]  # collector items: (receive_ns, msg)
    report = compare_to_truth(msgs, truth, deg=0.01, mm=0.01)
    assert report.ok and report.matched == len(truth) and report.max_mm < 1e-9, report

    bad = truth[stamps[7]] @ _T([0, 0, math.radians(0.6)], [0, 0.0004, 0])  # 0.6 deg, 0.4 mm at frame 7
    msgs[7] = (0, _stamped(bad, stamps[7]))
    report = compare_to_truth(msgs, truth, deg=0.5, mm=1.0)
    assert not report.ok
    assert report.max_deg == pytest.approx(0.6, rel=1e-6) and report.max_mm == pytest.approx(0.4, rel=1e-6)
    assert f"worst frame: stamp {stamps[7]} ns" in str(report), report
    assert compare_to_truth(msgs, truth, deg=0.7, mm=1.0).ok


def test_truth_report_counts_missing_and_unknown_stamps():
    truth = _truth()
    stamps = sorted(truth)
    msgs = [_stamped(truth[s], s) for s in stamps[:27]]  # 3 frames not answered
    assert not compare_to_truth(msgs, truth, deg=1, mm=1).ok
    assert compare_to_truth(msgs, truth, deg=1, mm=1, min_fraction=0.9).ok
    stray = _stamped(truth[stamps[0]], stamps[0] + 1)  # a stamp the truth does not have
    report = compare_to_truth([*msgs, stray], truth, deg=1, mm=1, min_fraction=0.9)
    assert not report.ok and report.unmatched_stamps == (stamps[0] + 1,)
    assert "1 messages had no truth at their stamp" in str(report)
    with pytest.raises(ValueError, match="tolerances"):
        compare_to_truth(msgs, truth, deg=0, mm=1)


def test_invert_compares_the_inverse_at_the_other_origin():
    """A 0.5 degree error about the model's origin, 1.5 m from the tracker: ~0 mm at the model's origin (invert),
    the chord of the tracker's origin about the rotation axis at the other."""
    T_tracker_model = _T([0.2, -1.4, 0.1], [0.1, -0.05, 1.5])
    est = T_tracker_model @ _T([math.radians(0.5), 0, 0], [0, 0, 0])  # rotated about the model's origin
    msg = _stamped(np.linalg.inv(est), 5)  # the node publishes T_model_tracker
    report = compare_to_truth([msg], {5: T_tracker_model}, deg=1.0, mm=1.0, invert=True)
    assert report.ok and report.max_mm < 1e-9 and report.max_deg == pytest.approx(0.5), report
    flipped = compare_to_truth([msg], {5: np.linalg.inv(T_tracker_model)}, deg=1.0, mm=1.0)
    t = np.linalg.inv(T_tracker_model)[:3, 3]  # the tracker's origin in the model frame, moved by the rotation
    lever = np.linalg.norm(t - t[0] * np.array([1.0, 0, 0]))  # its distance from the rotation's (x) axis
    chord = 2 * lever * math.sin(math.radians(0.5) / 2) * 1000
    assert not flipped.ok and flipped.max_mm == pytest.approx(chord, rel=1e-9), flipped
