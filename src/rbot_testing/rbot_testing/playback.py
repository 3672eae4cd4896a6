"""Play a bag into the live system, losslessly, only once every topic it plays has the subscribers the test
expects, and collect what the nodes under test publish.

    player = BagPlayer()
    summary = player.play("tests/fixtures/bags/tracker", expect={"/tracker/fiducials": 1}, timeout=60)

:class:`BagPlayer` runs ``rbot-bag play`` as a child process (``python -m rbot_bag.cli play``). The player waits
until each of its publishers is *matched* to the expected number of subscriptions (a topic expected more often
than the others is first waited for in the graph), and publishes reliable topics waiting for every
acknowledgement, so no message is sent before the node under test listens and none is lost to queue limits
(rosbag2#119's "the first messages are missing"). A wait that runs out raises
:class:`~rbot_testing.graph.GraphWaitError` naming each published topic that was short, with how many it had.

:func:`play_and_collect` does both at once: subscribe to the outputs, play, and return what came.
"""

from __future__ import annotations

import pathlib
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rbot_testing.collect import Collected, TopicCollector
from rbot_testing.context import OwnNode
from rbot_testing.graph import GraphWaitError, describe_shortfall, shortfall, wait_until_counts
from rbot_testing.processes import NodeProcess, NodeProcessError


def bag_cli(*args: Any) -> list[str]:
    """argv that runs ``rbot-bag ARGS`` with this interpreter (no reliance on PATH)."""
    return [sys.executable, "-m", "rbot_bag.cli", *[str(a) for a in args]]


def play_args(
    bag: pathlib.Path | str,
    *,
    rate: float = 1.0,
    wait_for_subscribers: int = 1,
    wait_timeout: float = 30.0,
    remap: Mapping[str, str] | None = None,
    topics: Sequence[str] | None = None,
    start_offset: float = 0.0,
    clock_hz: float | None = None,
    as_fast_as_possible: bool = False,
    loop: bool = False,
) -> list[str]:
    """The ``rbot-bag play`` argv for these options (see :func:`play_and_collect`)."""
    argv = bag_cli(
        "play",
        bag,
        "--rate",
        rate,
        "--wait-for-subscribers",
        wait_for_subscribers,
        "--wait-timeout",
        wait_timeout,
        "--start-offset",
        start_offset,
    )
    if remap:
        argv += ["--remap", *[f"{old}:={new}" for old, new in remap.items()]]
    if topics:
        argv += ["--topics", *topics]
    if clock_hz:
        argv += ["--clock", str(clock_hz)]
    if as_fast_as_possible:
        argv.append("--as-fast-as-possible")
    if loop:
        argv.append("--loop")
    return argv




def played_topics(
    bag: pathlib.Path | str, *, remap: Mapping[str, str] | None = None, topics: Sequence[str] | None = None
) -> dict[str, str]:
    """``{bag topic: the name it is published on}`` for the topics a play of ``bag`` would publish."""
    from rbot_bag.storage import open_bag

    with open_bag(bag) as contents:
        names = sorted(contents.topics)
    if topics:
        unknown = sorted(set(topics) - set(names))
        if unknown:
            raise ValueError(f"{bag} has no topic {unknown} (it has {names})")
        names = [t for t in names if t in topics]
    return {t: (remap or {}).get(t, t) for t in names}


def expected_subscribers(
    played: Mapping[str, str], expect: int | Mapping[str, int] = 1
) -> dict[str, int]:
    """``{published topic: subscribers to wait for}``: ``expect`` for every topic, or per published name (a played
    topic it does not name waits for 1). A name that is not played is an error: it would never be waited for."""
    published = set(played.values())
    if isinstance(expect, Mapping):
        stray = sorted(set(expect) - published)
        if stray:
            raise ValueError(f"expect names {stray}, which this play does not publish "
                             f"(it publishes {sorted(published)})")
        return {t: int(expect.get(t, 1)) for t in sorted(published)}
    return {t: int(expect) for t in sorted(published)}


