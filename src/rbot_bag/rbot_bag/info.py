"""``rbot-bag info``: topics, types, counts, duration and time range of a bag (closed or killed)."""

from __future__ import annotations

import dataclasses
import datetime
import json
import pathlib

from rbot_bag.drops import drop_table, from_metadata
from rbot_bag.storage import open_bag


@dataclasses.dataclass(frozen=True)
class TopicSummary:
    topic: str
    msgtype: str
    count: int
    latched: bool
    reliable: bool


@dataclasses.dataclass(frozen=True)
class BagInfo:
    """Counts come from scanning the mcap (not from metadata.yaml), so a killed bag reports what it holds."""

    path: pathlib.Path
    topics: tuple[TopicSummary, ...]
    message_count: int
    start_ns: int
    end_ns: int
    size_bytes: int
    recovery_note: str
    files: tuple[str, ...] = ()
    storage_id: str = "mcap"
    compression: str = ""
    drops: dict | None = None  # the recorder's table (rbot_bag.drops): {late_ms, topics: {t: {received, lost, late}}}

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def counts(self) -> dict[str, int]:
        return {t.topic: t.count for t in self.topics}

    def to_json_text(self) -> str:
        """``rbot-bag info --json``: the same facts for scripts (times in ns)."""
        data = dataclasses.asdict(self)
        data["path"] = str(self.path)
        data["duration_s"] = self.duration_s
        data["topics"] = {t.topic: {k: v for k, v in dataclasses.asdict(t).items() if k != "topic"}
                          for t in self.topics}
        return json.dumps(data, indent=2, sort_keys=True)


def bag_info(path: pathlib.Path | str) -> BagInfo:
    with open_bag(path) as bag:
        topics = tuple(
            TopicSummary(
                t.topic,
                t.msgtype,
                t.count,
                bool(t.qos) and all(q["durability"] == "transient_local" for q in t.qos),
                bool(t.qos) and all(q["reliability"] == "reliable" for q in t.qos),
            )
            for t in sorted(bag.topics.values(), key=lambda t: t.topic)
        )
        names = tuple(f.name for f in bag.files)
        storage = "sqlite3" if all(n.endswith((".db3", ".db3.zstd")) for n in names) else "mcap"
        meta = bag.layout.metadata or {}
        mode = str(meta.get("compression_mode") or "")
        compression = f"{meta.get('compression_format') or 'zstd'} ({mode})" if mode else ""
        return BagInfo(
            bag.path,
            topics,
            bag.message_count,
            bag.start_ns,
            bag.end_ns,
            bag.size_bytes,
            bag.recovery.report(),
            names,
            storage,
            compression,
            from_metadata(meta.get("custom_data")),
        )


def _stamp(ns: int) -> str:
    when = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return f"{when:%Y-%m-%d %H:%M:%S.%f} UTC ({ns // 10**9}.{ns % 10**9:09d})"  # exact: a float has 16 digits


def format_info(info: BagInfo) -> str:
    width = max([len(t.topic) for t in info.topics] + [5])
    lines = [
        f"Files:             {info.path}: " + (", ".join(info.files) or "-"),
        f"Bag size:          {info.size_bytes / 2**20:.2f} MiB",
        f"Storage id:        {info.storage_id}" + (f", compression {info.compression}" if info.compression else ""),
        f"Duration:          {info.duration_s:.9f} s",
        f"Start:             {_stamp(info.start_ns)}",
        f"End:               {_stamp(info.end_ns)}",
        f"Messages:          {info.message_count}",
        "Topic information:",
    ]
    for t in info.topics:
        flags = ", ".join(f for f, on in (("latched", t.latched), ("reliable", t.reliable)) if on) or "best effort"
        lines.append(f"  {t.topic:<{width}}  {t.msgtype:<32} count: {t.count:<8} ({flags})")
    if info.drops:
        late = info.drops.get("late_ms", "?")
        lines.append("Recorded drops (what the recorder saw):")
        lines += drop_table(info.drops["topics"], "received", f"late (> {late} ms)")
    if info.recovery_note:
        lines.append("Note: " + info.recovery_note.replace("\n", "\n      "))
    return "\n".join(lines)
