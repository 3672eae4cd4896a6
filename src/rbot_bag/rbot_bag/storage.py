"""Reading rosbag2 bags: one or several ``.mcap`` / ``.mcap.zstd`` / ``.db3`` files, closed, killed or damaged.

``open_bag`` resolves the bag's files (:mod:`rbot_bag.bagdir`), indexes every file and merges them into one
time-sorted index (:class:`BagContents`). MCAP files go through the linear scan of :mod:`rbot_bag.mcap_scan`
(memory-mapped; a ``.mcap.zstd`` file is decompressed first), or the ``mcap`` library where the scan cannot
read them; ``.db3`` files through rosbags. A killed or damaged file keeps every record before the damage, and
:class:`Recovery` says what was kept and what was dropped. ``compression_mode: message`` payloads are
decompressed when asked for.

Writing lives in :mod:`rbot_bag.writer` (re-exported here: ``StreamingWriter``, ``qos_to_rosbags``); rewriting
(``convert``, ``reindex``) in :mod:`rbot_bag.convert`, which imports this module, never the other way.
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import pathlib
from collections.abc import Iterator, Sequence
from typing import Any

from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from rbot_bag.bagdir import BagError, BagLayout, resolve
from rbot_bag.damage import metadata_mismatches
from rbot_bag.damage import resolve as resolve_copies
from rbot_bag.mcap_scan import MCAP_MAGIC, Scan, UnknownCompression, library_scan, schema_text
from rbot_bag.split_copies import drop_split_copies
from rbot_bag.typesupport import UnknownMessageType, message_class
from rbot_bag.writer import StreamingWriter, qos_to_rosbags

__all__ = [
    "BagContents",
    "BagError",
    "Message",
    "Recovery",
    "StreamingWriter",
    "TopicInfo",
    "open_bag",
    "qos_to_rosbags",
]

FILE_KEY_SHIFT = 16  # channel keys are (file index << 16) | mcap channel id (a u16)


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
    schema_encoding: str = "ros2msg"


@dataclasses.dataclass(frozen=True)
class Recovery:
    """What reading a bag found wrong and what it did about it (all empty/False for a cleanly closed bag)."""

    truncated: bool
    bytes_total: int
    bytes_used: int
    dropped_partial_record: str
    metadata_problem: str
    metadata_counts_differ: tuple[str, ...]
    file_notes: tuple[str, ...] = ()
    stopped_file: str = ""  # the (last) file whose scan stopped early

    @property
    def clean(self) -> bool:
        return not (self.truncated or self.metadata_problem or self.metadata_counts_differ or self.file_notes)

    def report(self) -> str:
        """A human-readable paragraph, empty for a clean bag."""
        lines = list(self.file_notes)
        if self.truncated and " is damaged" in self.dropped_partial_record:
            lines.append(
                f"{self.stopped_file}: reading stopped at a damaged record, after {self.bytes_used} of "
                f"{self.bytes_total} bytes: {self.dropped_partial_record}; every record before it was kept."
            )
        elif self.truncated:
            lines.append(
                f"{self.stopped_file or 'mcap'} was not closed (no summary/footer): recovered every complete chunk, "
                f"{self.bytes_used} of {self.bytes_total} bytes"
                + (f"; dropped {self.dropped_partial_record} at the end" if self.dropped_partial_record else "")
                + ". Run `rbot-bag reindex BAG` to rewrite it as a closed bag for other tools."
            )
        if self.metadata_problem:
            lines.append(f"metadata.yaml: {self.metadata_problem}; topics, types and QoS were taken from the files.")
        if self.metadata_counts_differ:
            lines.append(
                "metadata.yaml counts differ from the files (files used): " + ", ".join(self.metadata_counts_differ)
            )
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Message:
    """One recorded message: raw CDR bytes, receive (log) and publish time (ns since the epoch), sequence number."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


class EntrySpan:
    """How many index entries there are and the log-time span they cover; ``entries`` are ``(log_time_ns, ...)``
    tuples in log-time order (one bag's, or several bags' merged: :class:`rbot_bag.merge.MergedBags`)."""

    entries: list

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


