"""The reading side of the latched copies a split writes (rosbag2 #1482; the writing side is
:meth:`rbot_bag.writer.StreamingWriter.split`): each file of a split bag starts with the last message of every
latched topic again, so it plays alone; a reader of the whole bag drops those copies, so every message is read once.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def drop_split_copies(
    entries: list, infos: dict[str, Any], channel_topics: dict[int, str]
) -> tuple[list, dict[str, Any]]:
    """Drop the copies of latched messages a split wrote at the start of each later file (rbot_bag.writer): the
    same topic, sequence number and publish time seen again. Each file alone keeps its copy."""
    latched = {
        t for t, i in infos.items() if i.qos and all(q.get("durability") == "transient_local" for q in i.qos)
    }
    if not latched:
        return entries, infos
    seen: set[tuple] = set()
    dropped: dict[str, int] = {}
    kept = []
    for e in entries:
        topic = channel_topics[e[1]]
        if topic in latched and e[6]:
            key = (topic, e[6], e[2])
            if key in seen:
                dropped[topic] = dropped.get(topic, 0) + 1
                continue
            seen.add(key)
        kept.append(e)
    for topic, n in dropped.items():
        infos[topic] = dataclasses.replace(infos[topic], count=infos[topic].count - n)
    return kept, infos