class BagPlayer:
    """Plays bags with ``rbot-bag play``, one child at a time, every wait bounded; :meth:`close` stops a child
    still running. ``env`` is added to the child's environment (the session's ``ROS_DOMAIN_ID`` is inherited)."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        self.env = dict(env or {})
        self.process: NodeProcess | None = None
        self.last_wait_timeout = 0.0
        self._graph: OwnNode | None = None

    def _graph_node(self) -> OwnNode:
        if self._graph is None:
            self._graph = OwnNode("rbot_testing_player_graph")
        return self._graph

    def _wait_for_graph(self, counts: Mapping[str, int], timeout: float, spin: Callable[[float], Any] | None) -> None:
        if not counts:
            return
        graph = self._graph_node()

        def spin_both(seconds: float) -> None:
            graph.spin_once(seconds if spin is None else 0.0)
            if spin is not None:
                spin(seconds)

        wait_until_counts(counts, graph.node.count_subscribers, timeout, "subscribers", spin_both)

    def _failed(self, player: NodeProcess, counts: Mapping[str, int]) -> Exception:
        """The error for a player that exited non-zero: GraphWaitError naming the published topics still short of
        subscribers (the player's own wait ran out), else NodeProcessError; both carry the player's output."""
        ran_out = "fewer than" in player.stderr_text()  # rbot_bag.player's wait_for_subscribers TimeoutError
        missing = shortfall(counts, self._graph_node().node.count_subscribers) if ran_out else {}
        if missing:
            return GraphWaitError(f"{describe_shortfall('subscribers', missing, self.last_wait_timeout)}; "
                                  f"the bag was not played:\n{player.describe()}", missing)
        return NodeProcessError(f"rbot-bag play failed:\n{player.describe()}")

    def play(
        self,
        bag: pathlib.Path | str,
        *,
        expect: int | Mapping[str, int] = 1,
        timeout: float = 120.0,
        wait_timeout: float = 30.0,
        spin: Callable[[float], Any] | None = None,
        **options: Any,
    ) -> str:
        """Play ``bag`` once expect's subscribers are there; return the player's summary.

        ``expect``: subscribers to wait for on every played topic, or ``{published topic: n}`` (others: 1); 0 plays
        at once. ``timeout``: the whole call (waits and playback). ``spin``: called while waiting (e.g. a
        collector's ``spin``). ``options``: :func:`play_args`' keywords (``rate``, ``remap``, ``topics``,
        ``start_offset``, ``clock_hz``, ``as_fast_as_possible``). Raises GraphWaitError (a wait ran out, naming the
        topics), TimeoutError (playback outlasted ``timeout``), NodeProcessError (the player failed; its stderr)."""
        deadline = time.monotonic() + timeout
        counts = expected_subscribers(played_topics(bag, remap=options.get("remap"), topics=options.get("topics")),
                                      expect)
        # The player waits until each of its publishers is matched `matched` times (matched, not merely in the
        # graph: lossless from the first message). Counts above that are waited for in the graph first; not all of
        # them, since a collector that subscribes once the player's publishers appear would never come.
        matched = min(counts.values(), default=0)
        if matched:
            self._graph_node()  # discovering from now on, to name the topics that are short if the player's wait fails
        self.last_wait_timeout = wait_timeout = min(wait_timeout, timeout)
        self._wait_for_graph({t: n for t, n in counts.items() if n > matched}, wait_timeout, spin)
        argv = play_args(bag, wait_for_subscribers=matched, wait_timeout=wait_timeout, **options)
        self.process = player = NodeProcess(argv, env=self.env, name="rbot-bag play").start()
        try:
            while player.poll() is None:
                if time.monotonic() > deadline:
                    player.stop(5.0)
                    raise TimeoutError(f"playing {bag} took longer than {timeout} s:\n{player.describe()}")
                if spin is None:
                    time.sleep(0.02)
                else:
                    spin(0.02)
            if player.poll() != 0:
                raise self._failed(player, counts)
            return player.stdout_text()
        finally:
            player.stop(5.0)

    def close(self) -> None:
        if self.process is not None:
            self.process.stop(5.0)
        if self._graph is not None:
            self._graph.close()
            self._graph = None


def play_and_collect(
    bag: pathlib.Path | str,
    collect: Mapping[str, type],
    *,
    wait_for_subscribers: int | Mapping[str, int] = 1,
    timeout: float = 60.0,
    settle: float = 1.0,
    wait_for_publishers: float = 10.0,
    qos: Any = None,
    env: Mapping[str, str] | None = None,
    **options: Any,
) -> Collected:
    """Play ``bag`` into the live system and collect what is published on the ``collect`` topics.

    Args:
        bag: a bag directory (e.g. ``tests/fixtures/bags/tracker``).
        collect: ``{topic: message class}`` to subscribe to, e.g. ``{"/fk/pose": PoseStamped}``.
        wait_for_subscribers: the subscribers each played topic must have before the first message (your node's
            subscriptions), or ``{published topic: n}``; 0 disables the wait (see :meth:`BagPlayer.play`).
        timeout: seconds for the whole call (publisher wait + playback + settle); TimeoutError after it.
        settle: keep collecting this long after the player exits (late outputs of the node).
        wait_for_publishers: before starting the player, wait up to this long until every collected topic
            has a publisher (so the node under test is up); then start anyway.
        qos: the subscriptions' QoS (one profile, or per topic). Default: matched to each topic's publishers
            (see :class:`~rbot_testing.collect.TopicCollector`).
        options: :func:`play_args`' keywords: ``rate``, ``remap`` (``{bag topic: published topic}``), ``topics``,
            ``start_offset``, ``clock_hz`` (also publish ``/clock``), ``as_fast_as_possible``.

    Returns:
        :class:`~rbot_testing.collect.Collected`: ``{topic: [(receive_ns, msg), ...]}`` for every ``collect``
        topic (empty lists for silent topics), with ``.player_output`` holding the player's closing summary.
    """
    deadline = time.monotonic() + timeout
    out = Collected({topic: [] for topic in collect})
    player = BagPlayer(env)
    with TopicCollector(collect, qos=qos, name="rbot_bag_collector", out=out) as collector:
        try:
            collector.wait_for_publishers(min(wait_for_publishers, timeout), strict=False)
            left = max(1.0, deadline - time.monotonic())
            out.player_output = player.play(bag, expect=wait_for_subscribers, spin=collector.spin, timeout=left,
                                            wait_timeout=left, **options)
            collector.spin_for(settle)
        finally:
            player.close()
    return out
