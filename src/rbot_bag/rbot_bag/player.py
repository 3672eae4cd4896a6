"""``rbot-bag play``: publish a bag's raw CDR bytes on its topics, paced by the recorded receive times.

Schedule: message *i* is due at ``t0 + (log_time_i - log_time_first - start_offset) / rate`` on the
monotonic clock, where ``t0`` is when playback starts (after ``delay`` and ``wait_for_subscribers``). The
player sleeps until about ``spin_margin`` before the due time and busy-waits the rest, then publishes. The
timing error of a message is (time ``publish()`` was called − due time); the summary gives its p50/p99/max.

Where lateness comes from: the summary also gives how long the publishing thread was runnable but waiting for
a CPU (``runqueue_wait_ms``, from Linux ``/proc/thread-self/schedstat``) and how long the garbage collector ran
(``gc_ms``) during playback. On a loaded machine a long tail over a small median is the scheduler (a pure
sleep+spin loop without ROS shows the same tail; benchmarks/bench_bags.py runs it beside the player), not the
player, which
does no I/O while it waits: a message's bytes are copied out of the memory-mapped bag (chunks are decompressed
when the bag is opened) before the wait for its due time. ``realtime_priority`` (off by default; needs
CAP_SYS_NICE) runs the publishing thread under SCHED_FIFO for the playback.

QoS and lossless replay: each topic is offered the recorded profile (reliable if every recorded publisher was,
transient local if every one was, so a latched topic stays latched). A reliable volatile topic is published
with KEEP_ALL history: the middleware keeps every sample until each reliable reader has acknowledged it and
blocks the publisher when its queue is full, so even ``--as-fast-as-possible`` delivers every message to a
reliable subscriber (flow control; a KEEP_LAST writer overwrites samples it has not yet delivered). ``lossy``
keeps the old KEEP_LAST 100 history (faster, may drop); ``qos_overrides`` replaces any field per topic.

Controls (:mod:`rbot_bag.controls`): pause/resume, play next, rate, burst and seek act on a
:class:`PlaybackControl` shared by the publishing loop, the keyboard thread and the ``~/...`` services.
"""

from __future__ import annotations

import bisect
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
from rclpy._rclpy_pybind11 import RCLError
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
    timing_errors_ns: np.ndarray = dataclasses.field(
        repr=False, compare=False, default_factory=lambda: np.zeros(0, np.int64)
    )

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
    "reliability": (
        ReliabilityPolicy,
        {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT},
    ),
    "durability": (
        DurabilityPolicy,
        {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL},
    ),
    "liveliness": (
        LivelinessPolicy,
        {"automatic": LivelinessPolicy.AUTOMATIC, "manual_by_topic": LivelinessPolicy.MANUAL_BY_TOPIC},
    ),
}


def publisher_qos(
    offered: Sequence[Mapping[str, Any]], override: Mapping[str, Any] | None = None, lossy: bool = False
) -> QoSProfile:
    """The profile to offer for recorded profiles ``offered`` (rosbag2 v9 dicts), with an optional override.

    Reliable volatile topics get KEEP_ALL (lossless, see the module doc) unless ``lossy``."""
    reliable = bool(offered) and all(str(p.get("reliability")).lower() == "reliable" for p in offered)
    latched = bool(offered) and all(str(p.get("durability")).lower() == "transient_local" for p in offered)
    depth = max([int(p.get("depth", 1) or 1) for p in offered] + [1])
    if not latched:
        depth = max(depth, 100)
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
    if reliable and not latched and not lossy:
        profile.history = HistoryPolicy.KEEP_ALL
    return apply_qos_override(profile, override)


