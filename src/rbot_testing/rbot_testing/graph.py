"""Bounded waits on the ROS graph: every one ends by a deadline, and its error names each topic that was short of
what it expected, with how many it had (launch_testing users' flaky discovery waits: ros2/launch#534, #725)."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from rbot_testing.context import own_node


class GraphWaitError(TimeoutError):
    """A bounded wait ran out; ``missing`` is ``{topic: (had, wanted)}``."""

    def __init__(self, message: str, missing: Mapping[str, tuple[int, int]]) -> None:
        super().__init__(message)
        self.missing = dict(missing)


def shortfall(counts: Mapping[str, int], count_of: Callable[[str], int]) -> dict[str, tuple[int, int]]:
    """``{topic: (had, wanted)}`` for every topic whose ``count_of(topic)`` is below its wanted count."""
    had = {topic: count_of(topic) for topic in counts}
    return {topic: (had[topic], want) for topic, want in counts.items() if had[topic] < want}


def describe_shortfall(what: str, missing: Mapping[str, tuple[int, int]], waited: float) -> str:
    parts = ", ".join(f"{topic} has {had} of {want}" for topic, (had, want) in sorted(missing.items()))
    return f"after {waited:.1f} s, too few {what}: {parts}"


def wait_until_counts(
    counts: Mapping[str, int], count_of: Callable[[str], int], timeout: float, what: str,
    spin: Callable[[float], Any] = time.sleep,
) -> None:
    """Until every ``count_of(topic) >= counts[topic]``; :class:`GraphWaitError` after ``timeout`` s."""
    if timeout <= 0:
        raise ValueError(f"timeout must be > 0 s, got {timeout}")
    start = time.monotonic()
    while True:
        missing = shortfall(counts, count_of)
        if not missing:
            return
        waited = time.monotonic() - start
        if waited > timeout:
            raise GraphWaitError(describe_shortfall(what, missing, waited), missing)
        spin(0.02)


def wait_for_subscribers(counts: Mapping[str, int], timeout: float = 30.0) -> None:
    """Until each topic of ``{topic: n}`` has at least ``n`` subscriptions in the graph (any node, this domain)."""
    with own_node("rbot_testing_graph") as n:
        wait_until_counts(counts, n.node.count_subscribers, timeout, "subscribers", n.spin_once)


def wait_for_publishers(counts: Mapping[str, int], timeout: float = 30.0) -> None:
    """Until each topic of ``{topic: n}`` has at least ``n`` publishers in the graph (any node, this domain)."""
    with own_node("rbot_testing_graph") as n:
        wait_until_counts(counts, n.node.count_publishers, timeout, "publishers", n.spin_once)
