"""``rbot-bag play``: publish a bag's raw CDR bytes on its topics, paced by the recorded receive times.

Schedule: message *i* is due at ``t0 + (log_time_i - log_time_first - start_offset) / rate`` on the
monotonic clock, where ``t0`` is when playback starts (after ``delay`` and ``wait_for_subscribers``). The
player sleeps until about ``spin_margin`` before the due time and busy-waits the rest, then publishes. The
timing error of a message is (time ``publish()`` was called − due time); the summary gives its p50/p99/max.

Where lateness comes from: the summary also gives how long the publishing thread was runnable but waiting for
a CPU (``runqueue_wait_ms``, from Linux ``/proc/thread-self/schedstat``) and how long the garbage collector ran
(``gc_ms``) during playback. On a loaded machine a long tail over a small median is the scheduler (a pure
sleep+spin loop without ROS shows the same tail; benchmarks/bench_bags.py runs it beside the player), not the
player, which does no I/O while it waits: a message's bytes are copied out of the memory-mapped bag (chunks
are decompressed when the bag is opened) before the wait for its due time. ``realtime_priority`` (off by default; needs
CAP_SYS_NICE) runs the publishing thread under SCHED_FIFO for the playback.

QoS and lossless replay: each topic is offered the recorded profile (reliable if every recorded publisher was,
transient local if every one was, so a latched topic stays latched). A reliable volatile topic is published
with KEEP_ALL history: the middleware keeps every sample until each reliable reader has acknowledged it and
blocks the publisher when its queue is full, so even ``--as-fast-as-possible`` delivers every message to a
reliable subscriber (flow control; a KEEP_LAST writer overwrites samples it has not yet delivered). ``lossy``
keeps the old KEEP_LAST 100 history (faster, may drop); ``qos_overrides`` replaces any field per topic.

The loop itself is :mod:`rbot_bag.pacing`; QoS, summary and option helpers are in :mod:`rbot_bag.play_options`.
Controls (:mod:`rbot_bag.controls`): pause/resume, play next, rate, burst and seek act on a
:class:`PlaybackControl` shared by the publishing loop, the keyboard thread and the ``~/...`` services.
"""

from __future__ import annotations

import pathlib
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from rbot_bag.bagdir import BagError
from rbot_bag.drops import DEFAULT_LATE_MS
from rbot_bag.merge import MergedBags, header_order, open_bags
from rbot_bag.pacing import _publish_when_acked, _Run, _runqueue_wait_ns, _sleep_until, _Watch
from rbot_bag.play_options import (
    PlayOptionError,
    PlaySummary,
    apply_qos_override,
    load_qos_overrides,
    parse_remaps,
    publisher_qos,
)
from rbot_bag.play_session import PlaySession
from rbot_bag.progress import show_progress
from rbot_bag.storage import BagContents
from rbot_bag.typesupport import UnknownMessageType, message_class

ORDERS = ("receive", "header")

__all__ = [
    "PlayOptionError",
    "PlaySummary",
    "Player",
    "apply_qos_override",
    "load_qos_overrides",
    "parse_remaps",
    "play",
    "publisher_qos",
    "ORDERS",
    "_publish_when_acked",
    "_runqueue_wait_ns",
    "_sleep_until",
]


def _check_play_options(
    rate: float, start_offset: float, delay: float, playback_duration: float, read_ahead: int
) -> None:
    if rate <= 0:
        raise PlayOptionError(f"rate must be > 0, got {rate}")
    if start_offset < 0 or delay < 0 or playback_duration < 0:
        raise PlayOptionError(
            f"start_offset, delay and playback_duration must be >= 0, got {start_offset}, {delay}, {playback_duration}"
        )
    if read_ahead < 1:
        raise PlayOptionError(f"read-ahead queue size must be >= 1, got {read_ahead}")




