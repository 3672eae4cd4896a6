"""Several bags read as one (``rbot-bag play -i BAG1 -i BAG2``, rosbag2 #1604, #1511), and ``--order header``.

:func:`open_bags` opens each bag with :func:`rbot_bag.storage.open_bag` and merges their message indexes by log
time (ties: the earlier ``-i`` first). The result answers what :class:`~rbot_bag.player.Player` asks of one bag
(``topics``, ``channel_topics``, ``entries``, ``data``, ``recovery``, start and duration), so the controls and
services work on the merged timeline exactly as on one bag. A bag's channel keys get its position in the list in
their upper bits (:data:`BAG_KEY_SHIFT`), so channels of different bags never collide and :meth:`data` knows which
bag holds a payload. A topic in several bags is one topic (its counts added; the first bag's QoS and type).

:func:`header_order` re-sorts an index by each message's ``header.stamp`` (rosbag2 #1876): for a type whose first
field is a ``std_msgs/Header``, the stamp is read from the CDR bytes (4-byte encapsulation header, then
``int32 sec, uint32 nanosec``, little- or big-endian as the encapsulation says); other messages keep their receive
time.
"""

from __future__ import annotations

import dataclasses
import heapq
import pathlib
import struct
from collections.abc import Iterator, Sequence
from typing import Any

from rbot_bag.bagdir import BagError
from rbot_bag.storage import BagContents, EntrySpan, TopicInfo, open_bag
from rbot_bag.typesupport import UnknownMessageType, message_class

BAG_KEY_SHIFT = 40  # a bag's own channel keys use 32 bits (file index << 16 | channel id)
_STAMP = {0: struct.Struct(">iI"), 1: struct.Struct("<iI")}  # CDR encapsulation kind & 1: 0 = big, 1 = little endian


class MergedRecovery:
    """Each bag's recovery report, prefixed with the bag's path."""

    def __init__(self, bags: Sequence[BagContents]) -> None:
        self.parts = [(bag.path, bag.recovery) for bag in bags]

    @property
    def clean(self) -> bool:
        return all(r.clean for _p, r in self.parts)

    def report(self) -> str:
        return "\n".join(f"{path}: {r.report()}" for path, r in self.parts if not r.clean)


def _rekeyed(entries: list, k: int) -> Iterator[tuple[int, int, tuple]]:
    """``(log time, k, entry with bag k's channel key)`` for a heap merge (a function, so ``k`` is bound now)."""
    shift = k << BAG_KEY_SHIFT
    for e in entries:
        yield e[0], k, (e[0], shift | e[1], *e[2:])


class MergedBags(EntrySpan):
    """Several open bags as one time-ordered index; see the module docstring. Closes them on :meth:`close`."""

    def __init__(self, bags: Sequence[BagContents]) -> None:
        self.bags = list(bags)
        self.path = pathlib.Path(" + ".join(str(b.path) for b in bags))
        self.files = [f for b in bags for f in b.files]
        self.topics: dict[str, TopicInfo] = {}
        self.channel_topics: dict[int, str] = {}
        for k, bag in enumerate(bags):
            shift = k << BAG_KEY_SHIFT
            self.channel_topics.update({shift | key: topic for key, topic in bag.channel_topics.items()})
            for topic, info in bag.topics.items():
                ids = tuple(shift | c for c in info.channel_ids)
                old = self.topics.get(topic)
                self.topics[topic] = (
                    dataclasses.replace(info, channel_ids=ids)
                    if old is None
                    else dataclasses.replace(old, count=old.count + info.count, channel_ids=old.channel_ids + ids)
                )
        streams = [_rekeyed(bag.entries, k) for k, bag in enumerate(bags)]
        self.entries = [item[2] for item in heapq.merge(*streams, key=lambda item: (item[0], item[1]))]
        self.recovery = MergedRecovery(bags)
        self.size_bytes = sum(b.size_bytes for b in bags)

    def __enter__(self) -> MergedBags:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for bag in self.bags:
            bag.close()

    def data(self, entry: tuple) -> bytes:
        return self.bags[entry[1] >> BAG_KEY_SHIFT].data(entry)

    def head(self, entry: tuple, n: int) -> bytes:
        return self.bags[entry[1] >> BAG_KEY_SHIFT].head(entry, n)



def open_bags(paths: Sequence[pathlib.Path | str] | pathlib.Path | str) -> BagContents | MergedBags:
    """One bag (``open_bag``) or several merged by log time; use the result as a context manager."""
    if isinstance(paths, (str, pathlib.Path)):
        return open_bag(paths)
    if not paths:
        raise BagError("no bag given")
    if len(paths) == 1:
        return open_bag(paths[0])
    bags: list[BagContents] = []
    try:
        for path in paths:
            bags.append(open_bag(path))
    except BaseException:
        for bag in bags:
            bag.close()
        raise
    return MergedBags(bags)


def _has_header(msgtype: str) -> bool:
    try:
        fields = message_class(msgtype).get_fields_and_field_types()
    except UnknownMessageType:
        return False
    first = next(iter(fields.values()), "")
    return first == "std_msgs/Header"


def header_stamp_ns(data: bytes) -> int | None:
    """``header.stamp`` of a CDR message whose first field is a Header, in ns; None if the bytes are too short
    or the stamp is negative (not a time)."""
    if len(data) < 12:
        return None
    sec, nsec = _STAMP[data[1] & 1].unpack_from(data, 4)
    return sec * 10**9 + nsec if sec >= 0 else None


def header_order(bag: Any, topics: Sequence[str]) -> list[tuple]:
    """``bag.entries`` (of ``topics``) sorted by header stamp where the type has a header, else by receive time.

    Each entry's time field (``entry[0]``) becomes the time it is played at; the sort is stable, so equal stamps
    keep their recorded order."""
    stamped = {t for t in topics if t in bag.topics and _has_header(bag.topics[t].msgtype)}
    keep = set(topics)
    out = []
    for entry in bag.entries:
        topic = bag.channel_topics[entry[1]]
        if topic not in keep:
            continue
        stamp = header_stamp_ns(bag.head(entry, 12)) if topic in stamped else None
        out.append((stamp, *entry[1:]) if stamp else entry)  # an unset (zero) stamp: receive time
    out.sort(key=lambda e: e[0])
    return out
