"""JointState merging and reordering, checked by hand-built expectations."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from rbot_msgs_py.joint_state import JointStateError, JointStateMerger, JointStateUpdate, joint_state_to_vector

JOINTS = ["shoulder", "elbow", "wrist", "gripper"]


def js(names, position=(), velocity=(), effort=(), sec=0, nanosec=0):
    return JointState(header=Header(stamp=Time(sec=sec, nanosec=nanosec)), name=list(names),
                      position=list(position), velocity=list(velocity), effort=list(effort))


def test_partial_messages_in_any_order_merge():
    m = JointStateMerger(JOINTS)
    assert np.isnan(m.positions).all() and np.isnan(m.velocities).all() and not m.complete and m.stamp_ns is None
    u = m.update(js(["wrist", "shoulder"], [0.3, 0.1], [3.0, 1.0], sec=1))
    assert isinstance(u, JointStateUpdate)
    assert u.updated == ("shoulder", "wrist") and u.unknown_names == () and u.stamp_ns == 1_000_000_000
    assert not u.complete
    np.testing.assert_array_equal(m.positions, [0.1, np.nan, 0.3, np.nan])
    np.testing.assert_array_equal(m.velocities, [1.0, np.nan, 3.0, np.nan])
    assert m.missing == ("elbow", "gripper")
    # a second publisher: gripper only, positions without velocities
    u = m.update(js(["gripper", "elbow"], [0.04, 0.2], sec=1, nanosec=5))
    assert u.complete and m.complete and u.updated == ("elbow", "gripper")
    np.testing.assert_array_equal(m.positions, [0.1, 0.2, 0.3, 0.04])
    np.testing.assert_array_equal(m.velocities, [1.0, np.nan, 3.0, np.nan])
    # a newer arm message overwrites only its joints
    m.update(js(["shoulder", "elbow", "wrist"], [1.1, 1.2, 1.3], [0, 0, 0], sec=2))
    np.testing.assert_array_equal(m.positions, [1.1, 1.2, 1.3, 0.04])
    assert m.stamp_ns == 2_000_000_000


def test_returned_arrays_are_copies():
    m = JointStateMerger(JOINTS)
    m.update(js(JOINTS, [1, 2, 3, 4]))
    p = m.positions
    p[:] = 0
    np.testing.assert_array_equal(m.positions, [1, 2, 3, 4])


def test_unknown_names_are_reported_not_errors():
    m = JointStateMerger(JOINTS)
    u = m.update(js(["camera_tilt", "elbow", "fan"], [9.0, 0.5, 1.0]))
    assert u.unknown_names == ("camera_tilt", "fan") and u.updated == ("elbow",)
    np.testing.assert_array_equal(m.positions, [np.nan, 0.5, np.nan, np.nan])


@pytest.mark.parametrize("bad, match", [
    (js(["elbow", "wrist"], [0.1]), r"2 names but 1 position"),
    (js(["elbow"], [0.1], [1.0, 2.0]), r"1 names but 2 velocity"),
    (js(["elbow"], [0.1], [], [1.0, 2.0]), r"1 names but 2 effort"),
    (js(["elbow", "wrist"], [0.1, np.nan]), r"position is not finite for \['wrist'\]"),
    (js(["elbow"], [0.1], [np.inf]), r"velocity is not finite for \['elbow'\]"),
    (js(["elbow", "elbow"], [0.1, 0.2]), r"\['elbow'\] appear more than once"),
])
def test_invalid_messages_raise_and_leave_state_untouched(bad, match):
    m = JointStateMerger(JOINTS)
    m.update(js(JOINTS, [1, 2, 3, 4], sec=3))
    with pytest.raises(JointStateError, match=match):
        m.update(bad)
    np.testing.assert_array_equal(m.positions, [1, 2, 3, 4])
    assert m.stamp_ns == 3_000_000_000


def test_merger_rejects_bad_joint_lists():
    for names in ([], ["a", "a"], ["a", ""]):
        with pytest.raises(JointStateError):
            JointStateMerger(names)


def test_joint_state_to_vector_reorders():
    msg = js(["gripper", "wrist", "extra", "shoulder", "elbow"], [4, 3, 99, 1, 2], [40, 30, 990, 10, 20])
    pos, vel = joint_state_to_vector(msg, JOINTS)
    np.testing.assert_array_equal(pos, [1, 2, 3, 4])
    np.testing.assert_array_equal(vel, [10, 20, 30, 40])
    pos, vel = joint_state_to_vector(js(JOINTS[::-1], [4, 3, 2, 1]), JOINTS)
    np.testing.assert_array_equal(pos, [1, 2, 3, 4])
    assert vel is None
    with pytest.raises(JointStateError, match=r"lacks joints \['gripper'\]"):
        joint_state_to_vector(js(JOINTS[:3], [1, 2, 3]), JOINTS)
    with pytest.raises(JointStateError, match="no positions"):
        joint_state_to_vector(js(JOINTS, [], [1, 2, 3, 4]), JOINTS)
    with pytest.raises(JointStateError, match="not finite"):
        joint_state_to_vector(js(JOINTS, [1, 2, np.nan, 4]), JOINTS)
