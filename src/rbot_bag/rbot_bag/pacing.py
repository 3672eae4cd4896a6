"""The paced publishing loop of ``rbot-bag play`` and the figures that explain its timing.

Schedule: message *i* is due at ``wall0 + (t_i - bag0) / rate`` on the monotonic clock. The loop sleeps until
about ``spin_margin`` before the due time and busy-waits the rest, then publishes; every control change
(pause, rate, seek, play next) re-anchors ``(wall0, bag0)`` at the current bag time. The timing error of a
message is (time ``publish()`` was called - due time).
"""

from __future__ import annotations

import bisect
import gc
import os
import threading
import time
from typing import Any

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError

from rbot_bag.play_options import PlayOptionError


def _runqueue_wait_ns() -> int | None:
    """This thread's total time runnable but not running (Linux schedstat), or None where unavailable."""
    try:
        with open("/proc/thread-self/schedstat", "rb") as fh:
            return int(fh.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None


class _GcTimer:
    """Total time spent in garbage collections while installed (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.total_ns = 0
        self._start = 0

    def __call__(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter_ns()
        else:
            self.total_ns += time.perf_counter_ns() - self._start


def _set_realtime(priority: int) -> tuple[int, Any] | None:
    """Put the calling thread under SCHED_FIFO ``priority``; returns what to restore. PlayOptionError if refused."""
    if not priority:
        return None
    if not 1 <= priority <= 99:
        raise PlayOptionError(f"realtime priority must be 1..99, got {priority}")
    try:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        raise PlayOptionError(f"cannot use SCHED_FIFO priority {priority}: {exc} (needs CAP_SYS_NICE)") from exc
    return previous


class _Watch:
    """What explains a playback's timing, measured around it: wall time, the publishing thread's wait for a CPU
    (runqueue), time in the garbage collector; and SCHED_FIFO ``realtime_priority`` for its duration."""

    def __init__(self, realtime_priority: int) -> None:
        self.realtime_priority = realtime_priority
        self.gc_timer = _GcTimer()
        self.wall_s = 0.0
        self.runqueue_wait_ms = float("nan")
        self.gc_ms = 0.0

    def __enter__(self) -> _Watch:
        self._restore = _set_realtime(self.realtime_priority)
        gc.callbacks.append(self.gc_timer)
        self._wait0 = _runqueue_wait_ns()
        self._wall0 = time.perf_counter_ns()
        return self

    def __exit__(self, *exc: object) -> None:
        wait1 = _runqueue_wait_ns()
        gc.callbacks.remove(self.gc_timer)
        if self._restore is not None:
            os.sched_setscheduler(0, self._restore[0], self._restore[1])
        self.wall_s = (time.perf_counter_ns() - self._wall0) / 1e9
        if self._wait0 is not None and wait1 is not None:
            self.runqueue_wait_ms = (wait1 - self._wait0) / 1e6
        self.gc_ms = self.gc_timer.total_ns / 1e6


def _sleep_until(target_ns: int, spin_margin_ns: int) -> None:
    remaining = target_ns - time.perf_counter_ns()
    if remaining > spin_margin_ns:
        time.sleep((remaining - spin_margin_ns) / 1e9)
    while time.perf_counter_ns() < target_ns:
        pass


def _publish_when_acked(pub: Any, data: bytes, stop: threading.Event, timeout: float = 60.0) -> None:
    """Flow control for KEEP_ALL: the writer's queue is full of unacknowledged samples (the middleware gave up
    after its blocking time); wait for the readers to acknowledge, then publish again."""
    deadline = time.monotonic() + timeout
    while True:
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=0.5))
        try:
            pub.publish(data)
            return
        except RCLError:
            if stop.is_set() or time.monotonic() > deadline:
                raise PlayOptionError(
                    f"{pub.topic_name}: the subscribers acknowledged nothing for {timeout} s "
                    "(use --lossy, or a best_effort QoS override, for readers that cannot "
                    "keep up)"
                ) from None


class _Run:
    """One pass of the publishing loop over ``schedule``, obeying the player's :class:`PlaybackControl`.

    The schedule is anchored: message *i* is due at ``wall0 + (t_i - bag0) / rate``; every control change
    (pause, rate, seek, play next) re-anchors ``(wall0, bag0)`` at the current bag time.
    """

    def __init__(
        self, player: Any, schedule: list[tuple], fast: bool, margin_ns: int, read_ahead: int, stop: threading.Event
    ) -> None:
        self.player, self.schedule, self.fast, self.margin, self.stop = player, schedule, fast, margin_ns, stop
        self.control = player.control
        self.names = player.bag.channel_topics
        self.pubs = {cid: player.publishers[t] for cid, t in self.names.items() if t in player.publishers}
        self.counts = {t: 0 for t in player.publishers}
        self.late = {t: 0 for t in player.publishers}
        self.late_ns = 2**62
        self.latched = player.latched_history()
        self.republished = {t: 0 for t in self.latched}
        self.times = [e[0] for e in schedule]
        self.errors = np.empty(len(schedule), dtype=np.int64)
        self.n_err = 0
        self.read_ahead = read_ahead
        self.ahead: dict[int, bytes] = {}
        self.done = False
        self.idx = 0
        self.bag0 = schedule[0][0]
        self.wall0 = time.perf_counter_ns()

    def bag_now(self) -> int:
        if self.control.paused or self.idx >= len(self.schedule) and self.done:
            return self.bag0
        return self.bag0 + int((time.perf_counter_ns() - self.wall0) * self.control.rate)

    def _anchor(self, bag_time: int) -> None:
        self.bag0, self.wall0 = bag_time, time.perf_counter_ns()

    def _payload(self, i: int) -> bytes:
        data = self.ahead.pop(i, None)
        if data is None:  # refill the read-ahead queue: copy the next payloads out of the bag now
            data_of = self.player.bag.data
            self.ahead = {
                j: data_of(self.schedule[j]) for j in range(i + 1, min(i + self.read_ahead, len(self.schedule)))
            }
            data = data_of(self.schedule[i])
        return data

    def _publish(self, i: int) -> None:
        entry = self.schedule[i]
        pub, data = self.pubs[entry[1]], self._payload(i)
        try:
            pub.publish(data)
        except RCLError:
            _publish_when_acked(pub, data, self.stop)
        self.counts[self.names[entry[1]]] += 1

    def _republish_latched(self, bag_time: int) -> None:
        """Publish, once, the last message before ``bag_time`` of each transient-local topic (see
        :meth:`Player.latched_history`): what a subscriber joining at that moment of the recording would have got."""
        for topic, (times, entries) in self.latched.items():
            j = bisect.bisect_left(times, bag_time) - 1
            if j >= 0:
                data, pub = self.player.bag.data(entries[j]), self.pubs[entries[j][1]]
                try:
                    pub.publish(data)
                except RCLError:
                    _publish_when_acked(pub, data, self.stop)
                self.republished[topic] += 1

    def _requests(self) -> None:
        """Carry out queued play-next / burst / seek requests (called with the control's lock held)."""
        control = self.control
        while control.requests:
            req = control.requests.popleft()
            if req.kind == "seek":
                ok = self.times[0] <= req.value <= self.times[-1]
                if ok:
                    self.idx = bisect.bisect_left(self.times, req.value)
                    self._republish_latched(req.value)
                    self._anchor(req.value)
                req.result = ok
            elif req.kind in ("next", "burst"):
                n = 1 if req.kind == "next" else max(0, int(req.value))
                sent = 0
                if control.paused:
                    while sent < n and self.idx < len(self.schedule):
                        self._publish(self.idx)
                        self._anchor(self.times[self.idx])
                        self.idx += 1
                        sent += 1
                req.result = sent if req.kind == "burst" else sent == 1
            req.done.set()

    def play_once(self) -> None:
        self.idx = 0
        self._republish_latched(self.times[0])
        self._anchor(self.times[0])
        control = self.control
        while self.idx < len(self.schedule) and not self.stop.is_set():
            with control.cond:
                if control.requests:
                    self._requests()
                if control.paused:
                    control.cond.wait(0.05)
                    self._anchor(self.times[min(self.idx, len(self.times) - 1)] if self.idx else self.bag0)
                    continue
                version, rate = control.version, control.rate
            if self.idx >= len(self.schedule):
                break
            if not self.fast:
                target = self.wall0 + int((self.times[self.idx] - self.bag0) / rate)
                if not self._wait(target, version):
                    self._anchor(self.bag_now_at(rate))
                    continue
                if self.n_err == len(self.errors):
                    self.errors = np.resize(self.errors, 2 * len(self.errors) + 16)
                error = self.errors[self.n_err] = time.perf_counter_ns() - target
                self.n_err += 1
                if error > self.late_ns:
                    self.late[self.names[self.schedule[self.idx][1]]] += 1
            self._publish(self.idx)
            self.idx += 1
        with control.cond:  # answer what came in at the very end
            self._requests()

    def bag_now_at(self, rate: float) -> int:
        return self.bag0 + int((time.perf_counter_ns() - self.wall0) * rate)

    def _wait(self, target_ns: int, version: int) -> bool:
        """Sleep, then spin, until ``target_ns``; False as soon as the controls change (or stop is set)."""
        control = self.control
        while True:
            remaining = target_ns - time.perf_counter_ns()
            if remaining <= self.margin:
                break
            with control.cond:
                if control.version != version:
                    return False
                control.cond.wait(min((remaining - self.margin) / 1e9, 0.1))
                if control.version != version:
                    return False
            if self.stop.is_set():
                return False
        while time.perf_counter_ns() < target_ns:
            pass
        return control.version == version
