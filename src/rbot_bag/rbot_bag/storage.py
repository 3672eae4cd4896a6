"""Reading and writing rosbag2 directories (``metadata.yaml`` v9 + one ``.mcap`` file).

Writing goes through ``rosbags.rosbag2.Writer`` (so the metadata and the mcap summary are the ones rosbags
produces, which ``ros2 bag`` on a real Jazzy host reads), with one change to its mcap storage plugin: chunks are
closed and flushed to the OS early, when a chunk reaches ``chunk_bytes`` or its oldest message is
``flush_interval`` seconds old, instead of at 1 MiB. A ``kill -9`` therefore loses at most the pending chunk,
i.e. only messages that were never reported as written (:attr:`StreamingWriter.flushed_count`).

Reading is a linear scan of the mcap data section (``open_bag``). It does not need the summary section or
``metadata.yaml``, so it also reads a bag whose recorder was killed: the scan stops at the first record the
file cuts short and :class:`BagContents.recovery` says what was kept and what was dropped. The mcap record
layout follows the MCAP specification (https://mcap.dev/spec): ``opcode u8, length u64, body``, strings are
``u32 length + utf-8``.

Only uncompressed, zstd and lz4 chunks are read (rosbag2's own choices).
"""
from __future__ import annotations

import dataclasses
import mmap
import os
import pathlib
import struct
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from io import BytesIO
from typing import Any

import yaml
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, PendingChunk, write_channel, write_string

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_DATA_END = 0x07, 0x0F
_REC = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")


class BagError(ValueError):
    """A bag directory or mcap file that cannot be read at all (not merely truncated)."""