class Player:
    """Publishers for a bag's topics on a given node, and the paced publishing loop (see module docstring).

    Selection: ``topics`` (names), ``select`` (a :class:`~rbot_bag.selection.TopicFilter` for the regex and
    exclude options). A named topic the bag does not have is a :class:`PlayOptionError`.
    """

    def __init__(
        self,
        node: Node,
        bag: BagContents | MergedBags,
        *,
        topics: Sequence[str] | None = None,
        remap: Mapping[str, str] | None = None,
        qos_overrides: Mapping[str, Mapping[str, Any]] | None = None,
        clock_hz: float | None = None,
        select: Any = None,
        lossy: bool = False,
        order: str = "receive",
    ) -> None:
        if order not in ORDERS:
            raise PlayOptionError(f"order {order!r} is not one of {', '.join(ORDERS)}")
        self.node = node
        self.bag = bag
        self.remap = dict(remap or {})
        self.publishers: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        for topic in self._selected(topics, select):
            self._add_publisher(topic, dict(qos_overrides or {}), lossy)
        self.clock_hz = clock_hz
        self.clock_pub = None
        if clock_hz:
            if clock_hz <= 0:
                raise PlayOptionError(f"--clock rate must be > 0 Hz, got {clock_hz}")
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
        from rbot_bag.controls import PlaybackControl

        self.control = PlaybackControl()
        self.order = order
        self.entries = self._ordered_entries()

    def _selected(self, topics: Sequence[str] | None, select: Any) -> list[str]:
        wanted = set(topics) if topics else None
        unknown = sorted((wanted or set()) - set(self.bag.topics))
        if unknown:
            self._raise_if_damaged(f"no readable topic {', '.join(unknown)}")
            have = ", ".join(sorted(self.bag.topics))
            raise PlayOptionError(f"the bag has no topic {', '.join(unknown)}; it has {have}")
        out = []
        for topic in self.bag.topics:
            if wanted is not None and topic not in wanted and not (select is not None and select(topic)):
                continue
            if wanted is None and select is not None and not select(topic):
                continue
            out.append(topic)
        return out

    def _add_publisher(self, topic: str, overrides: dict[str, Any], lossy: bool) -> None:
        info = self.bag.topics[topic]
        try:
            cls = message_class(info.msgtype)
        except UnknownMessageType as exc:
            self.skipped[topic] = info.msgtype
            self.node.get_logger().warning(f"not playing {topic}: {exc}")
            return
        out = self.remap.get(topic, topic)
        qos = publisher_qos(info.qos, overrides.get(out, overrides.get(topic)), lossy=lossy)
        self.publishers[topic] = self.node.create_publisher(cls, out, qos)

    def _ordered_entries(self) -> list[tuple]:
        """The selected topics' index entries in play order: receive time, or header stamp (``order="header"``)."""
        if self.order == "header":
            return header_order(self.bag, list(self.publishers))
        cids = {cid for cid, t in self.bag.channel_topics.items() if t in self.publishers}
        return [e for e in self.bag.entries if e[1] in cids]

    def _raise_if_damaged(self, consequence: str) -> None:
        """A selection that comes out empty on a damaged bag is the file's fault: say what is wrong with it."""
        note = self.bag.recovery.report()
        if "damaged" in note:  # a killed bag (not closed) is not damaged: its own errors say what is missing
            raise BagError(f"{self.bag.path} is damaged, so {consequence}: {note}")

    def latched_history(self) -> dict[str, tuple[list[int], list[tuple]]]:
        """For each played transient-local topic: its entries' play times and the entries, in play order.

        The loop publishes the last one before a start offset, a seek target or a loop's start first, once
        (rosbag2 #1482, #1159), so a subscriber that joins later still gets the latched value of that moment."""
        latched = {
            t for t, pub in self.publishers.items() if pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        }
        out: dict[str, tuple[list[int], list[tuple]]] = {t: ([], []) for t in latched}
        if latched:
            names = self.bag.channel_topics
            for e in self.entries:
                if names[e[1]] in latched:
                    times, entries = out[names[e[1]]]
                    times.append(e[0])
                    entries.append(e)
        return {t: v for t, v in out.items() if v[0]}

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
            self._raise_if_damaged("nothing it holds can be played")
            raise PlayOptionError(
                f"no topic of {sorted(self.bag.topics)} is selected (or importable)"
                if self.bag.topics
                else f"{self.bag.path} holds no topic at all"
            )
        begin = self.entries[0][0] if self.entries and self.order == "header" else self.bag.start_ns
        first = begin + int(start_offset * 1e9)
        last = first + int(playback_duration * 1e9) if playback_duration > 0 else 2**63
        out = [e for e in self.entries if first <= e[0] <= last]
        if not out:
            self._raise_if_damaged("the selected topics have no readable message")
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
        progress: Any = None,
        late_ms: float = DEFAULT_LATE_MS,
    ) -> PlaySummary:
        """Publish the bag once (or until ``stop`` with ``loop``) and return the summary.

        ``progress``: a text stream (a terminal) to show position, rate and remaining time on, or None."""
        _check_play_options(rate, start_offset, delay, playback_duration, read_ahead)
        stop = stop or threading.Event()
        schedule = self.schedule(start_offset, playback_duration)
        self.control.set_rate(rate)
        self.control.set_paused(start_paused)
        if delay:
            stop.wait(delay)
        run = _Run(self, schedule, as_fast_as_possible, int(spin_margin * 1e9), read_ahead, stop)
        run.late_ns = int(late_ms * 1e6)
        loops = 0
        with _Watch(realtime_priority) as watch:
            helpers = self._start_helpers(run, stop, progress)
            try:
                while not stop.is_set():
                    run.play_once()
                    loops += 1
                    if not loop:
                        break
            finally:
                run.done = True
                for thread in helpers:
                    thread.join(timeout=1.0)
        return self._summary(run, watch, loops, ack_timeout, late_ms)

    def _start_helpers(self, run: _Run, stop: threading.Event, progress: Any) -> list[threading.Thread]:
        """The /clock publisher and the progress line, each on its own thread while ``run`` plays."""
        threads = []
        if self.clock_pub is not None:
            threads.append(threading.Thread(target=self._clock_loop, args=(run, stop), daemon=True))
        if progress is not None:
            threads.append(threading.Thread(target=show_progress, args=(run, stop, progress), daemon=True))
        for thread in threads:
            thread.start()
        return threads

    def _summary(self, run: _Run, watch: _Watch, loops: int, ack_timeout: float, late_ms: float) -> PlaySummary:
        # A reliable sample is delivered once acknowledged; one that is not (a subscriber matched on our side only,
        # or gone) is named in the summary rather than taken as played.
        unacked = tuple(sorted(
            topic for topic, pub in self.publishers.items()
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            and not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=ack_timeout))))
        err_ms = run.errors[: run.n_err] / 1e6
        p50, p99, pmax = np.percentile(err_ms, [50, 99, 100]) if run.n_err else (np.nan, np.nan, np.nan)
        return PlaySummary(
            run.counts,
            dict(self.skipped),
            float(p50),
            float(p99),
            float(pmax),
            watch.wall_s,
            loops,
            self.bag.recovery.report(),
            watch.runqueue_wait_ms,
            watch.gc_ms,
            watch.realtime_priority,
            run.errors[: run.n_err].copy(),
            unacked,
            dict(run.late),
            dict(run.republished),
            late_ms,
        )

    def _clock_loop(self, run: _Run, stop: threading.Event) -> None:
        from rosgraph_msgs.msg import Clock

        period = 1.0 / float(self.clock_hz)  # type: ignore[arg-type]
        msg = Clock()
        while not stop.is_set() and not run.done:
            msg.clock.sec, msg.clock.nanosec = divmod(run.bag_now(), 10**9)
            self.clock_pub.publish(msg)  # type: ignore[union-attr]
            time.sleep(period)


def play(
    bag_path: pathlib.Path | str | Sequence[pathlib.Path | str],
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
    order: str = "receive",
    progress: Any = None,
    late_ms: float = DEFAULT_LATE_MS,
) -> PlaySummary:
    """Play a bag, or several merged by time (a list of paths), in this process (own rclpy context).

    ``services`` offers the ``~/pause`` ... ``~/seek`` services; ``keyboard`` reads keys from a terminal stdin;
    ``progress`` is a terminal stream for the progress line (None: quiet).
    """
    with PlaySession(args, keyboard) as session, open_bags(bag_path) as bag:
        player = Player(
            session.make_node(),
            bag,
            topics=topics,
            remap=remap,
            qos_overrides=qos_overrides,
            clock_hz=clock_hz,
            select=select,
            lossy=lossy,
            order=order,
        )
        player.schedule(start_offset, playback_duration)  # an empty selection fails before any waiting
        player.control.set_paused(start_paused)  # so ~/is_paused says so while we wait for subscribers
        session.serve(player, services)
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
            progress=progress,
            late_ms=late_ms,
        )
