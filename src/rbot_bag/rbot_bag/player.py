"""``rbot-bag play``: publish a bag's raw CDR bytes on its topics, paced by the recorded receive times.

Schedule: message *i* is due at ``t0 + (log_time_i - log_time_first - start_offset) / rate`` on the
monotonic clock, where ``t0`` is when playback starts (after ``delay`` and ``wait_for_subscribers``). The
player sleeps until about ``spin_margin`` before the due time and busy-waits the rest, then publishes. The
timing error of a message is (time ``publish()`` was called − due time); the summary gives its p50/p99/max.

Where lateness comes from: the summary also gives how long the publishing thread was runnable but waiting for
a CPU (``runqueue_wait_ms``, from Linux ``/proc/thread-self/schedstat``) and how long the garbage collector ran
(``gc_ms``) during playback. On a loaded machine a p99 of tens of ms with a p50 of a few µs is the scheduler
(a pure sleep+spin loop without ROS shows the same tail; see benchmarks/bench_bags.py), not the player, which
does no I/O while it waits: a message's bytes are copied out of the memory-mapped bag (chunks are decompressed
when the bag is opened) before the wait for its due time. ``realtime_priority`` (off by default; needs
CAP_SYS_NICE) runs the publishing thread under SCHED_FIFO for the playback.

QoS: each topic is offered the recorded profile (reliable if every recorded publisher was, transient local if
every one was, so a latched topic stays latched). Volatile topics get a history of at least 100, so a fast
replay does not overwrite samples in the writer queue; ``qos_overrides`` replaces any field per topic.
"""
from __future__ import annotations

import dataclasses
import gc
import os
import pathlib
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
import yaml
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from rbot_bag.storage import BagContents, open_bag
from rbot_bag.typesupport import UnknownMessageType, message_class


class PlayOptionError(ValueError):
    """A play option with a value that cannot work (named in the message)."""


@dataclasses.dataclass(frozen=True)
class PlaySummary:
    """What one playback published. Timing errors are in ms (``nan`` when playing as fast as possible)."""

    counts: dict[str, int]
    skipped: dict[str, str]
    timing_error_p50_ms: float
    timing_error_p99_ms: float
    timing_error_max_ms: float
    wall_s: float
    loops: int
    recovery_note: str
    runqueue_wait_ms: float = float("nan")
    gc_ms: float = 0.0
    realtime_priority: int = 0
    timing_errors_ns: np.ndarray = dataclasses.field(repr=False, compare=False, default_factory=lambda: np.zeros(0, np.int64))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def report(self) -> str:
        rate = self.total / self.wall_s if self.wall_s > 0 else float("nan")
        lines = [f"published {self.total} messages in {self.wall_s:.3f} s ({rate:.0f} msg/s, {self.loops} pass(es))"]
        lines += [f"  {topic}: {n}" for topic, n in sorted(self.counts.items())]
        lines += [f"  skipped {t} ({m}: not importable)" for t, m in sorted(self.skipped.items())]
        lines.append(
            f"timing error vs schedule: p50 {self.timing_error_p50_ms:.3f} ms, "
            f"p99 {self.timing_error_p99_ms:.3f} ms, max {self.timing_error_max_ms:.3f} ms"
        )
        lines.append(
            f"publishing thread: waited {self.runqueue_wait_ms:.1f} ms for a CPU (runnable, not running), "
            f"{self.gc_ms:.1f} ms in the garbage collector; "
            + (f"SCHED_FIFO priority {self.realtime_priority}" if self.realtime_priority else "normal scheduling")
        )
        if self.recovery_note:
            lines.append("note: " + self.recovery_note.replace("\n", "\n      "))
        return "\n".join(lines)