# ----------------------------------------------------------------------------------------------- writing
class _StreamingMcapStorage(McapWriter):
    """rosbags' mcap storage plugin with small, promptly flushed chunks and real publish times.

    ``chunk_bytes`` and ``flush_interval`` are class attributes set by :class:`StreamingWriter` before the
    plugin is created (rosbags constructs the plugin itself, with a fixed signature).
    """

    chunk_bytes = 256 * 1024
    flush_interval = 0.05

    def __init__(self, path: pathlib.Path, compression: Any) -> None:
        super().__init__(path, compression)
        self.sequences: dict[int, int] = {}
        self.chunk_opened = 0.0
        self.pending_count = 0
        self.flushed_count = 0
        self.topic_hashes: dict[int, str] = {}

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        # Same as rosbags, plus the type hash in the channel metadata (rosbag2 Jazzy writes it there too),
        # so a killed bag without metadata.yaml still knows every topic's RIHS01 hash.
        metadata = BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles), ("topic_type_hash", connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(
            Channel(connection.id, connection.msgtype, connection.topic,
                    connection.ext.serialization_format, metadata.getvalue())  # type: ignore[union-attr]
        )
        self.channel_stats[connection.id] = 0
        self.sequences[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def write_message(self, connection: Connection, log_time: int, publish_time: int, data: bytes) -> None:
        cid = connection.id
        chunk = self.chunk
        if self.pending_count == 0:
            self.chunk_opened = time.monotonic()
        self.message_start_time = min(log_time, self.message_start_time)
        self.message_end_time = max(log_time, self.message_end_time)
        self.channel_stats[cid] += 1
        chunk.message_start_time = min(log_time, chunk.message_start_time)
        chunk.message_end_time = max(log_time, chunk.message_end_time)
        chunk.msgs[cid].append((log_time, chunk.bio.tell()))
        seq = self.sequences[cid] = self.sequences[cid] + 1
        chunk.bio.write(_REC.pack(_OP_MESSAGE, _MSG_HEAD.size + len(data)))
        chunk.bio.write(_MSG_HEAD.pack(cid, seq & 0xFFFFFFFF, log_time, publish_time))
        chunk.bio.write(data)
        self.pending_count += 1
        self.maybe_flush()

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        self.write_message(connection, timestamp, timestamp, bytes(data))

    def maybe_flush(self) -> bool:
        """Close and flush the pending chunk if it is big or old enough; True if it did."""
        if self.pending_count and (
            self.chunk.bio.tell() >= self.chunk_bytes or time.monotonic() - self.chunk_opened >= self.flush_interval
        ):
            self.close_chunk()
            return True
        return False

    def close_chunk(self) -> None:
        # rosbags' close_chunk, minus its copies of the chunk body (which matter for 5 MB point clouds): the
        # body is written straight from the pending buffer. Uncompressed, CRC 0 (= not computed), as rosbags.
        chunk = self.chunk
        body = chunk.bio.getbuffer()
        size = len(body)
        head = _CHUNK_HEAD.pack(chunk.message_start_time, chunk.message_end_time, size, 0) + b"\0\0\0\0"
        head += struct.pack("<Q", size)
        chunk_start = self.bio.tell()
        self.bio.write(_REC.pack(_OP_CHUNK, len(head) + size))
        self.bio.write(head)
        self.bio.write(body)
        del body
        chunk_end = self.bio.tell()
        offsets = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            index = struct.pack("<HI", cid, len(msgs) * 16) + b"".join(struct.pack("<QQ", ts, off) for ts, off in msgs)
            self.bio.write(_REC.pack(_OP_MESSAGE_INDEX, len(index)))
            self.bio.write(index)
        rec = BytesIO()
        rec.write(struct.pack("<QQQQI", chunk.message_start_time, chunk.message_end_time, chunk_start,
                              chunk_end - chunk_start, len(offsets) * 10))
        for cid, offset in offsets:
            rec.write(struct.pack("<HQ", cid, offset))
        rec.write(struct.pack("<Q", self.bio.tell() - chunk_end))
        write_string(rec, "")
        rec.write(struct.pack("<QQ", size, size))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        self.bio.flush()  # to the OS: survives kill -9 (not power loss; that would need fsync)
        self.flushed_count += self.pending_count
        self.pending_count = 0


class StreamingWriter(Writer):
    """``rosbags.rosbag2.Writer`` (v9, mcap) whose chunks are small and flushed promptly (see module doc).

    Use like the rosbags writer: ``open()``, ``add_connection(...)``, ``write_message(conn, log_time_ns,
    publish_time_ns, data)``, ``close()``.
    """

    def __init__(self, path: pathlib.Path | str, *, chunk_bytes: int = 256 * 1024, flush_interval: float = 0.05):
        storage = type("_Storage", (_StreamingMcapStorage,), {"chunk_bytes": chunk_bytes, "flush_interval": flush_interval})
        self.STORAGE_PLUGINS = {StoragePlugin.MCAP: storage}  # instance attribute shadows the class mapping
        self.chunk_bytes, self.flush_interval = chunk_bytes, flush_interval
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)

    @property
    def _store(self) -> _StreamingMcapStorage:
        if self.storage is None:
            raise BagError(f"bag {self.path} is not open")
        return self.storage  # type: ignore[return-value]

    def write_message(self, connection: Connection, log_time: int, publish_time: int, data: bytes) -> None:
        """Append one serialized message; ``log_time``/``publish_time`` in ns since the epoch."""
        self._store.write_message(connection, log_time, publish_time, data)
        self.counts[connection.id] += 1
        self.min_timestamp = min(log_time, self.min_timestamp)
        self.max_timestamp = max(log_time, self.max_timestamp)

    def maybe_flush(self) -> bool:
        """Flush the pending chunk if it is due (call this when idle, so a quiet topic is not held back)."""
        return self._store.maybe_flush()

    @property
    def flushed_count(self) -> int:
        """Messages already handed to the OS: these survive a ``kill -9`` of the writing process."""
        return self._store.flushed_count if self.storage is not None else sum(self.counts.values())


def qos_to_rosbags(profile: Any) -> Qos:
    """An rclpy ``QoSProfile`` as a rosbags ``Qos`` (the enum values are rmw's, shared by both)."""
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def _time(duration: Any) -> QosTime:
        sec, nsec = divmod(int(duration.nanoseconds), 10**9)
        return QosTime(sec, nsec)

    return Qos(
        QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)), _time(profile.deadline), _time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)), _time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


