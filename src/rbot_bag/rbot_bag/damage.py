"""What a damaged file's schema and channel records say, and which copy to believe (issue 22).

A closed MCAP file holds each schema and channel record twice: in the data section (rosbag2 and rbot-bag put
them in the first chunk) and again in the summary section. A few flipped bytes in one copy leave the other
intact; :class:`~rbot_bag.mcap_scan.Scan` keeps every differing version (``Scan.redefined``), and
:func:`resolve` picks the one that agrees with metadata.yaml (the topic it lists, the type it gives the topic),
else one whose type imports, else the first, and says which it took and why. :func:`metadata_mismatches` then
names each record that still disagrees with metadata.yaml (a topic it does not list, a type it calls otherwise).

Every note names the file, the record (kind, id, byte offset) and what is wrong with it, so an error that
follows (nothing left to play) blames the file, not the user's topic selection.
"""

from __future__ import annotations

from typing import Any

from rbot_bag.mcap_scan import Scan
from rbot_bag.typesupport import UnknownMessageType, message_class


def where(at: Any) -> str:
    """A record's place: ``byte N``, or ``byte M of the chunk at byte N`` for one inside a chunk."""
    if isinstance(at, tuple):
        return f"byte {at[1]} of the chunk at byte {at[0]}"
    return f"byte {at}"


def _imports(msgtype: str) -> bool:
    try:
        message_class(msgtype)
    except UnknownMessageType:
        return False
    return True


def _score(kind: str, value: Any, meta_topics: dict[str, Any], meta_types: set[str]) -> tuple[int, str]:
    """How well one version agrees with metadata.yaml (higher is better) and why, for the note."""
    if kind == "channel":
        if value[0] in meta_topics:
            return 2, f"its topic {value[0]} is in metadata.yaml"
        return 0, ""
    if value[0] in meta_types:
        return 2, f"its type {value[0]} is metadata.yaml's"
    if _imports(value[0]):
        return 1, f"its type {value[0]} imports"
    return 0, ""


def _describe(kind: str, value: Any) -> str:
    if kind == "channel":
        return f"topic {value[0]!r}, schema {value[1]}, encoding {value[2]!r}"
    return f"type {value[0]!r}, encoding {value[1]!r}, {len(value[2])} bytes of definition"


def resolve(scan: Scan, file_name: str, meta_topics: dict[str, Any]) -> list[str]:
    """Choose, in place, one version of each schema/channel the file defines twice differently; the notes."""
    meta_types = {str((m.get("topic_metadata") or {}).get("type", "")) for m in meta_topics.values()}
    notes = []
    for (kind, key), versions in sorted(scan.redefined.items()):
        ranked = [(_score(kind, v, meta_topics, meta_types), -k, at, v) for k, (at, v) in enumerate(versions)]
        (score, why), _k, at, value = max(ranked, key=lambda r: (r[0][0], r[1]))
        (scan.channels if kind == "channel" else scan.schemas)[key] = value
        others = "; ".join(f"at {where(a)}: {_describe(kind, v)}" for a, v in versions if v != value)
        because = f"because {why}" if score else "the first (no copy agrees with metadata.yaml)"
        notes.append(
            f"{file_name}: the {kind} record {key} is written more than once with different content, so one copy "
            f"is damaged; used the one at {where(at)} ({_describe(kind, value)}), {because}; the other: {others}"
        )
    return notes


def metadata_mismatches(scan: Scan, file_name: str, meta_topics: dict[str, Any]) -> list[str]:
    """Channel/schema records that disagree with metadata.yaml (only where the bag has one)."""
    if not meta_topics:
        return []
    notes = []
    in_files = {topic for topic, *_ in scan.channels.values()}
    missing = sorted(set(meta_topics) - in_files)
    for cid, (topic, sid, _enc, _meta) in sorted(scan.channels.items()):
        if topic not in meta_topics:
            guess = f" (it lists {', '.join(missing)}, which no channel of the file names)" if missing else ""
            notes.append(
                f"{file_name}: channel record {cid} names topic {topic!r}, which metadata.yaml does not list"
                f"{guess}: the channel record may be damaged"
            )
            continue
        meta_type = str((meta_topics[topic].get("topic_metadata") or {}).get("type", "") or "")
        if sid and sid not in scan.schemas:
            notes.append(
                f"{file_name}: channel record {cid} ({topic}) refers to schema {sid}, which the file does not define: "
                "the channel or schema record is damaged"
            )
        elif sid and meta_type and scan.schemas[sid][0] != meta_type:
            notes.append(
                f"{file_name}: schema record {sid} calls the type of {topic} {scan.schemas[sid][0]!r}, metadata.yaml "
                f"calls it {meta_type!r}: the schema record may be damaged; the type is taken from metadata.yaml"
            )
    return notes