def apply_qos_override(profile: QoSProfile, override: Mapping[str, Any] | None) -> QoSProfile:
    """``profile`` with the fields of a ros2 bag QoS override entry (history, depth, reliability, durability,
    liveliness; deadline, lifespan, liveliness_lease_duration as ``{sec, nsec}``) replaced."""
    for key, value in (override or {}).items():
        if key == "depth":
            profile.depth = int(value)
        elif key in _POLICIES:
            names = _POLICIES[key][1]
            if str(value).lower() not in names:
                raise PlayOptionError(f"QoS override {key}: {value!r} is not one of {sorted(names)}")
            setattr(profile, key, names[str(value).lower()])
        elif key == "avoid_ros_namespace_conventions":
            profile.avoid_ros_namespace_conventions = bool(value)
        elif key in ("deadline", "lifespan", "liveliness_lease_duration"):
            if not isinstance(value, Mapping):
                raise PlayOptionError(f"QoS override {key}: expected {{sec, nsec}}, got {value!r}")
            ns = int(value.get("sec", 0)) * 10**9 + int(value.get("nsec", 0))
            setattr(profile, key, rclpy.duration.Duration(nanoseconds=ns))
        else:
            raise PlayOptionError(
                f"unsupported QoS override key {key!r} (history, depth, reliability, durability, liveliness)"
            )
    return profile