# ----------------------------------------------------------------------------------------------- reading
@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: ``qos`` is the list of offered profiles as rosbag2 v9 dicts."""

    topic: str
    msgtype: str
    count: int
    qos: tuple[dict[str, Any], ...]
    msgdef: str
    type_hash: str
    channel_ids: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class Recovery:
    """What a scan of a bag found wrong and what it did about it (all empty/False for a cleanly closed bag)."""

    truncated: bool
    bytes_total: int
    bytes_used: int
    dropped_partial_record: str
    metadata_problem: str
    metadata_counts_differ: tuple[str, ...]

    @property
    def clean(self) -> bool:
        return not (self.truncated or self.metadata_problem or self.metadata_counts_differ)

    def report(self) -> str:
        """A human-readable paragraph, empty for a clean bag."""
        lines = []
        if self.truncated:
            lines.append(
                f"mcap was not closed (no summary/footer): recovered every complete chunk, "
                f"{self.bytes_used} of {self.bytes_total} bytes"
                + (f"; dropped a partial {self.dropped_partial_record} at the end" if self.dropped_partial_record else "")
                + ". Run `rbot-bag reindex BAG` to rewrite it as a closed bag for other tools."
            )
        if self.metadata_problem:
            lines.append(f"metadata.yaml: {self.metadata_problem}; topics, types and QoS were taken from the mcap.")
        if self.metadata_counts_differ:
            lines.append("metadata.yaml counts differ from the mcap (mcap used): " + ", ".join(self.metadata_counts_differ))
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Message:
    """One recorded message: raw CDR bytes, receive (log) time and publish time, both ns since the epoch."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes


class BagContents:
    """A scanned bag: topics, a time-sorted message index, and the recovery report.

    Payloads stay in the (memory-mapped) file until asked for, so a 1.5 GB bag costs no RAM to open. Use as a
    context manager, or call :meth:`close`. ``entries`` is a list of ``(log_time, channel_id, publish_time,
    source, offset, length)`` sorted by log time (stable); :meth:`messages` turns them into :class:`Message`.
    """

    def __init__(self, path: pathlib.Path, mcap_path: pathlib.Path, topics: dict[str, TopicInfo],
                 channel_topics: dict[int, str], entries: list, sources: list, recovery: Recovery) -> None:
        self.path = path
        self.mcap_path = mcap_path
        self.topics = topics
        self.channel_topics = channel_topics
        self.entries = entries
        self._sources = sources
        self.recovery = recovery

    def __enter__(self) -> BagContents:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._sources:
            self._sources[0].close()
            self._sources = []

    def data(self, entry: tuple) -> bytes:
        """The payload of one index entry, as a new ``bytes`` object."""
        _t, _c, _p, src, off, length = entry
        return self._sources[src][off:off + length]

    def messages(self, topics: Sequence[str] | None = None) -> Iterator[Message]:
        """Every message (or those of ``topics``) in log-time order."""
        keep = set(topics) if topics else None
        names = self.channel_topics
        for entry in self.entries:
            topic = names[entry[1]]
            if keep is None or topic in keep:
                yield Message(topic, entry[0], entry[2], self.data(entry))

    @property
    def message_count(self) -> int:
        return len(self.entries)

    @property
    def start_ns(self) -> int:
        return self.entries[0][0] if self.entries else 0

    @property
    def end_ns(self) -> int:
        return self.entries[-1][0] if self.entries else 0

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


def _find_mcap(path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """(bag directory, mcap file) for a bag directory or an .mcap path."""
    if path.is_file():
        return path.parent, path
    if not path.is_dir():
        raise BagError(f"no bag at {path}")
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"expected exactly one .mcap file in {path}, found {[f.name for f in files]}")
    return path, files[0]


