"""How late a node's outputs are, said on ``/diagnostics`` (issue 22 §1: under load a timing bound cannot always
hold, and then the node says so).

Every node with a processing path keeps, for each window (the :data:`WINDOW_S` seconds between two of its timing
statuses, the diagnostics period; each event is counted in exactly one window):

- **processing latency**: the time from an input's receipt (its callback) to its output published, in ms, on the
  monotonic clock; an output over ``late_after_ms`` is *late*;
- **input age**: how old the input was when it arrived, ``now - header.stamp`` on the node's clock (the transport's
  and the sender's lateness). Skipped when the stamp is zero or the node's clock reads zero (``use_sim_time`` with
  no ``/clock`` yet). It includes the sensor driver's own delay, the clock offset between two hosts, and for a bag
  replayed without ``--clock`` the age of the recording, so it is reported (and counted against the same bound)
  but does not raise the level: it says where the time went;
- **overtaken inputs**: inputs dropped because a newer one arrived first (icp_node's newest-scan-only rule).

Once per window a status named ``"<node>: timing"`` goes out on ``/diagnostics``, stamped with the system clock
(lateness is wall-clock time, whatever ``use_sim_time`` says; no input's stamp is reused, so that a reader keying
statuses by input stamp never mistakes it for a result's): WARN ``late: K of N outputs over B ms in the last window
(1 s; p99 X ms, max Y ms)`` when any output was late, else OK; its values are :meth:`WindowSummary.values`. A window
without any input publishes nothing, except one OK after a WARN, so a WARN does not stay on a quiet node.

:class:`LatenessWindow` is the arithmetic (no ROS); :class:`Lateness` declares the node's ``late_after_ms``
parameter, feeds the window and publishes. A node calls :meth:`Lateness.received` in its input callback,
:meth:`Lateness.answered` once the output is published, and :meth:`Lateness.overtaken` for an input it drops.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from rbot_msgs_py.node_utils import OK, WARN, Diagnostics, Parameters

__all__ = ["WINDOW_S", "MAX_EVENTS", "percentile", "WindowSummary", "LatenessWindow", "Lateness"]

#: The window, and how often the timing status is published (diagnostic_updater's default period).
WINDOW_S = 1.0
#: Events of each kind kept per window at most (a 1 kHz input fills a tenth of it): memory stays bounded at any
#: rate; beyond it the figures are those of the newest MAX_EVENTS.
MAX_EVENTS = 10_000


def percentile(ordered: list[float], q: float) -> float:
    """The ``q``-th percentile (0..100) of ascending ``ordered``, interpolated linearly between the two nearest
    ranks (Hyndman & Fan's type 7, numpy's default ``method="linear"``); NaN for no values."""
    if not ordered:
        return math.nan
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


@dataclasses.dataclass(frozen=True)
class WindowSummary:
    """The figures of one window against the bound ``late_after_ms``; NaN where the window had no value."""

    late_after_ms: float
    window_s: float
    outputs: int
    late_outputs: int
    processing_p50_ms: float
    processing_p99_ms: float
    processing_max_ms: float
    inputs_aged: int  # inputs with a usable stamp
    late_inputs: int  # of those, older than late_after_ms on arrival
    input_age_p50_ms: float
    input_age_p99_ms: float
    input_age_max_ms: float
    overtaken: int

    @property
    def empty(self) -> bool:
        return self.outputs == 0 and self.inputs_aged == 0 and self.overtaken == 0

    @property
    def level(self) -> int:
        return WARN if self.late_outputs else OK

    @property
    def message(self) -> str:
        b, w = f"{self.late_after_ms:g} ms", f"{self.window_s:.2g} s"
        if self.late_outputs:
            parts = [f"late: {self.late_outputs} of {self.outputs} outputs over {b} in the last window "
                     f"({w}; p99 {self.processing_p99_ms:.3g} ms, max {self.processing_max_ms:.3g} ms)"]
        elif self.outputs:
            parts = [f"on time: {self.outputs} outputs within {b} in the last {w} (p99 {self.processing_p99_ms:.3g}"
                     " ms)"]
        else:
            parts = [f"no output in the last {w}"]
        if self.late_inputs:
            parts.append(f"{self.late_inputs} of {self.inputs_aged} inputs arrived more than {b} after their stamp "
                         f"(max {self.input_age_max_ms:.4g} ms)")
        if self.overtaken:
            parts.append(f"{self.overtaken} inputs overtaken by newer ones, not answered")
        return "; ".join(parts)

    def values(self) -> list[tuple[str, Any]]:
        """The status's key/values: every field, in the order above."""
        return [(f.name, getattr(self, f.name)) for f in dataclasses.fields(self)]


