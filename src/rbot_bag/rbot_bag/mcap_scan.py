"""Reading one MCAP file: a hand-written linear scan, and the ``mcap`` library's reader for what it cannot read.

The scan walks the records in file order (MCAP specification, https://mcap.dev/spec: ``opcode u8, length u64,
body``; strings are ``u32 length + utf-8``, byte arrays ``u32 length + bytes``). It needs no summary, footer or
index, so it reads a file whose writer was killed: it stops at the first record the file cuts short, or at the
first record it finds damaged, and says where (:attr:`Scan.stop_reason`). It goes on past DataEnd into the
summary section, where a C++ writer puts channels that never got a message. Unknown opcodes (attachments,
metadata, indexes, statistics) are skipped by their length, and so is any padding a record carries after
its fields. Chunks are uncompressed, zstd or lz4 (rosbag2's and the library's choices); a chunk that carries a
CRC32 of its content (the C++ and Python mcap writers compute one, rosbags writes 0) must match it.

It is kept because it reads faster than the library's reader (``benchmarks/bench_bags.py`` prints the ratio).
Anything it cannot read (a chunk compression it does not know) goes to :func:`library_scan`, which gives the
same index from ``mcap.stream_reader``. ``tests/bags/test_bag_formats.py`` holds both to the library's
messages.

An index entry is ``(log_time, channel_key, publish_time, source, offset, length, sequence)``: ``source`` is
an index into the shared list of buffers (memory maps or decompressed chunks); ``channel_key`` is
``file_key | channel_id``, so that channels of several files of one bag never collide.
"""

from __future__ import annotations

import functools
import struct
import zlib
from typing import Any

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_DATA_END = 0x07, 0x0F
RECORD_NAMES = {OP_HEADER: "header", OP_FOOTER: "footer", OP_SCHEMA: "schema", OP_CHANNEL: "channel",
                OP_MESSAGE: "message", OP_CHUNK: "chunk", OP_MESSAGE_INDEX: "message index", 0x08: "chunk index",
                0x09: "attachment", 0x0A: "attachment index", 0x0B: "statistics", 0x0C: "metadata",
                0x0D: "metadata index", 0x0E: "summary offset", OP_DATA_END: "data end"}
REC = struct.Struct("<BQ")
MSG_HEAD = struct.Struct("<HIQQ")
CHUNK_HEAD = struct.Struct("<QQQI")
TEXT_SCHEMAS = ("ros2msg", "ros2idl", "jsonschema", "")


class ScanDamage(ValueError):
    """A record whose fields do not fit inside it, or a chunk that does not decompress."""


@functools.lru_cache(maxsize=None)
def codec(compression: str) -> Any:
    """The decompress function for a chunk compression name (looked up once: a failed import is slow)."""
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return zstd.decompress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress
    return None


def decompress(compression: str, data: bytes, size: int = -1) -> bytes:
    """A chunk's records; ScanDamage if the compression is unknown or the data does not decompress."""
    fn = codec(compression)
    if fn is None:
        raise UnknownCompression(compression)
    try:
        out = fn(data)
    except Exception as exc:  # noqa: BLE001 - each codec raises its own error type for corrupt data
        raise ScanDamage(f"{compression} data does not decompress ({type(exc).__name__}: {exc})") from None
    if size >= 0 and len(out) != size:
        raise ScanDamage(f"{compression} chunk decompressed to {len(out)} bytes, header says {size}")
    return out


class UnknownCompression(ScanDamage):
    """A chunk compression this scan does not read (the library may)."""