def _string(buf: Any, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _decompress(compression: str, data: bytes) -> bytes:
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return zstd.decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagError(f"unsupported mcap chunk compression {compression!r}")


class _Scan:
    def __init__(self, sources: list) -> None:
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[str, int, dict[str, str]]] = {}
        self.counts: dict[int, int] = {}
        self.entries: list[tuple[int, int, int, int, int, int]] = []
        self.sources = sources

    def records(self, src: int, pos: int, end: int) -> tuple[int, str]:
        """Parse the records in sources[src][pos:end].

        Returns (end of the last complete record, "" or the name of a record the end cuts short).
        """
        buf = self.sources[src]
        entries, counts = self.entries, self.counts
        head = _MSG_HEAD.size
        while pos < end:
            if end - pos < _REC.size:
                return pos, "record header"
            op, length = _REC.unpack_from(buf, pos)
            body = pos + _REC.size
            if body + length > end:
                return pos, {_OP_CHUNK: "chunk", _OP_MESSAGE: "message"}.get(op, f"record (opcode 0x{op:02x})")
            if op == _OP_MESSAGE:
                cid, _seq, log_time, pub_time = _MSG_HEAD.unpack_from(buf, body)
                counts[cid] = counts.get(cid, 0) + 1
                entries.append((log_time, cid, pub_time, src, body + head, length - head))
            elif op == _OP_CHUNK:
                _start, _end, _size, _crc = _CHUNK_HEAD.unpack_from(buf, body)
                comp, p = _string(buf, body + _CHUNK_HEAD.size)
                (clen,) = struct.unpack_from("<Q", buf, p)
                if comp:
                    self.sources.append(_decompress(comp, bytes(buf[p + 8:p + 8 + clen])))
                    inner_src, inner_pos, inner_end = len(self.sources) - 1, 0, len(self.sources[-1])
                else:
                    inner_src, inner_pos, inner_end = src, p + 8, p + 8 + clen
                _stop, cut = self.records(inner_src, inner_pos, inner_end)
                if cut:
                    raise BagError(f"chunk at byte {pos} is complete but its content is cut short ({cut})")
            elif op == _OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", buf, body)
                name, p = _string(buf, body + 2)
                _enc, p = _string(buf, p)
                data, p = _string(buf, p)
                self.schemas[sid] = (name, data)
            elif op == _OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, p = _string(buf, body + 4)
                _enc, p = _string(buf, p)
                (mlen,) = struct.unpack_from("<I", buf, p)
                p += 4
                meta: dict[str, str] = {}
                mend = p + mlen
                while p < mend:
                    key, p = _string(buf, p)
                    meta[key], p = _string(buf, p)
                self.channels[cid] = (topic, sid, meta)
            elif op in (_OP_DATA_END, _OP_FOOTER):
                return body + length, ""
            pos = body + length
        return pos, ""


def _read_metadata(bagdir: pathlib.Path) -> tuple[dict[str, Any] | None, str]:
    meta_path = bagdir / "metadata.yaml"
    if not meta_path.exists():
        return None, "missing (the recorder did not close the bag)"
    try:
        info = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
        topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    except Exception as exc:  # noqa: BLE001 - any defect means "partial"; we report it and use the mcap
        return None, f"unreadable or partial ({type(exc).__name__}: {exc})"
    return topics, ""


