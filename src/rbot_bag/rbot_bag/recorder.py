"""``rbot-bag record``: discover topics, subscribe with ``raw=True``, write the CDR bytes into a rosbag2 bag.

Nothing is deserialized: each message goes from the DDS reader to the mcap file as the bytes the publisher
sent. The subscription callback only queues ``(connection, receive time, publish time, bytes)``; a writer
thread appends them to a :class:`~rbot_bag.storage.StreamingWriter`, whose small chunks reach the OS
within ``flush_interval`` seconds, so a ``kill -9`` keeps everything older than that.

Times: the log time of a message is its receive time on the recorder's host (the middleware's
``received_timestamp``, system clock, ns); the publish time is the publisher's ``source_timestamp``.

QoS: each topic's offered profiles (from ``get_publishers_info_by_topic``) go into the bag. The subscription
is reliable if every publisher is reliable and transient local if every publisher is (so latched topics are
received), as ``ros2 bag record`` does, with a deeper history so a slow disk does not drop messages.

Large messages: where full depth clouds (~5 MB) share a host with 1 kHz topics, run the publishers and the
recorder with ``FASTRTPS_DEFAULT_PROFILES_FILE`` set to :data:`rbot_bag.LARGE_DATA_PROFILE`. With Fast
DDS's default 512 KiB shared-memory segment, a cloud's fragments recycle buffers the reader has not taken yet;
the lost fragments and small messages are resent by the reliable protocol hundreds of ms later (the DDS
receive stamps show it: the delay is before the recorder's callback, not in it), and a delay longer than the
publisher's history (1000 messages = 1 s at 1 kHz) is a drop. See the profile's comment for the figures.
"""

from __future__ import annotations

import contextlib
import dataclasses
import pathlib
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from rbot_bag.bagdir import BagError
from rbot_bag.drops import DEFAULT_LATE_MS, TopicStats, drop_table, to_metadata
from rbot_bag.player import apply_qos_override, load_qos_overrides
from rbot_bag.selection import HIDDEN_BY_DEFAULT, TopicFilter
from rbot_bag.typesupport import UnknownMessageType, message_class, message_definition
from rbot_bag.writer import StreamingWriter, qos_to_rosbags

__all__ = ["HIDDEN_BY_DEFAULT", "RecordError", "Recorder", "load_record_qos", "record", "subscription_qos"]
load_record_qos = load_qos_overrides  # the same ros2 bag YAML format: {topic: {reliability: ..., depth: ...}}


class RecordError(BagError):
    """Recording stopped because the bag could not be written (the message says why and what was kept)."""


@dataclasses.dataclass(frozen=True)
class RecordSummary:
    """What one recording wrote: ``counts`` per topic; ``skipped`` maps topic → unimportable type."""

    path: pathlib.Path
    counts: dict[str, int]
    skipped: dict[str, str]
    duration_s: float
    drops: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)  # received, lost, late per topic
    late_ms: float = DEFAULT_LATE_MS

    def report(self) -> str:
        lines = [f"recorded {sum(self.counts.values())} messages in {self.duration_s:.1f} s to {self.path}"]
        rows = {t: {**self.drops.get(t, {}), "written": n} for t, n in self.counts.items()}
        lines += drop_table(rows, "written", f"late (> {self.late_ms:g} ms)")
        lines += [f"  skipped {topic} ({msgtype}: not importable)" for topic, msgtype in sorted(self.skipped.items())]
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """The summary for scripts (``rbot-bag record --json``)."""
        topics = {t: {**self.drops.get(t, {}), "written": n} for t, n in sorted(self.counts.items())}
        return {"path": str(self.path), "duration_s": self.duration_s, "late_ms": self.late_ms, "topics": topics,
                "skipped": dict(self.skipped)}


