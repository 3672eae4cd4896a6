"""builtin_interfaces/Time <-> integer nanoseconds.

Integer nanoseconds (Python int, never float: a float64 loses nanoseconds after about 104 days) are how stamps
travel inside rbot. A Time message holds ``sec`` (int32) and ``nanosec`` (uint32, < 1e9); ROS time is never
negative (rclpy.time.Time refuses negative nanoseconds), so neither function accepts a negative time.
"""
from __future__ import annotations

import numbers

from builtin_interfaces.msg import Time

__all__ = ["TimeError", "time_to_ns", "ns_to_time", "NS_PER_S", "MAX_NS"]

NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1
#: The latest stamp a Time message can hold: sec = 2**31 - 1, nanosec = 999_999_999.
MAX_NS = _INT32_MAX * NS_PER_S + NS_PER_S - 1


class TimeError(ValueError):
    """A time is negative, too large for builtin_interfaces/Time, or not normalised."""


def time_to_ns(stamp: Time) -> int:
    """Nanoseconds since the epoch of a builtin_interfaces/Time: ``sec * 10**9 + nanosec``.

    Raises TimeError for a negative ``sec`` or a non-normalised ``nanosec`` (>= 1e9).
    """
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0:
        raise TimeError(f"Time.sec is negative ({sec}); ROS time starts at 0")
    if not 0 <= nanosec < NS_PER_S:
        raise TimeError(f"Time.nanosec must be in [0, 1e9), got {nanosec} (sec={sec})")
    return sec * NS_PER_S + nanosec


def ns_to_time(ns: int) -> Time:
    """A builtin_interfaces/Time for ``ns`` integer nanoseconds since the epoch.

    ns: int (numpy integers accepted; floats and bools refused, so no nanosecond is silently rounded).
    Raises TimeError if ns is negative or later than MAX_NS (``sec`` is an int32).
    """
    if isinstance(ns, bool) or not isinstance(ns, numbers.Integral):
        raise TimeError(f"time must be integer nanoseconds, got {type(ns).__name__} {ns!r}")
    ns = int(ns)
    if ns < 0:
        raise TimeError(f"time must not be negative, got {ns} ns")
    if ns > MAX_NS:
        raise TimeError(f"{ns} ns does not fit builtin_interfaces/Time (int32 sec; max {MAX_NS} ns)")
    sec, nanosec = divmod(ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)