def open_bag(path: pathlib.Path | str, *, topics: Sequence[str] | None = None) -> BagContents:
    """Scan a bag directory (or a bare ``.mcap``) and return its topics and message index.

    Works on cleanly closed bags and on bags whose writer was killed: see :class:`Recovery`. With ``topics``
    only those topics are kept. The result holds the file open: use it as a context manager.
    """
    bagdir, mcap_path = _find_mcap(pathlib.Path(path))
    size = mcap_path.stat().st_size
    if size < len(MCAP_MAGIC):
        raise BagError(f"{mcap_path} is {size} bytes: not even an mcap header")
    with open(mcap_path, "rb") as fh:
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        if mm[:8] != MCAP_MAGIC:
            raise BagError(f"{mcap_path} does not start with the mcap magic")
        scan = _Scan([mm])
        used, cut = scan.records(0, 8, size)
        closed = not cut and size > 16 and mm[size - 8:size] == MCAP_MAGIC
    except Exception:
        mm.close()
        raise
    keep = set(topics) if topics else None
    channel_topics = {cid: ch[0] for cid, ch in scan.channels.items()}
    entries = [e for e in scan.entries if e[1] in channel_topics and (keep is None or channel_topics[e[1]] in keep)]
    entries.sort(key=lambda e: e[0])

    meta_topics, meta_problem = _read_metadata(bagdir)
    infos: dict[str, TopicInfo] = {}
    for cid, (topic, sid, meta) in sorted(scan.channels.items()):
        schema_name, msgdef = scan.schemas.get(sid, ("", ""))
        count = scan.counts.get(cid, 0)
        md = (meta_topics or {}).get(topic, {}).get("topic_metadata", {})
        qos_dicts: tuple = ()
        for source in (md.get("offered_qos_profiles"), meta.get("offered_qos_profiles", "")):
            try:
                qos_dicts = tuple(dump_qos_v9(parse_qos(source))) if source else ()
            except (KeyError, TypeError, ValueError) as exc:
                meta_problem = meta_problem or f"unreadable or partial (QoS of {topic}: {type(exc).__name__} {exc})"
                continue
            if qos_dicts:
                break
        type_hash = meta.get("topic_type_hash") or md.get("type_description_hash", "")
        if topic in infos:  # one topic on two channels: merge
            old = infos[topic]
            infos[topic] = dataclasses.replace(old, count=old.count + count, channel_ids=old.channel_ids + (cid,))
        else:
            infos[topic] = TopicInfo(topic, schema_name, count, qos_dicts, msgdef, type_hash, (cid,))
    differ = []
    if meta_topics is not None:
        for topic, info in infos.items():
            recorded = meta_topics.get(topic, {}).get("message_count")
            if recorded is not None and recorded != info.count:
                differ.append(f"{topic}: metadata {recorded}, mcap {info.count}")
    if keep is not None:
        infos = {t: i for t, i in infos.items() if t in keep}
    recovery = Recovery(not closed, size, used, cut if not closed else "", meta_problem, tuple(differ))
    return BagContents(bagdir, mcap_path, infos, channel_topics, entries, scan.sources, recovery)


def reindex(path: pathlib.Path | str) -> pathlib.Path:
    """Rewrite a (possibly killed) bag as a cleanly closed one, in place; returns the bag directory.

    The recovered messages are written to ``<bag>.reindex.tmp`` with :class:`StreamingWriter`, then the
    old mcap and metadata.yaml are replaced (the old mcap is kept as ``*.mcap.orig``).
    """
    with open_bag(path) as bag:
        return _reindex(bag)


def _reindex(bag: BagContents) -> pathlib.Path:
    tmp = bag.path.with_name(bag.path.name + ".reindex.tmp")
    if tmp.exists():
        raise BagError(f"{tmp} exists; remove it first")
    writer = StreamingWriter(tmp, chunk_bytes=1 << 20, flush_interval=3600.0)
    writer.open()
    conns = {}
    for topic, info in bag.topics.items():
        conns[topic] = writer.add_connection(
            topic, info.msgtype, msgdef=info.msgdef, rihs01=info.type_hash or "RIHS01_" + "0" * 64,
            offered_qos_profiles=parse_qos(list(info.qos)),
        )
    for m in bag.messages():
        writer.write_message(conns[m.topic], m.log_time, m.publish_time, m.data)
    writer.close()
    new_mcap = next(tmp.glob("*.mcap"))
    os.replace(bag.mcap_path, str(bag.mcap_path) + ".orig")
    os.replace(new_mcap, bag.mcap_path)
    # rosbags names the mcap after its directory: point metadata.yaml at the original file name.
    meta = yaml.safe_load((tmp / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = [bag.mcap_path.name]
    info["files"][0]["path"] = bag.mcap_path.name
    (bag.path / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    (tmp / "metadata.yaml").unlink()
    tmp.rmdir()
    return bag.path
