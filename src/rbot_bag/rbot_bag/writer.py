"""Writing rosbag2 bags (``metadata.yaml`` v9 + ``.mcap`` files), split, compressed and crash-safe.

:class:`StreamingWriter` is ``rosbags.rosbag2.Writer`` (so connections, type hashes and QoS dumps are the
ones rosbags produces, which ``ros2 bag`` on a real Jazzy host reads) with these changes:

- **Crash safety:** chunks are closed and flushed to the OS early, when a chunk reaches ``chunk_bytes`` or its
  oldest message is ``flush_interval`` seconds old, instead of at 1 MiB. A ``kill -9`` therefore loses at most
  the pending chunk, i.e. only messages that were never reported as written (:attr:`flushed_count`).
- **Splitting** (``ros2 bag record --max-bag-size / --max-bag-duration``): files are named as rosbag2 names
  them, ``<bag>_0.mcap``, ``<bag>_1.mcap``, ...; a split closes the current file completely (summary, footer),
  so a kill -9 during a later file still loses at most that file's open chunk. metadata.yaml lists every file.
- **Latched topics in every file** (rosbag2 #1482): a split writes the last message of each transient-local
  topic again at the start of the new file (same sequence number and publish time, the new file's first log
  time), so each file of a split bag plays alone. Reading the whole bag drops these copies again
  (:func:`rbot_bag.storage.open_bag`), and metadata.yaml counts each message once.
- **Compression:** ``compression_mode`` ``file`` (each closed file becomes ``<name>.mcap.zstd``, as rosbag2
  does) or ``message`` (each payload is zstd-compressed); ``chunk_compression`` ``zstd``/``lz4`` compresses the
  mcap chunks themselves (what rosbag2's ``zstd_fast`` storage preset does).
- Real publish times and per-channel sequence numbers in the message records.
"""

from __future__ import annotations

import pathlib
import shutil
import struct
import time
from collections import defaultdict
from io import BytesIO, StringIO
from typing import Any

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, PendingChunk, write_record, write_string

from rbot_bag.bagdir import BagError
from rbot_bag.mcap_scan import CHUNK_HEAD, MCAP_MAGIC, MSG_HEAD, OP_CHUNK, OP_MESSAGE, OP_MESSAGE_INDEX, REC

COMPRESSION_MODES = ("none", "file", "message")
TRANSIENT_LOCAL = 1  # rmw's durability value (rosbags' QosDurability.TRANSIENT_LOCAL)
CHUNK_COMPRESSIONS = ("", "zstd", "lz4")


def _zstd() -> Any:
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[no-redef]
    return zstd


def _compressor(name: str) -> Any:
    if name == "zstd":
        return _zstd().compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    return None