def load_qos_overrides(path: pathlib.Path | str | None) -> dict[str, dict[str, Any]]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` file: ``{topic: {reliability: ..., ...}}``."""
    if path is None:
        return {}
    from rbot_bag.bagdir import read_text_safely

    try:
        data = yaml.safe_load(read_text_safely(pathlib.Path(path))) or {}
    except yaml.YAMLError as exc:
        raise PlayOptionError(f"{path}: not YAML ({exc})") from None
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
    """Publishers for a bag's topics on a given node, and the paced publishing loop (see module docstring).

    Selection: ``topics`` (names), ``select`` (a :class:`~rbot_bag.selection.TopicFilter` for the regex and
    exclude options). A named topic the bag does not have is a :class:`PlayOptionError`.
    """

    def __init__(
        self,
        node: Node,
        bag: BagContents,
        *,
        topics: Sequence[str] | None = None,
        remap: Mapping[str, str] | None = None,
        qos_overrides: Mapping[str, Mapping[str, Any]] | None = None,
        clock_hz: float | None = None,
        select: Any = None,
        lossy: bool = False,
    ) -> None:
        self.node = node
        self.bag = bag
        self.remap = dict(remap or {})
        overrides = dict(qos_overrides or {})
        self.publishers: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        wanted = set(topics) if topics else None
        unknown = sorted((wanted or set()) - set(bag.topics))
        if unknown:
            raise PlayOptionError(f"the bag has no topic {', '.join(unknown)}; it has {', '.join(sorted(bag.topics))}")
        for topic, info in bag.topics.items():
            if wanted is not None and topic not in wanted and not (select is not None and select(topic)):
                continue
            if wanted is None and select is not None and not select(topic):
                continue
            try:
                cls = message_class(info.msgtype)
            except UnknownMessageType as exc:
                self.skipped[topic] = info.msgtype
                node.get_logger().warning(f"not playing {topic}: {exc}")
                continue
            out = self.remap.get(topic, topic)
            qos = publisher_qos(info.qos, overrides.get(out, overrides.get(topic)), lossy=lossy)
            self.publishers[topic] = node.create_publisher(cls, out, qos)
        self.clock_hz = clock_hz
        self.clock_pub = None
        if clock_hz:
            if clock_hz <= 0:
                raise PlayOptionError(f"--clock rate must be > 0 Hz, got {clock_hz}")
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
        from rbot_bag.controls import PlaybackControl

        self.control = PlaybackControl()

    def wait_for_subscribers(self, count: int, timeout: float, settle: float = 0.25) -> None:
        """Block until every publisher has ``count`` matched subscriptions; TimeoutError names the laggards."""
        if count <= 0:
            return
        deadline = time.monotonic() + timeout
        while True:
            missing = {
                t: p.get_subscription_count() for t, p in self.publishers.items() if p.get_subscription_count() < count
            }
            if not missing:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"after {timeout} s these topics have fewer than {count} subscribers: {missing}")
            time.sleep(0.01)
        time.sleep(settle)  # matched on our side; give the readers' side of the handshake a moment

    def schedule(self, start_offset: float = 0.0, playback_duration: float = 0.0) -> list[tuple]:
        """The index entries to play; PlayOptionError if that selection is empty."""
        if not self.publishers:
            raise PlayOptionError(f"no topic of {sorted(self.bag.topics)} is selected (or importable)")
        cids = {cid for cid, t in self.bag.channel_topics.items() if t in self.publishers}
        first = self.bag.start_ns + int(start_offset * 1e9)
        last = first + int(playback_duration * 1e9) if playback_duration > 0 else 2**63
        out = [e for e in self.bag.entries if e[1] in cids and first <= e[0] <= last]
        if not out:
            raise PlayOptionError(
                f"nothing to play: the selected topics have no message between {start_offset} s "
                f"and {'the end' if last == 2**63 else f'{start_offset + playback_duration} s'} "
                f"(the bag lasts {self.bag.duration_ns / 1e9:.3f} s)"
            )
        return out

    def play(
        self,
        *,
        rate: float = 1.0,
        loop: bool = False,
        start_offset: float = 0.0,
        delay: float = 0.0,
        as_fast_as_possible: bool = False,
        spin_margin: float = 0.0008,
        stop: threading.Event | None = None,
        realtime_priority: int = 0,
        start_paused: bool = False,
        playback_duration: float = 0.0,
        read_ahead: int = 1000,
        ack_timeout: float = 60.0,
    ) -> PlaySummary:
        """Publish the bag once (or until ``stop`` with ``loop``) and return the summary."""
        if rate <= 0:
            raise PlayOptionError(f"rate must be > 0, got {rate}")
        if start_offset < 0 or delay < 0 or playback_duration < 0:
            raise PlayOptionError(
                f"start_offset, delay and playback_duration must be >= 0, got "
                f"{start_offset}, {delay}, {playback_duration}"
            )
        if read_ahead < 1:
            raise PlayOptionError(f"read-ahead queue size must be >= 1, got {read_ahead}")
        stop = stop or threading.Event()
        schedule = self.schedule(start_offset, playback_duration)
        control = self.control
        control.set_rate(rate)
        control.set_paused(start_paused)
        if delay:
            stop.wait(delay)
        run = _Run(self, schedule, as_fast_as_possible, int(spin_margin * 1e9), read_ahead, stop)
        restore = _set_realtime(realtime_priority)
        gc_timer = _GcTimer()
        gc.callbacks.append(gc_timer)
        wait0 = _runqueue_wait_ns()
        wall0 = time.perf_counter_ns()
        clock_thread = None
        if self.clock_pub is not None:
            clock_thread = threading.Thread(target=self._clock_loop, args=(run, stop), daemon=True)
            clock_thread.start()
        loops = 0
        try:
            while not stop.is_set():
                run.play_once()
                loops += 1
                if not loop:
                    break
        finally:
            wait1 = _runqueue_wait_ns()
            gc.callbacks.remove(gc_timer)
            if restore is not None:
                os.sched_setscheduler(0, restore[0], restore[1])
            run.done = True
            if clock_thread is not None:
                clock_thread.join(timeout=1.0)
        wall = (time.perf_counter_ns() - wall0) / 1e9
        for pub in self.publishers.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=ack_timeout))
        err_ms = run.errors[: run.n_err] / 1e6
        p50, p99, pmax = np.percentile(err_ms, [50, 99, 100]) if run.n_err else (np.nan, np.nan, np.nan)
        waited = (wait1 - wait0) / 1e6 if wait0 is not None and wait1 is not None else float("nan")
        return PlaySummary(
            run.counts,
            dict(self.skipped),
            float(p50),
            float(p99),
            float(pmax),
            wall,
            loops,
            self.bag.recovery.report(),
            waited,
            gc_timer.total_ns / 1e6,
            realtime_priority,
            run.errors[: run.n_err].copy(),
        )

    def _clock_loop(self, run: _Run, stop: threading.Event) -> None:
        from rosgraph_msgs.msg import Clock

        period = 1.0 / float(self.clock_hz)  # type: ignore[arg-type]
        msg = Clock()
        while not stop.is_set() and not run.done:
            msg.clock.sec, msg.clock.nanosec = divmod(run.bag_now(), 10**9)
            self.clock_pub.publish(msg)  # type: ignore[union-attr]
            time.sleep(period)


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
        self, player: Player, schedule: list[tuple], fast: bool, margin_ns: int, read_ahead: int, stop: threading.Event
    ) -> None:
        self.player, self.schedule, self.fast, self.margin, self.stop = player, schedule, fast, margin_ns, stop
        self.control = player.control
        self.names = player.bag.channel_topics
        self.pubs = {cid: player.publishers[t] for cid, t in self.names.items() if t in player.publishers}
        self.counts = {t: 0 for t in player.publishers}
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

    def _requests(self) -> None:
        """Carry out queued play-next / burst / seek requests (called with the control's lock held)."""
        control = self.control
        while control.requests:
            req = control.requests.popleft()
            if req.kind == "seek":
                ok = self.times[0] <= req.value <= self.times[-1]
                if ok:
                    self.idx = bisect.bisect_left(self.times, req.value)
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
                self.errors[self.n_err] = time.perf_counter_ns() - target
                self.n_err += 1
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


def play(
    bag_path: pathlib.Path | str,
    *,
    rate: float = 1.0,
    loop: bool = False,
    topics: Sequence[str] | None = None,
    start_offset: float = 0.0,
    delay: float = 0.0,
    clock_hz: float | None = None,
    qos_overrides: Mapping[str, Mapping[str, Any]] | None = None,
    remap: Mapping[str, str] | None = None,
    wait_for_subscribers: int = 0,
    wait_timeout: float = 30.0,
    as_fast_as_possible: bool = False,
    stop: threading.Event | None = None,
    args: list[str] | None = None,
    realtime_priority: int = 0,
    select: Any = None,
    lossy: bool = False,
    start_paused: bool = False,
    playback_duration: float = 0.0,
    read_ahead: int = 1000,
    keyboard: bool = False,
    services: bool = True,
) -> PlaySummary:
    """Play a bag in this process (initializes and shuts down its own rclpy context).

    ``services`` offers the ``~/pause`` ... ``~/seek`` services; ``keyboard`` reads keys from a terminal stdin.
    """
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(args=args, context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = executor = keys = spinner = None
    spinning = threading.Event()
    try:
        with open_bag(bag_path) as bag:
            node = Node("rbot_bag_player", context=context)
            player = Player(
                node,
                bag,
                topics=topics,
                remap=remap,
                qos_overrides=qos_overrides,
                clock_hz=clock_hz,
                select=select,
                lossy=lossy,
            )
            player.schedule(start_offset, playback_duration)  # an empty selection fails before any waiting
            player.control.set_paused(start_paused)  # so ~/is_paused says so while we wait for subscribers
            if services:
                from rbot_bag.controls import create_services

                node._rbot_services = create_services(node, player.control)  # noqa: SLF001 - keep them alive
                executor = SingleThreadedExecutor(context=context)
                executor.add_node(node)
                spinning.set()
                spinner = threading.Thread(target=_spin, args=(executor, spinning), daemon=True)
                spinner.start()
            if keyboard:
                from rbot_bag.controls import Keyboard

                keys = Keyboard(player.control)
            player.wait_for_subscribers(wait_for_subscribers, wait_timeout)
            return player.play(
                rate=rate,
                loop=loop,
                start_offset=start_offset,
                delay=delay,
                as_fast_as_possible=as_fast_as_possible,
                stop=stop,
                realtime_priority=realtime_priority,
                start_paused=start_paused,
                playback_duration=playback_duration,
                read_ahead=read_ahead,
            )
    finally:
        if keys is not None:
            keys.close()
        spinning.clear()
        if spinner is not None:
            spinner.join(timeout=5.0)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _spin(executor: Any, spinning: threading.Event) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (ExternalShutdownException, RuntimeError, Exception):  # noqa: BLE001 - shutting down under us
        return