def _string(buf: Any, pos: int, end: int) -> tuple[bytes, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > end:
        raise ScanDamage(f"a string of {n} bytes at byte {pos} runs past its record")
    return bytes(buf[pos + 4 : pos + 4 + n]), pos + 4 + n


def schema_text(encoding: str, data: bytes) -> str:
    """The schema as text for the text encodings; "" for binary ones (protobuf descriptors, flatbuffers)."""
    if encoding not in TEXT_SCHEMAS:
        return ""
    return data.decode("utf-8", errors="replace")


class Scan:
    """The records of one file: schemas, channels, per-channel counts and message index entries.

    ``schemas``: ``{id: (name, encoding, data bytes)}``; ``channels``: ``{id: (topic, schema_id,
    message_encoding, metadata)}`` (the first definition of each id). After :meth:`run`, ``used`` is the end of
    the last good record and ``stop_reason`` is "" (reached the footer or the end), or what cut the scan short,
    naming the record and its byte offset. A chunk whose framing is intact but whose content is damaged (CRC,
    decompression, a record inside it) is left out and the scan goes on after it (``damaged`` says which).
    ``redefined`` lists each schema or channel id defined again with different content (a summary section
    repeats them: a flipped byte in one copy shows here), ``{("schema" | "channel", id): [(byte, value), ...]}``
    with every version in file order, so the reader can choose the copy that agrees with metadata.yaml.
    """

    def __init__(self, sources: list, file_key: int) -> None:
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[str, int, str, dict[str, str]]] = {}
        self.counts: dict[int, int] = {}
        self.entries: list[tuple[int, int, int, int, int, int, int]] = []
        self.sources = sources
        self.file_key = file_key
        self.used = 0
        self.stop_reason = ""
        self.footer = False
        self.damaged: list[str] = []
        self.redefined: dict[tuple[str, int], list[tuple[int, Any]]] = {}
        self._at = (0, 0)  # (opcode, byte offset) of the top-level record being read, for the messages
        self._inner = -1  # byte offset inside the chunk being read, or -1
        self._first_at: dict[tuple[str, int], Any] = {}

    def run(self, src: int, start: int, end: int) -> None:
        """Scan ``sources[src][start:end]`` (the bytes after the magic)."""
        try:
            self.used, self.stop_reason = self._records(src, start, end, top=True)
        except UnknownCompression:
            raise
        except (ScanDamage, struct.error) as exc:
            op, at = self._at
            self.stop_reason = f"the {RECORD_NAMES.get(op, f'opcode 0x{op:02x}')} record at byte {at} is damaged: {exc}"

    def _records(self, src: int, pos: int, end: int, top: bool) -> tuple[int, str]:
        buf = self.sources[src]
        while pos < end:
            if end - pos < REC.size:
                return pos, "a cut record header"
            op, length = REC.unpack_from(buf, pos)
            body = pos + REC.size
            if body + length > end:
                name = RECORD_NAMES.get(op, f"opcode 0x{op:02x}") + " record"
                where = f" at byte {pos}" if top else f" at byte {pos} of the chunk at byte {self._at[1]}"
                return pos, (f"a partial {name}" if top else f"a partial {name} inside a chunk") + where
            if top:
                self._at = (op, pos)
            else:
                self._inner = pos
            if top and op == OP_CHUNK:
                try:
                    self._record(src, buf, op, body, body + length)
                except UnknownCompression:
                    raise
                except (ScanDamage, struct.error) as exc:  # framing intact: leave this chunk out, read on
                    self.damaged.append(f"the chunk record at byte {pos} is damaged ({exc}); its messages are left out")
            else:
                self._record(src, buf, op, body, body + length)
            pos = body + length
            if top:
                self.used = pos
            if op == OP_FOOTER:
                self.footer = True
                return pos, ""
        return pos, ""

    def _record(self, src: int, buf: Any, op: int, body: int, end: int) -> None:
        if op == OP_MESSAGE:
            if end - body < MSG_HEAD.size:
                raise ScanDamage(f"a message record of {end - body} bytes")
            cid, seq, log_time, pub_time = MSG_HEAD.unpack_from(buf, body)
            self.counts[cid] = self.counts.get(cid, 0) + 1
            start = body + MSG_HEAD.size
            self.entries.append((log_time, self.file_key | cid, pub_time, src, start, end - start, seq))
        elif op == OP_CHUNK:
            self._chunk(src, buf, body, end)
        elif op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", buf, body)
            name, p = _string(buf, body + 2, end)
            encoding, p = _string(buf, p, end)
            data, p = _string(buf, p, end)
            if sid:  # id 0 means "no schema" and may not be defined
                self._define("schema", self.schemas, sid,
                             (name.decode(errors="replace"), encoding.decode(errors="replace"), data))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, body)
            topic, p = _string(buf, body + 4, end)
            encoding, p = _string(buf, p, end)
            (mlen,) = struct.unpack_from("<I", buf, p)
            p += 4
            mend = p + mlen
            if mend > end:
                raise ScanDamage(f"channel {cid}'s metadata runs past its record")
            meta: dict[str, str] = {}
            while p < mend:
                key, p = _string(buf, p, mend)
                value, p = _string(buf, p, mend)
                meta[key.decode(errors="replace")] = value.decode(errors="replace")
            self._define("channel", self.channels, cid,
                         (topic.decode(errors="replace"), sid, encoding.decode(errors="replace"), meta))

    def _define(self, kind: str, table: dict, key: int, value: Any) -> None:
        """First definition wins; a different later one is kept in ``redefined`` (with the first) for the reader."""
        at = self._inner if self._inner >= 0 else self._at[1]
        where = at if self._inner < 0 else (self._at[1], at)
        if key not in table:
            table[key] = value
            self._first_at[(kind, key)] = where
        elif table[key] != value:
            versions = self.redefined.setdefault((kind, key), [(self._first_at[(kind, key)], table[key])])
            versions.append((where, value))

    def _chunk(self, src: int, buf: Any, body: int, end: int) -> None:
        _start, _end, size, crc = CHUNK_HEAD.unpack_from(buf, body)
        comp, p = _string(buf, body + CHUNK_HEAD.size, end)
        (clen,) = struct.unpack_from("<Q", buf, p)
        if p + 8 + clen > end:
            raise ScanDamage(f"its data of {clen} bytes runs past the record")
        if comp:
            self.sources.append(decompress(comp.decode(errors="replace"), bytes(buf[p + 8 : p + 8 + clen]), size))
            inner, pos, stop = len(self.sources) - 1, 0, len(self.sources[-1])
        else:
            inner, pos, stop = src, p + 8, p + 8 + clen
        if crc and zlib.crc32(memoryview(self.sources[inner])[pos:stop]) != crc:  # 0 = not computed (rosbags)
            raise ScanDamage(f"its content does not match its CRC32 {crc:#010x}")
        n_entries, counts = len(self.entries), dict(self.counts)
        try:
            _pos, cut = self._records(inner, pos, stop, top=False)
            if cut:
                raise ScanDamage(f"it is complete but holds {cut}")
        except (ScanDamage, struct.error) as exc:
            del self.entries[n_entries:]  # the chunk is whole but its content is not: keep none of it
            self.counts = counts
            if self._inner >= 0 and not str(exc).startswith("it is complete"):
                op = buf_op(self.sources[inner], self._inner)
                raise ScanDamage(f"its {op} record at byte {self._inner} of the chunk: {exc}") from None
            raise
        finally:
            self._inner = -1