class BagContents(EntrySpan):
    """An indexed bag: topics, a time-sorted message index, and the recovery report.

    Payloads stay in the (memory-mapped) files until asked for, so a 1.5 GB bag costs no RAM to open. Use as a
    context manager, or call :meth:`close`. ``entries`` is a list of ``(log_time, channel_key, publish_time,
    source, offset, length, sequence)`` sorted by log time (stable, so file order breaks ties);
    :meth:`messages` turns them into :class:`Message`.
    """

    def __init__(
        self,
        layout: BagLayout,
        topics: dict[str, TopicInfo],
        channel_topics: dict[int, str],
        entries: list,
        sources: list,
        recovery: Recovery,
        file_sizes: Sequence[int],
    ) -> None:
        self.layout = layout
        self.path = layout.path
        self.files = layout.files
        self.mcap_path = layout.files[0]
        self.topics = topics
        self.channel_topics = channel_topics
        self.entries = entries
        self._sources = sources
        self.recovery = recovery
        self.size_bytes = int(sum(file_sizes))
        self._codec = _message_decompressor(layout.message_compression)

    def __enter__(self) -> BagContents:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for source in self._sources:
            if isinstance(source, mmap.mmap):
                source.close()
        self._sources = []

    def data(self, entry: tuple) -> bytes:
        """The payload of one index entry, as a new ``bytes`` object (decompressed if the bag compresses messages)."""
        src, off, length = entry[3], entry[4], entry[5]
        raw = bytes(self._sources[src][off : off + length])
        return self._codec(raw) if self._codec is not None else raw

    def head(self, entry: tuple, n: int) -> bytes:
        """The first ``n`` bytes of one entry's payload, without copying the rest (``--order header`` reads stamps)."""
        if self._codec is not None:
            return self.data(entry)[:n]
        src, off, length = entry[3], entry[4], entry[5]
        return bytes(self._sources[src][off : off + min(n, length)])

    def messages(self, topics: Sequence[str] | None = None) -> Iterator[Message]:
        """Every message (or those of ``topics``) in log-time order."""
        keep = set(topics) if topics else None
        names = self.channel_topics
        for entry in self.entries:
            topic = names[entry[1]]
            if keep is None or topic in keep:
                yield Message(topic, entry[0], entry[2], self.data(entry), entry[6])

    def file_index(self, entry: tuple) -> int:
        """Which of :attr:`files` an index entry comes from."""
        return entry[1] >> FILE_KEY_SHIFT



def _message_decompressor(fmt: str) -> Any:
    if not fmt:
        return None
    if fmt != "zstd":
        raise BagError(f"message compression {fmt!r} is not supported (zstd is)")
    from rbot_bag.mcap_scan import decompress

    return lambda raw: decompress("zstd", raw)


def _zstd_prefix(path: pathlib.Path) -> tuple[bytes, str]:
    """A ``.zstd`` file's content, or as much of it as decompresses, and what stopped it."""
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[no-redef]
    out, problem = bytearray(), ""
    decomp = zstd.ZstdDecompressor()
    with open(path, "rb") as fh:
        try:
            while block := fh.read(1 << 20):
                out += decomp.decompress(block)
                if decomp.eof:
                    break
        except zstd.ZstdError as exc:
            problem = f"the zstd stream is damaged ({exc})"
    if not problem and not decomp.eof:
        problem = "the zstd stream is cut short"
    return bytes(out), problem


def _stop_text(scan: Scan, size: int) -> str:
    if " is damaged" in scan.stop_reason:
        return f"reading stopped after {scan.used} of {size} bytes: {scan.stop_reason}"
    return f"was not closed: read {scan.used} of {size} bytes ({scan.stop_reason or 'no footer'})"


class _FileResult:
    def __init__(self, scan: Scan, size: int, closed: bool, note: str = "") -> None:
        self.scan, self.size, self.closed, self.note = scan, size, closed, note


def _scan_mcap(path: pathlib.Path, sources: list, key: int) -> _FileResult:
    note = ""
    if path.name.endswith(".zstd"):
        buf, problem = _zstd_prefix(path)
        note = f"{path.name}: {problem}; read what decompressed" if problem else ""
    else:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    size = len(buf)
    if size < len(MCAP_MAGIC) or buf[:8] != MCAP_MAGIC:
        if isinstance(buf, mmap.mmap):
            buf.close()
        what = (
            "is empty"
            if size == 0
            else f"is {size} bytes, not even an mcap header"
            if size < 8
            else "does not start with the mcap magic"
        )
        return _FileResult(Scan(sources, key), size, False, f"{path.name} {what}; nothing read from it")
    sources.append(buf)
    scan = Scan(sources, key)
    try:
        scan.run(len(sources) - 1, len(MCAP_MAGIC), size)
    except UnknownCompression as exc:
        scan = library_scan(_opener(path, buf), sources, key)
        note = f"{path.name}: a chunk compression rbot-bag's scan does not read ({exc}); read with the mcap library"
    ends_closed = bytes(buf[size - 8 : size]) == MCAP_MAGIC
    if ends_closed and scan.stop_reason and " is damaged" not in scan.stop_reason:  # closed, so not a kill
        scan.stop_reason += " (the file ends with the mcap magic, so it was closed: that record is damaged)"
    closed = scan.footer and not scan.stop_reason and ends_closed
    return _FileResult(scan, size, closed, note)


def _opener(path: pathlib.Path, buf: Any) -> Any:
    import io

    return (lambda: io.BytesIO(bytes(buf))) if path.name.endswith(".zstd") else (lambda: open(path, "rb"))


def _scan_db3(path: pathlib.Path, layout: BagLayout, sources: list, key: int) -> _FileResult:
    from rbot_bag.db3 import scan_db3

    scan = scan_db3(path, layout, sources, key)
    return _FileResult(scan, path.stat().st_size, True, scan.stop_reason)