class LatenessWindow:
    """Processing latencies, input ages and overtaken inputs since the last :meth:`drain`; thread-safe (inputs
    arrive on one thread, outputs may be published on another).

    Each event is counted in exactly one window, even when the timer that drains it runs late under load (a
    sliding window would then miss some events and count others twice). At most ``max_events`` of each kind are
    kept (the newest), so memory is bounded at any input rate.
    """

    def __init__(self, start_ns: int = 0, max_events: int = MAX_EVENTS) -> None:
        self._lock = threading.Lock()
        self._start_ns = int(start_ns)
        self._processing: deque[tuple[int, float]] = deque(maxlen=max_events)  # (monotonic ns when done, ms)
        self._ages: deque[tuple[int, float]] = deque(maxlen=max_events)  # (monotonic ns of receipt, ms)
        self._overtaken: deque[tuple[int, float]] = deque(maxlen=max_events)  # (monotonic ns, 1)

    def add_processing(self, t_ns: int, latency_ms: float) -> None:
        with self._lock:
            self._processing.append((t_ns, float(latency_ms)))

    def add_age(self, t_ns: int, age_ms: float) -> None:
        with self._lock:
            self._ages.append((t_ns, float(age_ms)))

    def add_overtaken(self, t_ns: int) -> None:
        with self._lock:
            self._overtaken.append((t_ns, 1.0))

    def drain(self, now_ns: int, late_after_ms: float) -> WindowSummary:
        """The events up to ``now_ns`` since the last drain, against ``late_after_ms``; they are then forgotten
        (later ones stay for the next window)."""
        with self._lock:
            processing = _take(self._processing, now_ns)
            ages = _take(self._ages, now_ns)
            overtaken = len(_take(self._overtaken, now_ns))
            window_s, self._start_ns = max(0, now_ns - self._start_ns) / 1e9, now_ns
        processing.sort()
        ages.sort()
        return WindowSummary(
            late_after_ms=float(late_after_ms), window_s=window_s,
            outputs=len(processing), late_outputs=sum(1 for ms in processing if ms > late_after_ms),
            processing_p50_ms=percentile(processing, 50), processing_p99_ms=percentile(processing, 99),
            processing_max_ms=processing[-1] if processing else math.nan,
            inputs_aged=len(ages), late_inputs=sum(1 for ms in ages if ms > late_after_ms),
            input_age_p50_ms=percentile(ages, 50), input_age_p99_ms=percentile(ages, 99),
            input_age_max_ms=ages[-1] if ages else math.nan, overtaken=overtaken)


def _take(events: deque[tuple[int, float]], now_ns: int) -> list[float]:
    """Pop the ``(t_ns, value)`` events up to ``now_ns`` (appended in time order) and return their values.

    Two threads may append a few microseconds out of order; an earlier event behind a later one then waits for the
    next window: it is never lost nor counted twice."""
    out = []
    while events and events[0][0] <= now_ns:
        out.append(events.popleft()[1])
    return out


def _positive(v: float) -> str | None:
    return None if math.isfinite(v) and v > 0 else f"must be a finite number of milliseconds > 0; got {v}"


class Lateness:
    """A node's ``late_after_ms`` parameter and its ``"<node>: timing"`` status; see the module docstring.

    ``bounds`` says, for the parameter's description, what receipt and output mean for this node.
    """

    def __init__(self, node: Node, params: Parameters, *, default_ms: float, bounds: str,
                 window_s: float = WINDOW_S) -> None:
        params.declare("late_after_ms", float(default_ms), f"Milliseconds: {bounds} An output later than this is "
                       "counted late and the node's '<node>: timing' status on /diagnostics says WARN (once per "
                       f"{window_s:g} s, with p50/p99/max); inputs older than this on arrival (now - header.stamp) "
                       "are counted too. Under load, set the bound you accept.", floating_range=(0.0, math.inf),
                       check=_positive)
        self._params = params
        self._clock = node.get_clock()  # ROS time: the clock the senders' stamps are on (sim time with /clock)
        self._sim = self._clock.ros_time_is_active  # looked at once per window: asking costs microseconds
        self._wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.window = LatenessWindow(time.monotonic_ns())
        self._diag = Diagnostics(node, "timing")
        self._warned = False
        # A steady timer: with use_sim_time and no /clock, a ROS-time timer would never fire.
        self._timer = node.create_timer(window_s, self.report, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def received(self, stamp: Time) -> int:
        """Note an input's receipt (call first thing in its callback); returns the receipt time to give
        :meth:`answered` (``time.monotonic_ns()``)."""
        t = time.monotonic_ns()
        stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if stamp_ns > 0:
            # Without sim time ROS time is the system clock; time.time_ns() reads it 100x cheaper than now().
            now_ns = self._clock.now().nanoseconds if self._sim else time.time_ns()
            if now_ns > 0:  # zero: sim time whose /clock has not started
                self.window.add_age(t, (now_ns - stamp_ns) / 1e6)
        return t

    def answered(self, received_ns: int) -> float:
        """Note an output published for the input received at ``received_ns``; returns its latency in ms."""
        t = time.monotonic_ns()
        latency_ms = (t - received_ns) / 1e6
        self.window.add_processing(t, latency_ms)
        return latency_ms

    def answered_ms(self, latency_ms: float) -> None:
        """Note an output whose latency the node measured itself (icp_node's ``latency_ms``)."""
        self.window.add_processing(time.monotonic_ns(), latency_ms)

    def overtaken(self) -> None:
        """Note an input dropped unanswered because a newer one arrived first."""
        self.window.add_overtaken(time.monotonic_ns())

    def report(self) -> WindowSummary | None:
        """Publish the window's status (the timer calls it); returns what it published, or None."""
        s = self.window.drain(time.monotonic_ns(), self._params.value("late_after_ms"))
        self._sim = self._clock.ros_time_is_active  # use_sim_time set at runtime counts from the next window
        if s.empty and not self._warned:
            return None
        self._warned = s.level == WARN
        message = s.message if not s.empty else f"no input in the last {s.window_s:.2g} s"
        self._diag.publish(s.level, message, s.values(), self._wall.now().to_msg())
        return s