class _StreamingMcapStorage(McapWriter):
    """rosbags' mcap storage plugin writing one named file, with small, promptly flushed chunks."""

    def __init__(self, path: pathlib.Path, chunk_compression: str, chunk_bytes: int, flush_interval: float) -> None:
        # McapWriter.__init__ names the file after the directory; ours takes the file name (rosbag2's).
        from importlib.metadata import version

        self.path = path
        self.bio = path.open("xb")
        self.bio.write(MCAP_MAGIC)
        rec = BytesIO()
        write_string(rec, "ros2")
        write_string(rec, f"rbot-bag (rosbags-{version('rosbags')})")
        write_record(self.bio, 0x01, rec)
        self.schemas, self.channels, self.chunks = [], [], []
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        self.compression = chunk_compression
        self.compressor = _compressor(chunk_compression)
        self.message_start_time, self.message_end_time = 2**63 - 1, 0
        self.channel_stats: dict[int, int] = {}
        self.chunk_bytes, self.flush_interval = chunk_bytes, flush_interval
        self.sequences: dict[int, int] = {}
        self.chunk_opened = 0.0
        self.pending_count = 0
        self.flushed_count = 0
        self.message_count = 0

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        # Same as rosbags, plus the type hash in the channel metadata (rosbag2 Jazzy writes it there too),
        # so a killed bag without metadata.yaml still knows every topic's RIHS01 hash.
        metadata = BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles), ("topic_type_hash", connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        channel = Channel(
            connection.id,
            connection.msgtype,
            connection.topic,
            connection.ext.serialization_format,
            metadata.getvalue(),
        )  # type: ignore[union-attr]
        self.channels.append(channel)
        self.channel_stats[connection.id] = 0
        self.sequences.setdefault(connection.id, 0)
        from rosbags.rosbag2.storage_mcap import write_channel

        write_channel(self.chunk.bio, channel, self.schemas)

    def write_message(self, cid: int, log_time: int, publish_time: int, data: bytes, seq: int) -> None:
        chunk = self.chunk
        if self.pending_count == 0:
            self.chunk_opened = time.monotonic()
        self.message_start_time = min(log_time, self.message_start_time)
        self.message_end_time = max(log_time, self.message_end_time)
        self.channel_stats[cid] += 1
        chunk.message_start_time = min(log_time, chunk.message_start_time)
        chunk.message_end_time = max(log_time, chunk.message_end_time)
        chunk.msgs[cid].append((log_time, chunk.bio.tell()))
        chunk.bio.write(REC.pack(OP_MESSAGE, MSG_HEAD.size + len(data)))
        chunk.bio.write(MSG_HEAD.pack(cid, seq & 0xFFFFFFFF, log_time, publish_time))
        chunk.bio.write(data)
        self.pending_count += 1
        self.message_count += 1
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Close and flush the pending chunk if it is big or old enough; True if it did."""
        if self.pending_count and (
            self.chunk.bio.tell() >= self.chunk_bytes or time.monotonic() - self.chunk_opened >= self.flush_interval
        ):
            self.close_chunk()
            return True
        return False

    def size(self) -> int:
        return self.bio.tell() + self.chunk.bio.tell()

    def close_chunk(self) -> None:
        # rosbags' close_chunk, minus its copies of the chunk body (which matter for 5 MB point clouds) when
        # uncompressed: the body is written straight from the pending buffer. CRC 0 (= not computed), as rosbags.
        chunk = self.chunk
        body: Any = chunk.bio.getbuffer()
        size = len(body)
        if self.compressor is not None:
            body = self.compressor(bytes(body))
        head = CHUNK_HEAD.pack(chunk.message_start_time, chunk.message_end_time, size, 0)
        head += struct.pack("<I", len(self.compression)) + self.compression.encode() + struct.pack("<Q", len(body))
        chunk_start = self.bio.tell()
        self.bio.write(REC.pack(OP_CHUNK, len(head) + len(body)))
        self.bio.write(head)
        self.bio.write(body)
        stored = len(body)
        del body
        chunk_end = self.bio.tell()
        offsets = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            index = struct.pack("<HI", cid, len(msgs) * 16) + b"".join(struct.pack("<QQ", ts, off) for ts, off in msgs)
            self.bio.write(REC.pack(OP_MESSAGE_INDEX, len(index)))
            self.bio.write(index)
        rec = BytesIO()
        rec.write(
            struct.pack(
                "<QQQQI",
                chunk.message_start_time,
                chunk.message_end_time,
                chunk_start,
                chunk_end - chunk_start,
                len(offsets) * 10,
            )
        )
        for cid, offset in offsets:
            rec.write(struct.pack("<HQ", cid, offset))
        rec.write(struct.pack("<Q", self.bio.tell() - chunk_end))
        write_string(rec, self.compression)
        rec.write(struct.pack("<QQ", stored, size))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        self.bio.flush()  # to the OS: survives kill -9 (not power loss; that would need fsync)
        self.flushed_count += self.pending_count
        self.pending_count = 0


def _dump_qos(profiles: list[Qos]) -> str:
    from ruamel.yaml import YAML

    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9(profiles), stream)
    return stream.getvalue().strip()


class StreamingWriter(Writer):
    """``rosbags.rosbag2.Writer`` (v9, mcap), crash-safe, split and compressed (see module doc).

    Use like the rosbags writer: ``open()``, ``add_connection(...)``, ``write_message(conn, log_time_ns,
    publish_time_ns, data)``, ``close()``. ``max_bag_size`` in bytes and ``max_bag_duration`` in seconds of bag
    time (0 = no limit) start a new file before the message that would exceed them; :meth:`split` does it now.
    """

    def __init__(
        self,
        path: pathlib.Path | str,
        *,
        chunk_bytes: int = 256 * 1024,
        flush_interval: float = 0.05,
        max_bag_size: int = 0,
        max_bag_duration: float = 0.0,
        compression_mode: str = "none",
        compression_format: str = "zstd",
        chunk_compression: str = "",
    ) -> None:
        if compression_mode not in COMPRESSION_MODES:
            raise BagError(f"compression mode {compression_mode!r} is not one of {COMPRESSION_MODES}")
        if compression_mode != "none" and compression_format != "zstd":
            raise BagError(f"compression format {compression_format!r}: only zstd is supported")
        if chunk_compression not in CHUNK_COMPRESSIONS:
            raise BagError(f"chunk compression {chunk_compression!r} is not one of {CHUNK_COMPRESSIONS}")
        if max_bag_size < 0 or max_bag_duration < 0:
            raise BagError(f"split limits must be >= 0, got size {max_bag_size}, duration {max_bag_duration}")
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.chunk_bytes, self.flush_interval = chunk_bytes, flush_interval
        self.max_bag_size, self.max_bag_duration_ns = int(max_bag_size), int(max_bag_duration * 1e9)
        self.mode, self.chunk_compression = compression_mode, chunk_compression
        self.files: list[dict[str, Any]] = []
        self._closed_flushed = 0
        self._file_start = 2**63 - 1
        self._file_end = 0
        self._qos_text: dict[int, str] = {}
        self._message_codec = _zstd().compress if compression_mode == "message" else None
        self._latched: set[int] = set()
        self._last_latched: dict[int, tuple[int, bytes, int]] = {}  # connection id -> (publish time, data, seq)

    # -- files
    def _file_path(self) -> pathlib.Path:
        return self.path / f"{self.path.name}_{len(self.files)}.mcap"

    def _new_storage(self) -> _StreamingMcapStorage:
        return _StreamingMcapStorage(self._file_path(), self.chunk_compression, self.chunk_bytes, self.flush_interval)

    def open(self) -> None:
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise BagError(f"{self.path} exists already, not overwriting") from None
        self.storage = self._new_storage()

    @property
    def _store(self) -> _StreamingMcapStorage:
        if self.storage is None:
            raise BagError(f"bag {self.path} is not open")
        return self.storage  # type: ignore[return-value]

    def add_connection(self, topic: str, msgtype: str, **kwargs: Any) -> Connection:  # type: ignore[override]
        conn = super().add_connection(topic, msgtype, **kwargs)
        profiles = list(conn.ext.offered_qos_profiles)  # type: ignore[union-attr]
        self._qos_text[conn.id] = _dump_qos(profiles)
        if profiles and all(getattr(p.durability, "value", p.durability) == TRANSIENT_LOCAL for p in profiles):
            self._latched.add(conn.id)
        return conn

    def _close_file(self) -> None:
        store = self._store
        sequences = dict(store.sequences)
        store.close(self.version, f"rbot-bag file {len(self.files)} of {self.path.name}")
        path = store.path
        if self.mode == "file":
            dst = path.with_name(path.name + ".zstd")
            tmp = dst.with_name(dst.name + ".tmp")
            with path.open("rb") as infile, _zstd().open(tmp, "wb") as outfile:
                shutil.copyfileobj(infile, outfile)
            tmp.replace(dst)
            path.unlink()
            path = dst
        start = self._file_start if store.message_count else 0
        self.files.append(
            {
                "path": path.name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": max(0, self._file_end - start) if store.message_count else 0},
                "message_count": store.message_count,
            }
        )
        self._closed_flushed += store.message_count
        self.storage = None
        self._sequences = sequences

    def split(self, repeat_latched_at: int | None = None) -> None:
        """Close the current file (completely: summary and footer) and continue in the next one.

        With ``repeat_latched_at`` (a log time, ns), the new file starts with the last message of each latched
        topic, logged at that time (see the module doc); without it (``reindex``) nothing is repeated."""
        self._close_file()
        store = self.storage = self._new_storage()
        store.sequences = dict(self._sequences)
        added = set()
        for conn in self.connections:
            if conn.msgtype not in added:
                store.add_msgtype(conn)
                added.add(conn.msgtype)
            store.add_connection(conn, self._qos_text[conn.id])
        self._file_start, self._file_end = 2**63 - 1, 0
        if repeat_latched_at is not None:
            for cid, (publish_time, data, seq) in sorted(self._last_latched.items()):
                store.write_message(cid, repeat_latched_at, publish_time, data, seq)
            if self._last_latched:
                self._file_start = self._file_end = repeat_latched_at

    def _due_split(self, log_time: int, size: int) -> bool:
        store = self._store
        if not store.message_count:
            return False
        if self.max_bag_size and store.size() + size > self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns) and log_time - self._file_start >= self.max_bag_duration_ns

    # -- messages
    def write_message(self, connection: Connection, log_time: int, publish_time: int, data: bytes) -> None:
        """Append one serialized message; ``log_time``/``publish_time`` in ns since the epoch."""
        if self._message_codec is not None:
            data = self._message_codec(data)
        if self._due_split(log_time, len(data)):
            self.split(repeat_latched_at=log_time)
        store = self._store
        seq = store.sequences[connection.id] = store.sequences[connection.id] + 1
        store.write_message(connection.id, log_time, publish_time, data, seq)
        if connection.id in self._latched:
            self._last_latched[connection.id] = (publish_time, data, seq)
        self.counts[connection.id] += 1
        self._file_start = min(self._file_start, log_time)
        self._file_end = max(self._file_end, log_time)
        self.min_timestamp = min(log_time, self.min_timestamp)
        self.max_timestamp = max(log_time, self.max_timestamp)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        self.write_message(connection, timestamp, timestamp, bytes(data))

    def maybe_flush(self) -> bool:
        """Flush the pending chunk if it is due (call this when idle, so a quiet topic is not held back)."""
        return self._store.maybe_flush()

    @property
    def flushed_count(self) -> int:
        """Messages already handed to the OS: these survive a ``kill -9`` of the writing process."""
        if self.storage is None:
            return sum(self.counts.values())
        return self._closed_flushed + self._store.flushed_count

    def close(self) -> None:
        """Close the last file and write metadata.yaml listing every file."""
        self._close_file()
        self.write_metadata()

    def write_metadata(self) -> None:
        from ruamel.yaml import YAML

        count = sum(self.counts.values())
        start = self.min_timestamp if count else 0
        info = {
            "version": self.version,
            "storage_identifier": "mcap",
            "relative_file_paths": [f["path"] for f in self.files],
            "duration": {"nanoseconds": max(0, self.max_timestamp - start) if count else 0},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msgtype,
                        "serialization_format": c.ext.serialization_format,  # type: ignore[union-attr]
                        "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),  # type: ignore
                        "type_description_hash": c.digest,
                    },
                    "message_count": self.counts[c.id],
                }
                for c in self.connections
            ],
            "compression_format": "zstd" if self.mode != "none" else "",
            "compression_mode": self.mode if self.mode != "none" else "",
            "files": self.files,
            "custom_data": self.custom_data or None,
            "ros_distro": "jazzy",
        }
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        stream = StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, stream)
        tmp = self.metapath.with_suffix(".yaml.tmp")
        tmp.write_text(stream.getvalue(), "utf8")
        tmp.replace(self.metapath)

    def abort(self) -> None:
        """Stop writing without a summary or metadata (the bag then reads as a killed one)."""
        storage, self.storage = self.storage, None
        if storage is not None:
            try:
                storage.bio.close()
            except OSError:
                pass


def qos_to_rosbags(profile: Any) -> Qos:
    """An rclpy ``QoSProfile`` as a rosbags ``Qos`` (the enum values are rmw's, shared by both)."""
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def _time(duration: Any) -> QosTime:
        sec, nsec = divmod(int(duration.nanoseconds), 10**9)
        return QosTime(sec, nsec)

    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _time(profile.deadline),
        _time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )
