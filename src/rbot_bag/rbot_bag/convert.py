"""``rbot-bag convert`` and ``rbot-bag reindex``: rewrite bags (db3 → mcap, split → single, recompress, repair).

``convert`` reads one or more input bags (any layout :func:`rbot_bag.storage.open_bag` reads), merges their
messages in log-time order and writes each output bag described by a YAML file in ``ros2 bag convert -o``'s
format::

    output_bags:
    - uri: merged                  # the bag directory to create
      storage_id: mcap             # only mcap is written
      max_bagfile_size: 0          # bytes, 0 = one file
      max_bagfile_duration: 0      # seconds, 0 = one file
      compression_mode: file       # none | file | message
      compression_format: zstd
      storage_preset_profile: zstd_fast   # none | zstd_fast | zstd_small: zstd-compressed mcap chunks
      topics: [/joint_states]      # with all_topics / regex / exclude_topics / exclude_regex
      all_topics: true

Cropping and topic selection on the command line (:class:`Crop`): ``--start-time/--end-time`` (seconds since the
epoch) or ``--start-offset/--end-offset`` (seconds from the inputs' first message), and ``--topics``, ``-e/--regex``,
``--exclude-topics``, ``--exclude-regex`` on top of each output's own selection.

``reindex`` rewrites a killed or damaged bag in place: one closed file per input file, ``metadata.yaml``
listing them; the originals are kept as ``*.orig``.
"""

from __future__ import annotations

import dataclasses
import heapq
import os
import pathlib
import shutil
from collections.abc import Iterator, Sequence
from typing import Any

import yaml
from rosbags.rosbag2.metadata import parse_qos

from rbot_bag.bagdir import BagError, read_text_safely
from rbot_bag.selection import TopicFilter
from rbot_bag.storage import BagContents, open_bag
from rbot_bag.writer import StreamingWriter

SUPPORTED_KEYS = {
    "uri",
    "storage_id",
    "max_bagfile_size",
    "max_bagfile_duration",
    "compression_mode",
    "compression_format",
    "storage_preset_profile",
    "topics",
    "all_topics",
    "all",
    "regex",
    "exclude_topics",
    "exclude_regex",
    "exclude",
}
PRESETS = {"": "", "none": "", "zstd_fast": "zstd", "zstd_small": "zstd", "fastwrite": ""}
UNKNOWN_HASH = "RIHS01_" + "0" * 64


@dataclasses.dataclass(frozen=True)
class OutputBag:
    """One entry of ``output_bags``; ``ignored`` lists keys of the YAML this tool does not use."""

    uri: pathlib.Path
    max_bag_size: int
    max_bag_duration: float
    compression_mode: str
    chunk_compression: str
    select: TopicFilter
    ignored: tuple[str, ...]


def _output_bag(entry: Any, base: pathlib.Path) -> OutputBag:
    if not isinstance(entry, dict) or "uri" not in entry:
        raise BagError(f"each output_bags entry needs a uri, got {entry!r}")
    storage = str(entry.get("storage_id") or "mcap")
    if storage != "mcap":
        raise BagError(f"storage_id {storage!r}: rbot-bag writes mcap only")
    preset = str(entry.get("storage_preset_profile") or "")
    if preset not in PRESETS:
        raise BagError(f"storage_preset_profile {preset!r} is not one of {sorted(k for k in PRESETS if k)}")
    mode = str(entry.get("compression_mode") or "none").lower()
    fmt = str(entry.get("compression_format") or "zstd").lower()
    if mode != "none" and fmt != "zstd":
        raise BagError(f"compression_format {fmt!r}: only zstd is supported")
    exclude_regex = entry.get("exclude_regex") or entry.get("exclude") or ""
    select = TopicFilter.build(
        entry.get("topics") or [],
        str(entry.get("regex") or ""),
        entry.get("exclude_topics") or [],
        str(exclude_regex),
        bool(entry.get("all_topics", entry.get("all", False))),
    )
    if select.empty:
        select = dataclasses.replace(select, all_topics=True)  # ros2 bag convert takes every topic by default
    uri = pathlib.Path(str(entry["uri"]))
    return OutputBag(
        uri if uri.is_absolute() else base / uri,
        int(entry.get("max_bagfile_size") or 0),
        float(entry.get("max_bagfile_duration") or 0),
        mode,
        PRESETS[preset],
        select,
        tuple(sorted(set(entry) - SUPPORTED_KEYS)),
    )


def load_output_options(path: pathlib.Path | str) -> list[OutputBag]:
    """The ``output_bags`` of a ``ros2 bag convert -o`` YAML file (uris relative to the current directory)."""
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(read_text_safely(path))
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {path}: {exc}") from None
    bags = data.get("output_bags") if isinstance(data, dict) else None
    if not isinstance(bags, list) or not bags:
        raise BagError(f"{path}: expected a non-empty 'output_bags' list")
    return [_output_bag(entry, pathlib.Path.cwd()) for entry in bags]


def _writer(out: OutputBag | pathlib.Path, **kw: Any) -> StreamingWriter:
    if isinstance(out, OutputBag):
        kw = dict(
            max_bag_size=out.max_bag_size,
            max_bag_duration=out.max_bag_duration,
            compression_mode=out.compression_mode,
            chunk_compression=out.chunk_compression,
        )
        out = out.uri
    writer = StreamingWriter(out, chunk_bytes=1 << 20, flush_interval=3600.0, **kw)
    writer.open()
    return writer


def _connections(writer: StreamingWriter, bags: Sequence[Any], select: Any = None) -> dict[str, Any]:
    conns: dict[str, Any] = {}
    for bag in bags:
        for topic, info in bag.topics.items():
            if topic in conns or (select is not None and not select(topic)):
                continue
            conns[topic] = writer.add_connection(
                topic,
                info.msgtype,
                msgdef=info.msgdef,
                rihs01=info.type_hash or UNKNOWN_HASH,
                offered_qos_profiles=parse_qos(list(info.qos)),
            )
    return conns


@dataclasses.dataclass(frozen=True)
class Crop:
    """What ``convert`` keeps of the merged inputs (rosbag2 #1455, #1970): a time window and a topic filter.

    ``start_ns``/``end_ns`` are log times (ns since the epoch, both ends kept); ``start_offset``/``end_offset``
    are seconds from the first message of the merged inputs, used where the absolute time is not given.
    ``select`` (a :class:`~rbot_bag.selection.TopicFilter`) applies on top of each output bag's own selection."""

    start_ns: int | None = None
    end_ns: int | None = None
    start_offset: float | None = None
    end_offset: float | None = None
    select: Any = None

    def window(self, first_ns: int) -> tuple[int, int]:
        start = self.start_ns if self.start_ns is not None else None
        end = self.end_ns if self.end_ns is not None else None
        if start is None and self.start_offset is not None:
            start = first_ns + int(round(self.start_offset * 1e9))
        if end is None and self.end_offset is not None:
            end = first_ns + int(round(self.end_offset * 1e9))
        start, end = (start if start is not None else -(2**63)), (end if end is not None else 2**63)
        if end < start:
            raise BagError(f"the end of the time window ({end} ns) is before its start ({start} ns)")
        return start, end


def convert(
    inputs: Sequence[pathlib.Path | str], outputs: Sequence[OutputBag], crop: Crop | None = None
) -> dict[pathlib.Path, int]:
    """Write every output bag from the merged inputs, cropped; returns ``{output uri: messages written}``."""
    crop = crop or Crop()
    for out in outputs:
        if os.path.lexists(out.uri):
            raise BagError(f"{out.uri} exists already, not overwriting")
    bags = [open_bag(p) for p in inputs]
    written: dict[pathlib.Path, int] = {}
    try:
        first = min((b.start_ns for b in bags if b.entries), default=0)
        start, end = crop.window(first)
        for out in outputs:
            select = out.select if crop.select is None else (lambda t, a=out.select, b=crop.select: a(t) and b(t))
            written[out.uri] = _write_output(bags, out, select, start, end)
    finally:
        for bag in bags:
            bag.close()
    return written


def _in_window(bag: BagContents, k: int, conns: dict[str, Any], start: int, end: int) -> Iterator[tuple]:
    """``(log time, k, entry)`` of bag ``k``'s kept messages (a function: ``k`` and ``bag`` are bound per bag; a
    generator expression would see the last bag's)."""
    names = bag.channel_topics
    for e in bag.entries:
        if start <= e[0] <= end and names[e[1]] in conns:
            yield e[0], k, e


def _write_output(bags: Sequence[BagContents], out: OutputBag, select: Any, start: int, end: int) -> int:
    writer = _writer(out)
    try:
        conns = _connections(writer, bags, select)
        streams = [_in_window(bag, k, conns, start, end) for k, bag in enumerate(bags)]
        n = 0
        for log_time, k, entry in heapq.merge(*streams, key=lambda item: (item[0], item[1])):
            bag = bags[k]
            writer.write_message(conns[bag.channel_topics[entry[1]]], log_time, entry[2], bag.data(entry))
            n += 1
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return n


def reindex(path: pathlib.Path | str) -> pathlib.Path:
    """Rewrite a (possibly killed) bag as a cleanly closed one, in place; returns the bag directory.

    Each storage file is rewritten closed (with its summary), under its own name without ``.zstd``; the
    originals are kept as ``*.orig``. metadata.yaml then lists every file.
    """
    with open_bag(path) as bag:
        return reindex_bag(bag)


def reindex_bag(bag: BagContents) -> pathlib.Path:
    """Rewrite ``bag`` closed, in place; see the module doc."""
    tmp = bag.path / ".rbot-bag-reindex.tmp"
    if os.path.lexists(tmp):
        raise BagError(f"{tmp} exists (an interrupted reindex?); remove it first")
    writer = _writer(tmp)
    try:
        conns = _connections(writer, [bag])
        by_file: dict[int, list] = {}
        for entry in bag.entries:
            by_file.setdefault(bag.file_index(entry), []).append(entry)
        for k in range(len(bag.files)):
            if k:  # a file of a split bag starts with the latched topics' last messages again (rbot_bag.writer)
                writer.split(repeat_latched_at=by_file[k][0][0] if by_file.get(k) else None)
            for entry in by_file.get(k, []):
                writer.write_message(conns[bag.channel_topics[entry[1]]], entry[0], entry[2], bag.data(entry))
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    names = []
    for k, old in enumerate(bag.files):
        name = old.name[: -len(".zstd")] if old.name.endswith(".zstd") else old.name
        if name.endswith(".db3"):
            name = name[: -len(".db3")] + ".mcap"
        os.replace(old, old.with_name(old.name + ".orig"))
        os.replace(tmp / writer.files[k]["path"], bag.path / name)
        writer.files[k]["path"] = name
        names.append(name)
    meta = yaml.safe_load((tmp / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = names
    info["files"] = writer.files
    meta_path = bag.path / "metadata.yaml"
    if os.path.lexists(meta_path) and not meta_path.is_file():
        raise BagError(f"{meta_path} is not a regular file; the reindexed files are in place, metadata not written")
    meta_path.with_suffix(".yaml.tmp").write_text(yaml.safe_dump(meta, sort_keys=False))
    os.replace(meta_path.with_suffix(".yaml.tmp"), meta_path)
    shutil.rmtree(tmp, ignore_errors=True)
    return bag.path