def subscription_qos(offered: Sequence[QoSProfile], min_depth: int = 1000) -> QoSProfile:
    """The QoS that receives every offered profile: reliable/transient local only if all publishers are.

    A reliable volatile topic is subscribed KEEP_ALL: a reader that has not taken a sample yet does not
    acknowledge it, so a fast publisher (a replay as fast as possible) waits instead of losing samples in the
    reader's history. Others are KEEP_LAST with at least ``min_depth``."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    depth = max([int(p.depth) for p in offered] + [min_depth])
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable and not latched else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Recorder(Node):
    """Subscribes to discovered topics and hands their raw messages to a writer thread."""

    def __init__(
        self,
        writer: StreamingWriter,
        *,
        select: TopicFilter,
        discovery_period: float = 0.1,
        progress: bool = False,
        qos_overrides: dict[str, dict[str, Any]] | None = None,
        late_ms: float = DEFAULT_LATE_MS,
    ) -> None:
        super().__init__("rbot_bag_recorder")
        self.late_ns = int(late_ms * 1e6)
        self.stats: dict[str, TopicStats] = {}
        if select.empty:
            raise ValueError("give topics to record (--topics, --regex), or --all")
        self.writer = writer
        self.select = TopicFilter.build(
            {self.resolve_topic_name(t) for t in select.topics},
            select.regex,
            select.exclude_topics,
            select.exclude_regex,
            select.all_topics,
        )
        self.qos_overrides = dict(qos_overrides or {})
        self.progress = progress
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self._subs: dict[str, Any] = {}
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._running = True
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._write_loop, name="rbot-bag-writer", daemon=True)
        self._thread.start()
        self.create_timer(discovery_period, self._discover)
        self._discover()

    # -- discovery (executor thread)
    def _selected(self, topic: str) -> bool:
        return self.select(topic)

    @property
    def failed(self) -> bool:
        return self._error is not None

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self.skipped or not self._selected(topic):
                continue
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
                msgdef, rihs01 = message_definition(msgtype)
            except UnknownMessageType as exc:
                self.skipped[topic] = msgtype
                self.get_logger().warning(f"skipping {topic}: {exc}")  # once per topic: it is remembered above
                continue
            infos = self.get_publishers_info_by_topic(topic)
            offered = [i.qos_profile for i in infos if i.topic_type == msgtype]
            if not offered:
                continue  # the publisher went away between the two graph queries: try again next period
            with self._lock:
                conn = self.writer.add_connection(
                    topic,
                    msgtype,
                    msgdef=msgdef,
                    rihs01=rihs01,
                    offered_qos_profiles=[qos_to_rosbags(p) for p in offered],
                )
            self.counts[topic] = 0
            put, seen = self._queue.put, self.stats.setdefault(topic, TopicStats(self.late_ns)).seen

            def callback(data: bytes, info: dict, conn: Any = conn, seen: Any = seen) -> None:
                recv = info.get("received_timestamp") or time.time_ns()
                seen(info)
                put((conn, recv, info.get("source_timestamp") or recv, data))

            qos = apply_qos_override(subscription_qos(offered), self.qos_overrides.get(topic))
            self._subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True)
            how = f"{qos.reliability.name.lower()}, {qos.durability.name.lower()}, {qos.history.name.lower()}"
            self.get_logger().info(f"recording {topic} [{msgtype}] from {len(offered)} publisher(s), subscribed {how}")

    # -- writing (writer thread)
    def _write_loop(self) -> None:
        get, writer = self._queue.get, self.writer
        timeout = max(0.005, writer.flush_interval / 2)
        last_report = time.monotonic()
        try:
            while self._running or not self._queue.empty():
                try:
                    item = get(timeout=timeout)
                except queue.Empty:
                    with self._lock:
                        writer.maybe_flush()
                    continue
                with self._lock:
                    while True:
                        conn, recv, pub, data = item
                        writer.write_message(conn, recv, pub, data)
                        self.counts[conn.topic] += 1
                        try:
                            item = self._queue.get_nowait()
                        except queue.Empty:
                            break
                if self.progress and time.monotonic() - last_report > 0.5:
                    last_report = time.monotonic()
                    print(f"[rbot-bag record] flushed {writer.flushed_count}", file=sys.stderr, flush=True)
        except BaseException as exc:  # noqa: BLE001 - surfaced by stop()
            self._error = exc

    def take_held(self, limit_s: float = 2.0) -> None:
        """Take the samples the readers already hold (at stop): a reliable publisher was told they arrived (they are
        acknowledged once in the reader's history), so a recording that ends without them loses acknowledged data.
        Bounded by ``limit_s`` in case a publisher keeps sending as fast as they are taken."""
        end = time.monotonic() + limit_s
        for sub in self._subs.values():
            while time.monotonic() < end:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                sub.callback(*taken)

    def stop(self) -> None:
        """Let the writer thread drain the queue, then return (the caller closes the writer)."""
        self._running = False
        self._thread.join()


def record(
    output: pathlib.Path | str,
    *,
    select: TopicFilter | None = None,
    topics: Sequence[str] = (),
    all_topics: bool = False,
    stop_after: float | None = None,
    flush_interval: float = 0.05,
    chunk_bytes: int = 256 * 1024,
    progress: bool = False,
    args: list[str] | None = None,
    max_bag_size: int = 0,
    max_bag_duration: float = 0.0,
    compression_mode: str = "none",
    chunk_compression: str = "",
    qos_overrides: dict[str, dict[str, Any]] | None = None,
    late_ms: float = DEFAULT_LATE_MS,
) -> RecordSummary:
    """Record until SIGINT/SIGTERM or ``stop_after`` seconds; closes the bag cleanly and returns a summary.

    ``select`` (or ``topics`` / ``all_topics``) says what to record. Initializes and shuts down rclpy itself
    (call it from a process's main thread, as the CLI does). RecordError if the bag could not be written.
    """
    output = pathlib.Path(output)
    select = select or TopicFilter.build(topics, all_topics=all_topics)
    if select.empty:
        raise ValueError("give topics to record (--topics, --regex), or --all")
    writer = StreamingWriter(
        output,
        chunk_bytes=chunk_bytes,
        flush_interval=flush_interval,
        max_bag_size=max_bag_size,
        max_bag_duration=max_bag_duration,
        compression_mode=compression_mode,
        chunk_compression=chunk_compression,
    )
    writer.open()
    node = None
    start = time.monotonic()
    with _stop_on_signals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = Recorder(writer, select=select, progress=progress, qos_overrides=qos_overrides, late_ms=late_ms)
            _spin_until(node, stop, stop_after, start)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            counts, skipped, drops, error = _finish(node, writer, late_ms)
            rclpy.try_shutdown()
    if error is not None:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else repr(error)
        raise RecordError(
            f"writing {output} failed ({reason}); stopped after {sum(counts.values())} messages. "
            f"What reached the files reads as a killed bag: `rbot-bag reindex {output}` "
            f"(on a disk with space) closes it"
        ) from error
    return RecordSummary(output, counts, skipped, time.monotonic() - start, drops, late_ms)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event SIGINT/SIGTERM set while the block runs (the previous handlers come back afterwards)."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _spin_until(node: Recorder, stop: threading.Event, stop_after: float | None, start: float) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop.is_set() and not node.failed:
        if stop_after is not None and time.monotonic() - start >= stop_after:
            break
        executor.spin_once(timeout_sec=0.05)


def _finish(node: Recorder | None, writer: StreamingWriter, late_ms: float) -> tuple[dict, dict, dict, Any]:
    """Take what the readers hold, drain the writer thread, close the bag (with the drop table in its metadata);
    on a write error leave it as a killed bag. Returns counts, skipped, drops and the error (or None)."""
    counts: dict = {}
    skipped: dict = {}
    drops: dict = {}
    error = None
    if node is not None:
        try:
            try:
                node.take_held()
            finally:
                node.stop()  # the writer thread drains its queue whatever happened
        finally:
            counts, skipped, error = dict(node.counts), dict(node.skipped), node._error  # noqa: SLF001
            drops = {t: st.row() for t, st in node.stats.items()}
            node.destroy_node()
    if error is None:
        try:
            for key, value in to_metadata(drops, late_ms).items():
                writer.set_custom_data(key, value)
            writer.close()
        except OSError as exc:
            error = exc
    if error is not None:
        writer.abort()
    return counts, skipped, drops, error
