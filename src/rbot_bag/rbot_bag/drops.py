"""Per-topic drop counts (rosbag2 #1467, #477, #2007): what ``record`` received, lost and got late.

- **lost**: gaps in the publishers' sequence numbers. DDS numbers each writer's samples 1, 2, 3, ...
  (rclpy's ``publication_sequence_number``), but a message does not say which writer sent it, so each sample
  is given to the writer whose last number is the highest below its own (several publishers on one topic each
  keep their own run); a number with no such run starts a new one (a publisher that joined, or started before the
  recording, loses nothing). With one publisher the count is exact; with several it is a lower bound.
- **late**: received more than ``late_ms`` after the publisher stamped it (``received_timestamp -
  source_timestamp``; across hosts this includes their clock offset).

The recorder writes the table into metadata.yaml's ``custom_data`` (:data:`METADATA_KEY`, JSON), so
``rbot-bag info`` shows what the recording knew.
"""

from __future__ import annotations

import bisect
import json
from collections.abc import Mapping
from typing import Any

METADATA_KEY = "rbot_bag.drops"
DEFAULT_LATE_MS = 50.0  # later than this (behind schedule in play, after the source stamp in record) is late


class TopicStats:
    """Counts for one topic, fed one ``(message_info)`` at a time from the subscription callback."""

    def __init__(self, late_ns: int) -> None:
        self.late_ns = late_ns
        self.received = 0
        self.lost = 0
        self.late = 0
        self._runs: list[int] = []  # each publisher's last sequence number, sorted

    def seen(self, info: Mapping[str, Any]) -> None:
        self.received += 1
        recv, sent = info.get("received_timestamp") or 0, info.get("source_timestamp") or 0
        if recv and sent and recv - sent > self.late_ns:
            self.late += 1
        seq = info.get("publication_sequence_number")
        if not seq:
            return
        runs = self._runs
        j = bisect.bisect_left(runs, seq) - 1
        if j >= 0:
            self.lost += seq - runs[j] - 1
            del runs[j]
        bisect.insort(runs, seq)

    def row(self) -> dict[str, int]:
        return {"received": self.received, "lost": self.lost, "late": self.late}


def drop_table(rows: Mapping[str, Mapping[str, Any]], count: str, late: str) -> list[str]:
    """The per-topic table ending ``record`` and ``play`` and in ``info``: ``count`` column, lost, late."""
    width = max([len(t) for t in rows] + [5])
    out = [f"  {'topic':<{width}}  {count:>9}  {'lost':>6}  {late}"]
    for topic, row in sorted(rows.items()):
        lost = "?" if row.get("lost") is None else row["lost"]
        extra = f"  (latched value sent again {row['republished']}x)" if row.get("republished") else ""
        out.append(f"  {topic:<{width}}  {row.get(count, 0):>9}  {lost:>6}  {row.get('late', 0)}{extra}")
    return out


def to_metadata(rows: Mapping[str, Mapping[str, Any]], late_ms: float) -> dict[str, str]:
    return {METADATA_KEY: json.dumps({"late_ms": late_ms, "topics": dict(rows)}, sort_keys=True)}


def from_metadata(custom_data: Any) -> dict[str, Any] | None:
    """The recorder's table from metadata.yaml's ``custom_data``, or None (another recorder, or damaged)."""
    if not isinstance(custom_data, Mapping) or METADATA_KEY not in custom_data:
        return None
    try:
        data = json.loads(str(custom_data[METADATA_KEY]))
    except ValueError:
        return None
    return data if isinstance(data, dict) and isinstance(data.get("topics"), dict) else None
