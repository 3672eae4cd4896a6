"""builtin_interfaces/Time <-> int ns, against rclpy.time.Time (which we did not write)."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given
from hypothesis import strategies as st
from rclpy.time import Time as RclpyTime

from rbot_msgs_py.time import MAX_NS, TimeError, ns_to_time, time_to_ns


@given(st.integers(0, MAX_NS))
def test_round_trip_and_rclpy_agree(ns):
    t = ns_to_time(ns)
    assert 0 <= t.nanosec < 1_000_000_000
    assert time_to_ns(t) == ns
    assert RclpyTime.from_msg(t).nanoseconds == ns
    ref = RclpyTime(nanoseconds=ns).to_msg()
    assert (t.sec, t.nanosec) == (ref.sec, ref.nanosec)


def test_known_values_and_numpy_ints():
    assert time_to_ns(Time(sec=1, nanosec=5)) == 1_000_000_005
    t = ns_to_time(np.int64(2_500_000_000))
    assert (t.sec, t.nanosec) == (2, 500_000_000)
    assert time_to_ns(ns_to_time(MAX_NS)) == MAX_NS


@pytest.mark.parametrize("bad", [-1, MAX_NS + 1, 1.5, True, "3"])
def test_ns_to_time_rejects(bad):
    with pytest.raises(TimeError):
        ns_to_time(bad)


def test_time_to_ns_rejects_negative_and_unnormalised():
    with pytest.raises(TimeError, match="negative"):
        time_to_ns(Time(sec=-1, nanosec=0))
    with pytest.raises(TimeError, match=r"\[0, 1e9\)"):
        time_to_ns(Time(sec=0, nanosec=1_000_000_000))