def buf_op(buf: Any, pos: int) -> str:
    """The record name of the opcode at ``buf[pos]``."""
    try:
        op = buf[pos]
    except IndexError:
        return "cut"
    return RECORD_NAMES.get(op, f"opcode 0x{op:02x}")


def library_scan(open_file: Any, sources: list, file_key: int) -> Scan:
    """The same index as :class:`Scan`, built with the ``mcap`` library's stream reader (payloads in memory).

    ``open_file()`` returns a binary file object of the mcap. Used where the hand-written scan meets something
    it does not read (a chunk compression it does not know); stops where the library stops.
    """
    scan = Scan(sources, file_key)
    try:
        from mcap.exceptions import McapError
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader
    except ImportError:
        scan.stop_reason = "a chunk compression rbot-bag does not read, and the mcap library is not installed"
        return scan
    payload = bytearray()
    src = len(sources)
    sources.append(payload)  # filled below; bytearray slices are bytes-like, data() copies them out
    with open_file() as fh:
        try:
            for record in StreamReader(fh, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                if isinstance(record, Message):
                    scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
                    scan.entries.append(
                        (
                            record.log_time,
                            file_key | record.channel_id,
                            record.publish_time,
                            src,
                            len(payload),
                            len(record.data),
                            record.sequence,
                        )
                    )
                    payload += record.data
                elif isinstance(record, Schema) and record.id:
                    scan.schemas[record.id] = (record.name, record.encoding, bytes(record.data))
                elif isinstance(record, Channel):
                    scan.channels[record.id] = (
                        record.topic,
                        record.schema_id,
                        record.message_encoding,
                        dict(record.metadata),
                    )
                elif isinstance(record, Footer):
                    scan.footer = True
                    break
        except (McapError, EOFError, ValueError, KeyError, struct.error, OSError) as exc:
            scan.stop_reason = f"the mcap library stopped: {type(exc).__name__}: {str(exc)[:160]}"
        scan.used = fh.tell()
    sources[src] = bytes(payload)
    return scan
