"""Per-topic drop counts (rosbag2 #1467, #477, #2007): what ``record`` received, lost and got late.

- **lost**: gaps in the publisher's sequence numbers. DDS numbers each writer's samples 1, 2, 3, ...
  (rclpy's ``publication_sequence_number``), but a sample does not say which writer sent it, so the count is
  exact for a topic with one publisher and unknown (``None``, shown as ``?``) once a second run of numbers
  appears (a second publisher, or one that restarted): then the samples cannot be told apart. A publisher that
  started before the recording loses nothing (its first number is where its run starts).
- **late**: received more than ``late_ms`` after the publisher stamped it (``received_timestamp -
  source_timestamp``; across hosts this includes their clock offset).

The recorder writes the table into metadata.yaml's ``custom_data`` (:data:`METADATA_KEY`, JSON), so
``rbot-bag info`` shows what the recording knew.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

METADATA_KEY = "rbot_bag.drops"
DEFAULT_LATE_MS = 50.0  # later than this (behind schedule in play, after the source stamp in record) is late


class TopicStats:
    """Counts for one topic, fed one ``message_info`` at a time from the subscription callback."""

    def __init__(self, late_ns: int) -> None:
        self.late_ns = late_ns
        self.received = 0
        self.late = 0
        self._gaps = 0
        self._last = 0  # the publisher's last sequence number; -1 once a second run appeared
        self._one_run = True

    def seen(self, info: Mapping[str, Any]) -> None:
        self.received += 1
        recv, sent = info.get("received_timestamp") or 0, info.get("source_timestamp") or 0
        if recv and sent and recv - sent > self.late_ns:
            self.late += 1
        seq = info.get("publication_sequence_number")
        if not seq or not self._one_run:
            return
        if self._last and seq <= self._last:  # numbers went back: another writer (or a restart)
            self._one_run = False
            return
        if self._last:
            self._gaps += seq - self._last - 1
        self._last = seq

    @property
    def lost(self) -> int | None:
        return self._gaps if self._one_run else None

    def row(self) -> dict[str, Any]:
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