def _topic_infos(
    layout: BagLayout, scans: list[Scan], damage: list[str]
) -> tuple[dict[str, TopicInfo], dict[int, str], list[str]]:
    """Topics from every file's channels; damaged schema/channel records are resolved and noted in ``damage``."""
    meta_topics = layout.topics_metadata
    infos: dict[str, TopicInfo] = {}
    channel_topics: dict[int, str] = {}
    problems: list[str] = []
    for file, scan in zip(layout.files, scans):
        damage += scan.damaged and [f"{file.name}: {d}" for d in scan.damaged]
        damage += resolve_copies(scan, file.name, meta_topics) + metadata_mismatches(scan, file.name, meta_topics)
        for cid, (topic, sid, _enc, meta) in sorted(scan.channels.items()):
            key = scan.file_key | cid
            channel_topics[key] = topic
            name, encoding, data = scan.schemas.get(sid, ("", "", b""))
            count = scan.counts.get(cid, 0)
            md = meta_topics.get(topic, {}).get("topic_metadata", {}) or {}
            qos = _qos_dicts(topic, (md.get("offered_qos_profiles"), meta.get("offered_qos_profiles", "")), problems)
            type_hash = meta.get("topic_type_hash") or str(md.get("type_description_hash", "") or "")
            meta_type = str(md.get("type", "") or "")
            msgtype = meta_type if meta_type and name != meta_type and not _importable(name) else (name or meta_type)
            if topic in infos:  # one topic on several channels or files: merge
                old = infos[topic]
                infos[topic] = dataclasses.replace(
                    old, count=old.count + count, channel_ids=old.channel_ids + (key,), qos=old.qos or qos
                )
            else:
                infos[topic] = TopicInfo(
                    topic, msgtype, count, qos, schema_text(encoding, data), type_hash, (key,), encoding
                )
    return infos, channel_topics, problems


def _importable(msgtype: str) -> bool:
    try:
        message_class(msgtype)
    except UnknownMessageType:
        return False
    return True


def _qos_dicts(topic: str, candidates: tuple, problems: list[str]) -> tuple[dict[str, Any], ...]:
    for source in candidates:
        if not source:
            continue
        try:
            qos = tuple(dump_qos_v9(parse_qos(source)))
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for a profile it cannot parse
            problems.append(f"the QoS of {topic} does not parse ({type(exc).__name__}: {str(exc)[:120]})")
            continue
        if qos:
            return qos
    return ()


def open_bag(path: pathlib.Path | str, *, topics: Sequence[str] | None = None) -> BagContents:
    """Index a bag directory (or one bag file) and return its topics and message index.

    Works on cleanly closed bags, on bags whose writer was killed and on damaged ones: see :class:`Recovery`.
    With ``topics`` only those topics are kept. The result holds the files open: use it as a context manager.
    """
    layout = resolve(path)
    sources: list = []
    results: list[_FileResult] = []
    try:
        for k, file in enumerate(layout.files):
            key = k << FILE_KEY_SHIFT
            is_db3 = file.name.endswith((".db3", ".db3.zstd"))
            results.append(_scan_db3(file, layout, sources, key) if is_db3 else _scan_mcap(file, sources, key))
    except OSError as exc:
        for s in sources:
            if isinstance(s, mmap.mmap):
                s.close()
        raise BagError(f"cannot read {path}: {exc}") from None
    if all(r.note and not r.scan.channels and not r.scan.entries for r in results):
        raise BagError(f"nothing readable in {path}: " + "; ".join(r.note for r in results))
    scans = [r.scan for r in results]
    damage: list[str] = []
    infos, channel_topics, qos_problems = _topic_infos(layout, scans, damage)
    keep = set(topics) if topics else None
    entries = [
        e for s in scans for e in s.entries if e[1] in channel_topics and (keep is None or channel_topics[e[1]] in keep)
    ]
    entries.sort(key=lambda e: e[0])
    if len(layout.files) > 1:
        entries, infos = drop_split_copies(entries, infos, channel_topics)
    differ = []
    meta_topics = layout.topics_metadata
    for topic, info in infos.items():
        recorded = meta_topics.get(topic, {}).get("message_count")
        if recorded is not None and recorded != info.count:
            differ.append(f"{topic}: metadata {recorded}, files {info.count}")
    if keep is not None:
        infos = {t: i for t, i in infos.items() if t in keep}
    open_files = [(f, r) for f, r in zip(layout.files, results) if not r.closed]
    notes = list(layout.notes) + [r.note for r in results if r.note] + damage
    for f, r in open_files[:-1] if len(layout.files) > 1 else []:
        notes.append(f"{f.name}: {_stop_text(r.scan, r.size)}")
    last = open_files[-1][1] if open_files else None
    meta_problem = layout.metadata_problem or (
        f"unreadable or partial ({'; '.join(qos_problems)})" if qos_problems else ""
    )
    recovery = Recovery(
        bool(open_files),
        sum(r.size for r in results),
        sum(r.scan.used if not r.closed else r.size for r in results),
        (last.scan.stop_reason if last is not None else ""),
        meta_problem,
        tuple(differ),
        tuple(notes),
        open_files[-1][0].name if open_files else "",
    )
    return BagContents(layout, infos, channel_topics, entries, sources, recovery, [r.size for r in results])