_POLICIES = {
    "history": (HistoryPolicy, {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}),
    "reliability": (ReliabilityPolicy, {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}),
    "durability": (DurabilityPolicy, {"volatile": DurabilityPolicy.VOLATILE,
                                      "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}),
    "liveliness": (LivelinessPolicy, {"automatic": LivelinessPolicy.AUTOMATIC,
                                      "manual_by_topic": LivelinessPolicy.MANUAL_BY_TOPIC}),
}


def publisher_qos(offered: Sequence[Mapping[str, Any]], override: Mapping[str, Any] | None = None) -> QoSProfile:
    """The profile to offer for recorded profiles ``offered`` (rosbag2 v9 dicts), with an optional override."""
    reliable = bool(offered) and all(str(p.get("reliability")).lower() == "reliable" for p in offered)
    latched = bool(offered) and all(str(p.get("durability")).lower() == "transient_local" for p in offered)
    depth = max([int(p.get("depth", 1) or 1) for p in offered] + [1])
    if not latched:
        depth = max(depth, 100)
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
    for key, value in (override or {}).items():
        if key == "depth":
            profile.depth = int(value)
        elif key in _POLICIES:
            names = _POLICIES[key][1]
            if str(value).lower() not in names:
                raise PlayOptionError(f"QoS override {key}: {value!r} is not one of {sorted(names)}")
            setattr(profile, key, names[str(value).lower()])
        else:
            raise PlayOptionError(f"unsupported QoS override key {key!r} (history, depth, reliability, durability, liveliness)")
    return profile


def load_qos_overrides(path: pathlib.Path | str | None) -> dict[str, dict[str, Any]]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` file: ``{topic: {reliability: ..., ...}}``."""
    if path is None:
        return {}
    data = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise PlayOptionError(f"{path}: expected a mapping topic -> QoS fields, got {type(data).__name__}")
    return data


def parse_remaps(remaps: Sequence[str] | Mapping[str, str] | None) -> dict[str, str]:
    """``["old:=new", ...]`` (or a mapping) as ``{old: new}``."""
    if remaps is None:
        return {}
    if isinstance(remaps, Mapping):
        return dict(remaps)
    out = {}
    for item in remaps:
        if ":=" not in item:
            raise PlayOptionError(f"remap {item!r} is not of the form old:=new")
        old, new = item.split(":=", 1)
        out[old] = new
    return out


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


def _sleep_until(target_ns: int, spin_margin_ns: int) -> None:
    remaining = target_ns - time.perf_counter_ns()
    if remaining > spin_margin_ns:
        time.sleep((remaining - spin_margin_ns) / 1e9)
    while time.perf_counter_ns() < target_ns:
        pass


class Player:
    """Publishers for a bag's topics on a given node, and the paced publishing loop (see module docstring)."""

    def __init__(self, node: Node, bag: BagContents, *, topics: Sequence[str] | None = None,
                 remap: Mapping[str, str] | None = None, qos_overrides: Mapping[str, Mapping[str, Any]] | None = None,
                 clock_hz: float | None = None) -> None:
        self.node = node
        self.bag = bag
        self.remap = dict(remap or {})
        overrides = dict(qos_overrides or {})
        self.publishers: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        wanted = set(topics) if topics else None
        for topic, info in bag.topics.items():
            if wanted is not None and topic not in wanted:
                continue
            try:
                cls = message_class(info.msgtype)
            except UnknownMessageType as exc:
                self.skipped[topic] = info.msgtype
                node.get_logger().warning(f"not playing {topic}: {exc}")
                continue
            out = self.remap.get(topic, topic)
            qos = publisher_qos(info.qos, overrides.get(out, overrides.get(topic)))
            self.publishers[topic] = node.create_publisher(cls, out, qos)
        self.clock_hz = clock_hz
        self.clock_pub = None
        if clock_hz:
            if clock_hz <= 0:
                raise PlayOptionError(f"--clock rate must be > 0 Hz, got {clock_hz}")
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))

    def wait_for_subscribers(self, count: int, timeout: float, settle: float = 0.25) -> None:
        """Block until every publisher has ``count`` matched subscriptions; TimeoutError names the laggards."""
        if count <= 0:
            return
        deadline = time.monotonic() + timeout
        while True:
            missing = {t: p.get_subscription_count() for t, p in self.publishers.items() if p.get_subscription_count() < count}
            if not missing:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"after {timeout} s these topics have fewer than {count} subscribers: {missing}")
            time.sleep(0.01)
        time.sleep(settle)  # matched on our side; give the readers' side of the handshake a moment

    def play(self, *, rate: float = 1.0, loop: bool = False, start_offset: float = 0.0, delay: float = 0.0,
             as_fast_as_possible: bool = False, spin_margin: float = 0.0008,
             stop: threading.Event | None = None, realtime_priority: int = 0) -> PlaySummary:
        """Publish the bag once (or until ``stop`` with ``loop``) and return the summary."""
        if rate <= 0:
            raise PlayOptionError(f"rate must be > 0, got {rate}")
        if start_offset < 0 or delay < 0:
            raise PlayOptionError(f"start_offset and delay must be >= 0, got {start_offset}, {delay}")
        stop = stop or threading.Event()
        names = self.bag.channel_topics
        pubs = {cid: self.publishers[t] for cid, t in names.items() if t in self.publishers}
        first = self.bag.start_ns + int(start_offset * 1e9)
        schedule = [e for e in self.bag.entries if e[1] in pubs and e[0] >= first]
        counts = {self.bag.channel_topics[cid]: 0 for cid in pubs}
        errors = np.empty(len(schedule) * (1 if not loop else 4), dtype=np.int64)
        n_err = 0
        data_of = self.bag.data
        margin = int(spin_margin * 1e9)
        if delay:
            stop.wait(delay)
        restore = _set_realtime(realtime_priority)
        gc_timer = _GcTimer()
        gc.callbacks.append(gc_timer)
        wait0 = _runqueue_wait_ns()
        wall0 = time.perf_counter_ns()
        loops = 0
        clock_thread = None
        state = {"t0": wall0, "bag0": first}
        if self.clock_pub is not None:
            clock_thread = threading.Thread(target=self._clock_loop, args=(state, rate, stop), daemon=True)
            clock_thread.start()
        try:
            while not stop.is_set():
                t0 = time.perf_counter_ns()
                state["t0"] = t0
                for entry in schedule:
                    if stop.is_set():
                        break
                    pub = pubs[entry[1]]
                    data = data_of(entry)
                    if not as_fast_as_possible:
                        target = t0 + int((entry[0] - first) / rate)
                        _sleep_until(target, margin)
                        if n_err == len(errors):
                            errors = np.resize(errors, 2 * len(errors) + 16)
                        errors[n_err] = time.perf_counter_ns() - target
                        n_err += 1
                    pub.publish(data)
                    counts[names[entry[1]]] += 1
                loops += 1
                if not loop or not schedule:
                    break
        finally:
            wait1 = _runqueue_wait_ns()
            gc.callbacks.remove(gc_timer)
            if restore is not None:
                os.sched_setscheduler(0, restore[0], restore[1])
            stop_clock = clock_thread is not None
            if stop_clock:
                state["done"] = True
                clock_thread.join(timeout=1.0)
        wall = (time.perf_counter_ns() - wall0) / 1e9
        for pub in self.publishers.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=2.0))
        err_ms = errors[:n_err] / 1e6
        p50, p99, pmax = (np.percentile(err_ms, [50, 99, 100]) if n_err else (np.nan, np.nan, np.nan))
        waited = (wait1 - wait0) / 1e6 if wait0 is not None and wait1 is not None else float("nan")
        return PlaySummary(counts, dict(self.skipped), float(p50), float(p99), float(pmax), wall, loops,
                           self.bag.recovery.report(), waited, gc_timer.total_ns / 1e6, realtime_priority,
                           errors[:n_err].copy())

    def _clock_loop(self, state: dict, rate: float, stop: threading.Event) -> None:
        from rosgraph_msgs.msg import Clock

        period = 1.0 / float(self.clock_hz)  # type: ignore[arg-type]
        msg = Clock()
        while not stop.is_set() and not state.get("done"):
            bag_ns = state["bag0"] + int((time.perf_counter_ns() - state["t0"]) * rate)
            msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, 10**9)
            self.clock_pub.publish(msg)  # type: ignore[union-attr]
            time.sleep(period)


def play(bag_path: pathlib.Path | str, *, rate: float = 1.0, loop: bool = False, topics: Sequence[str] | None = None,
         start_offset: float = 0.0, delay: float = 0.0, clock_hz: float | None = None,
         qos_overrides: Mapping[str, Mapping[str, Any]] | None = None, remap: Mapping[str, str] | None = None,
         wait_for_subscribers: int = 0, wait_timeout: float = 30.0, as_fast_as_possible: bool = False,
         stop: threading.Event | None = None, args: list[str] | None = None, realtime_priority: int = 0) -> PlaySummary:
    """Play a bag in this process (initializes and shuts down its own rclpy context)."""
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=args, context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = None
    try:
        with open_bag(bag_path) as bag:
            node = Node("rbot_bag_player", context=context)
            player = Player(node, bag, topics=topics, remap=remap, qos_overrides=qos_overrides, clock_hz=clock_hz)
            player.wait_for_subscribers(wait_for_subscribers, wait_timeout)
            return player.play(rate=rate, loop=loop, start_offset=start_offset, delay=delay,
                               as_fast_as_possible=as_fast_as_possible, stop=stop,
                               realtime_priority=realtime_priority)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
