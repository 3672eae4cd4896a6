"""Collect what nodes publish: one subscription per topic, made once the topic has publishers, with a QoS that
receives all of them (reliable / transient local only if every publisher is, so latched outputs arrive too), or
the QoS a bag recorded for that topic (:func:`recorded_qos`), or one you give.

    with TopicCollector({"/my_node/pose": PoseStamped}) as got:
        got.wait_for_publishers(10.0)              # bounded; the error names each topic with no publisher
        ...                                        # play a bag, poke the node
        poses = got.wait_for("/my_node/pose", 100, timeout=30.0)   # bounded; says how many of 100 came

Received items are ``(receive_ns, msg)`` in arrival order; ``receive_ns`` is the middleware's receive stamp.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rbot_testing.context import OwnNode
from rbot_testing.graph import GraphWaitError, describe_shortfall

#: Depth of the collectors' subscriptions: deep enough that a test never loses outputs to history limits.
COLLECT_DEPTH = 100_000


class Collected(dict):
    """``{topic: [(receive_ns, msg), ...]}`` in arrival order, plus ``player_output`` (the play summary)."""

    player_output: str = ""


def recorded_qos(bag: pathlib.Path | str, topic: str) -> Any:
    """The subscription QoS that receives ``topic`` as ``bag`` recorded it offered (reliability, durability)."""
    from rbot_bag.play_options import publisher_qos
    from rbot_bag.recorder import subscription_qos
    from rbot_bag.storage import open_bag

    with open_bag(bag) as contents:
        if topic not in contents.topics:
            raise KeyError(f"{topic} is not in {bag} (it has {sorted(contents.topics)})")
        offered = publisher_qos(contents.topics[topic].qos)
    return subscription_qos([offered], min_depth=COLLECT_DEPTH)


class TopicCollector:
    """Subscribes to ``topics`` (``{topic: message class}``) from an rclpy context of its own.

    ``qos``: one profile for every topic, or ``{topic: profile}``; a topic without one is subscribed with the QoS
    that matches its publishers, as soon as it has some (call :meth:`wait_for_publishers` before the inputs start,
    or its first outputs may be missed)."""

    def __init__(self, topics: Mapping[str, type] | None = None, *, qos: Any = None,
                 name: str = "rbot_testing_collector", out: Collected | None = None) -> None:
        self.topics: dict[str, type] = {}
        self.qos: dict[str, Any] = {}
        self.out = Collected() if out is None else out
        self.subscribed: dict[str, Any] = {}
        self._own = OwnNode(name)
        self.node, self.context = self._own.node, self._own.context
        for topic, cls in (topics or {}).items():
            self.add(topic, cls, qos.get(topic) if isinstance(qos, Mapping) else qos)

    def __enter__(self) -> TopicCollector:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def add(self, topic: str, cls: type, qos: Any = None) -> None:
        """Collect ``topic`` too; with ``qos`` it is subscribed now, else once it has publishers."""
        self.topics[topic] = cls
        self.out.setdefault(topic, [])
        if qos is not None:
            self.qos[topic] = qos
        self._subscribe_new()

    def add_recorded(self, bag: pathlib.Path | str, topics: Sequence[str] | None = None) -> None:
        """Collect every topic of ``bag`` (or ``topics`` of it) now, with the QoS the bag recorded: as the player
        of that bag publishes them. In a launch test this makes the test one of the subscribers a
        :class:`~rbot_testing.launch.PlayBag` waits for (``expect=2``: the node and the test)."""
        from rbot_bag.storage import open_bag
        from rbot_bag.typesupport import message_class

        with open_bag(bag) as contents:
            types = {t: info.msgtype for t, info in contents.topics.items() if topics is None or t in topics}
        for topic in sorted(types):
            self.add(topic, message_class(types[topic]), qos=recorded_qos(bag, topic))

    def _subscribe_new(self) -> None:
        for topic, cls in self.topics.items():
            if topic in self.subscribed:
                continue
            profile = self.qos.get(topic)
            if profile is None:
                infos = self.node.get_publishers_info_by_topic(topic)
                if not infos:
                    continue
                from rbot_bag.recorder import subscription_qos

                profile = subscription_qos([i.qos_profile for i in infos], min_depth=COLLECT_DEPTH)

            def callback(msg: Any, info: dict, topic: str = topic) -> None:
                self.out[topic].append((info.get("received_timestamp") or time.time_ns(), msg))

            self.subscribed[topic] = self.node.create_subscription(cls, topic, callback, profile)

    def spin(self, timeout_sec: float) -> None:
        """Handle what arrived (up to ``timeout_sec`` of waiting) and subscribe topics that got publishers."""
        self._own.spin_once(timeout_sec)
        self._subscribe_new()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin(min(0.02, max(0.0, end - time.monotonic())))

    def unmatched(self) -> dict[str, tuple[int, int]]:
        """``{topic: (0, 1)}`` for each topic not yet subscribed and matched to a publisher."""
        return {t: (0, 1) for t in self.topics if t not in self.subscribed
                or self.subscribed[t].get_publisher_count() == 0}

    def wait_for_publishers(self, timeout: float, *, strict: bool = True) -> dict[str, tuple[int, int]]:
        """Until every topic is subscribed and matched to its publishers, then a short grace (matching is not
        simultaneous on both ends, and outputs sent before it completes never arrive). With ``strict``,
        :class:`GraphWaitError` after ``timeout`` s names the topics with no publisher; else returns them."""
        end = time.monotonic() + timeout
        self._subscribe_new()
        while self.unmatched() and time.monotonic() < end:
            self.spin(0.05)
        missing = self.unmatched()
        if missing and strict:
            raise GraphWaitError(describe_shortfall("publishers matched to the collector", missing, timeout), missing)
        self.spin_for(max(0.0, min(end - time.monotonic(), 0.3)))
        return missing

    def wait_for(self, topic: str, count: int = 1, timeout: float = 30.0) -> list[tuple[int, Any]]:
        """The first ``count`` items of ``topic``; :class:`GraphWaitError` saying how many came after ``timeout``."""
        if topic not in self.topics:
            raise KeyError(f"{topic} is not collected (collecting {sorted(self.topics)}); add() it first")
        end = time.monotonic() + timeout
        while len(self.out[topic]) < count:
            if time.monotonic() > end:
                missing = {topic: (len(self.out[topic]), count)}
                raise GraphWaitError(describe_shortfall("messages received", missing, timeout), missing)
            self.spin(0.02)
        return self.out[topic][:count]

    def messages(self, topic: str) -> list[Any]:
        """The messages of ``topic`` received so far, in arrival order."""
        return [m for _, m in self.out[topic]]

    def close(self) -> None:
        self._own.close()


def receive_times_ns(items: Sequence[tuple[int, Any]]) -> np.ndarray:
    """``(N,) int64`` receive times of a collected topic's ``[(receive_ns, msg), ...]``."""
    return np.array([t for t, _ in items], dtype=np.int64)


def header_stamps_ns(items: Sequence[tuple[int, Any]]) -> np.ndarray:
    """``(N,) int64`` ``header.stamp`` of each collected message, in ns."""
    return np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in items], dtype=np.int64)
