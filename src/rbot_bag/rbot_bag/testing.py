"""Pytest helpers: play a bag into the live system, collect what nodes publish, run nodes as child processes.

Typical topic-level test (the node under test runs as its own process, over real DDS)::

    from rbot_bag.testing import play_and_collect, running
    from geometry_msgs.msg import PoseStamped

    @pytest.mark.live
    def test_registration_node_tracks_truth(repo_root):
        bag = repo_root / "tests/fixtures/bags/tracker"
        with running(["paired_registration_node"], ready="ready") as node:   # SIGINT, then kill, on exit
            got = play_and_collect(bag, {"/registration/pose": PoseStamped}, timeout=60)
        poses = got["/registration/pose"]            # list of (receive_ns, PoseStamped), in arrival order
        assert len(poses) > 100, got.player_output   # the player's summary, for failure messages

``play_and_collect`` starts ``rbot-bag play`` as a child process (``python -m rbot_bag.cli play``) only
after its own subscriptions exist and, by default, after each collected topic has a publisher; the player
itself waits (``--wait-for-subscribers``) until each of the bag's topics has that many subscribers, so no
message is published before the node under test is listening. Every child is stopped, even when the test
fails, and a failing child's stderr is put in the exception.

Every function here uses its own rclpy ``Context``, so it works whether or not the test called
``rclpy.init()``. The test session's ``ROS_DOMAIN_ID`` (see tests/conftest.py) is inherited by the children.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from rbot_bag.recorder import subscription_qos


class NodeProcessError(RuntimeError):
    """A child process failed (exited early, exited non-zero, or never became ready); includes its stderr."""


class NodeProcess:
    """A child process (a node, ``rbot-bag``, ...) with its stdout/stderr captured in temporary files.

    It runs in its own process group; :meth:`stop` sends SIGINT to that group, waits ``timeout`` seconds,
    then SIGKILLs it. Prefer the :func:`running` context manager, which always stops it.
    """

    def __init__(
        self,
        argv: Sequence[str],
        *,
        env: Mapping[str, str] | None = None,
        cwd: pathlib.Path | str | None = None,
        name: str | None = None,
    ) -> None:
        self.argv = [str(a) for a in argv]
        self.name = name or pathlib.Path(self.argv[0]).name
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.cwd = cwd
        self._out = tempfile.TemporaryFile(mode="w+b")
        self._err = tempfile.TemporaryFile(mode="w+b")
        self.popen: subprocess.Popen | None = None

    def start(self) -> NodeProcess:
        self.popen = subprocess.Popen(
            self.argv, stdout=self._out, stderr=self._err, env=self.env, cwd=self.cwd, start_new_session=True
        )
        return self

    @property
    def pid(self) -> int:
        if self.popen is None:
            raise NodeProcessError(f"{self.name} was not started")
        return self.popen.pid

    def poll(self) -> int | None:
        """The exit code, or None while running."""
        return None if self.popen is None else self.popen.poll()

    def _read(self, fh: Any) -> str:
        fh.flush()
        pos = fh.tell()
        fh.seek(0)
        text = fh.read().decode(errors="replace")
        fh.seek(pos)
        return text

    def stdout_text(self) -> str:
        return self._read(self._out)

    def stderr_text(self) -> str:
        return self._read(self._err)

    def output_text(self) -> str:
        return self.stdout_text() + self.stderr_text()

    def describe(self, tail: int = 4000) -> str:
        """Command, exit code and the tail of stdout/stderr, for assertion messages."""
        return (
            f"{' '.join(self.argv)} (pid {self.popen.pid if self.popen else '-'}, exit {self.poll()})\n"
            f"--- stdout (tail) ---\n{self.stdout_text()[-tail:]}\n--- stderr (tail) ---\n{self.stderr_text()[-tail:]}"
        )

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match:
        """Wait until stdout+stderr matches the regex ``pattern``; NodeProcessError if it exits or times out."""
        deadline = time.monotonic() + timeout
        regex = re.compile(pattern)
        while True:
            match = regex.search(self.output_text())
            if match:
                return match
            if self.poll() is not None:
                raise NodeProcessError(f"{self.name} exited before printing {pattern!r}:\n{self.describe()}")
            if time.monotonic() > deadline:
                raise NodeProcessError(f"{self.name} did not print {pattern!r} within {timeout} s:\n{self.describe()}")
            time.sleep(0.05)

    def wait(self, timeout: float) -> int:
        """Wait for a normal exit; NodeProcessError (after killing it) if it takes longer than ``timeout``."""
        try:
            return self.popen.wait(timeout=timeout)  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            self.kill()
            raise NodeProcessError(f"{self.name} did not exit within {timeout} s:\n{self.describe()}") from None

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid, sig)

    def kill(self) -> None:
        """SIGKILL the process group and reap it."""
        self.send_signal(signal.SIGKILL)
        if self.popen is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout=5)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait up to ``timeout`` s, then SIGKILL. Returns the exit code (negative: killed by signal)."""
        if self.popen is None:
            return None
        if self.poll() is None:
            self.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.poll()


@contextlib.contextmanager
def running(
    argv: Sequence[str],
    *,
    ready: str | None = None,
    ready_timeout: float = 30.0,
    stop_timeout: float = 10.0,
    env: Mapping[str, str] | None = None,
    cwd: pathlib.Path | str | None = None,
    check: bool = True,
) -> Iterator[NodeProcess]:
    """Run ``argv`` as a child for the ``with`` block; stop it (SIGINT, then SIGKILL) afterwards.

    ``ready``: a regex to wait for in its output before the block starts (e.g. a node's startup log line).
    If the block raises, the child's output is added to the exception as a note. With ``check``, a child
    that died during the block (before we stopped it) raises :class:`NodeProcessError` with its stderr.
    """
    proc = NodeProcess(argv, env=env, cwd=cwd).start()
    try:
        if ready is not None:
            proc.wait_for_output(ready, ready_timeout)
        yield proc
        died = proc.poll()
    except BaseException as exc:
        proc.stop(stop_timeout)
        if not isinstance(exc, NodeProcessError):
            exc.add_note(f"child process output:\n{proc.describe()}")
        raise
    proc.stop(stop_timeout)
    if check and died is not None and died != 0:
        raise NodeProcessError(f"{proc.name} exited with {died} during the test:\n{proc.describe()}")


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


class Collected(dict):
    """``{topic: [(receive_ns, msg), ...]}`` in arrival order, plus ``player_output`` (the play summary)."""

    player_output: str = ""


def play_and_collect(
    bag: pathlib.Path | str,
    collect: Mapping[str, type],
    *,
    rate: float = 1.0,
    wait_for_subscribers: int = 1,
    timeout: float = 60.0,
    remap: Mapping[str, str] | None = None,
    topics: Sequence[str] | None = None,
    start_offset: float = 0.0,
    settle: float = 1.0,
    wait_for_publishers: float = 10.0,
    clock_hz: float | None = None,
    as_fast_as_possible: bool = False,
    qos: Any = None,
    env: Mapping[str, str] | None = None,
) -> Collected:
    """Play ``bag`` into the live system and collect what is published on the ``collect`` topics.

    Args:
        bag: a bag directory (e.g. ``tests/fixtures/bags/tracker``).
        collect: ``{topic: message class}`` to subscribe to, e.g. ``{"/fk/pose": PoseStamped}``.
        rate: playback rate (1.0 = recorded timing).
        wait_for_subscribers: the player waits until every topic it plays has this many subscribers
            (your node's subscriptions) before the first message; 0 disables the wait.
        timeout: seconds for the whole call (publisher wait + playback + settle); TimeoutError after it.
        remap: ``{bag topic: published topic}``, like ``--remap old:=new``.
        topics: play only these bag topics (default: all of them).
        start_offset: skip the first seconds of the bag.
        settle: keep collecting this long after the player exits (late outputs of the node).
        wait_for_publishers: before starting the player, wait up to this long until every collected topic
            has a publisher (so the node under test is up); then start anyway.
        clock_hz: also publish ``/clock`` at this rate (for ``use_sim_time`` nodes).
        as_fast_as_possible: ignore recorded timing (outputs may then be dropped by queue-depth limits).
        qos: the subscriptions' QoS. Default: each topic is subscribed as soon as it has publishers, reliable
            if all of them are reliable, transient local if all of them are (latched), depth 100000.
            A topic whose publisher only appears after playback starts is subscribed then (its first
            messages may be missed), so give nodes time to start (``wait_for_publishers``).

    Returns:
        :class:`Collected`: ``{topic: [(receive_ns, msg), ...]}`` for every ``collect`` topic (empty lists
        for silent topics), with ``.player_output`` holding the player's closing summary.

    Raises:
        NodeProcessError: the player failed (its stderr is in the message).
        TimeoutError: the player did not finish within ``timeout`` (it is killed; its output is in the message).
    """
    deadline = time.monotonic() + timeout
    out = Collected({topic: [] for topic in collect})
    collector = _Collector(collect, qos, out)
    try:
        collector.wait_for_publishers(min(deadline, time.monotonic() + wait_for_publishers))
        argv = play_args(bag, rate=rate, wait_for_subscribers=wait_for_subscribers,
                         wait_timeout=max(1.0, deadline - time.monotonic()), remap=remap, topics=topics,
                         start_offset=start_offset, clock_hz=clock_hz, as_fast_as_possible=as_fast_as_possible)
        player = NodeProcess(argv, env=env, name="rbot-bag play").start()
        try:
            while player.poll() is None:
                if time.monotonic() > deadline:
                    player.stop(5.0)
                    raise TimeoutError(f"playing {bag} took longer than {timeout} s:\n{player.describe()}")
                collector.spin(0.02)
            if player.poll() != 0:
                raise NodeProcessError(f"rbot-bag play failed:\n{player.describe()}")
            collector.spin_for(settle)
            out.player_output = player.stdout_text()
        finally:
            player.stop(5.0)
    finally:
        collector.close()
    return out


class _Collector:
    """play_and_collect's subscriber: its own rclpy context, one subscription per collected topic, made once the
    topic has publishers, with a QoS that matches all of them (reliable / transient local only if every
    publisher is, so latched outputs are received too)."""

    def __init__(self, collect: Mapping[str, type], qos: Any, out: Collected) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy, self.collect, self.qos, self.out = rclpy, collect, qos, out
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("rbot_bag_collector", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.subscribed: dict[str, Any] = {}

    def subscribe_new(self) -> None:
        for topic, cls in self.collect.items():
            if topic in self.subscribed:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos and self.qos is None:
                continue

            def callback(msg: Any, info: dict, topic: str = topic) -> None:
                self.out[topic].append((info.get("received_timestamp") or time.time_ns(), msg))

            profile = self.qos if self.qos is not None else subscription_qos([i.qos_profile for i in infos],
                                                                             min_depth=100_000)
            self.subscribed[topic] = self.node.create_subscription(cls, topic, callback, profile)

    def spin(self, timeout_sec: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_sec)
        self.subscribe_new()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def wait_for_publishers(self, end: float) -> None:
        """Until ``end``: every collected topic subscribed and matched to its publishers, then a short grace.

        A publisher in the graph is not yet a matched one: DDS matching of a new subscription takes a while, and
        outputs published before it completes never arrive; matching is not simultaneous on both ends."""
        self.subscribe_new()
        while time.monotonic() < end and len(self.subscribed) < len(self.collect):
            self.spin(0.05)
        while time.monotonic() < end and not all(s.get_publisher_count() > 0 for s in self.subscribed.values()):
            self.executor.spin_once(timeout_sec=0.05)
        self.spin_for(max(0.0, min(end - time.monotonic(), 0.3)))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def receive_times_ns(items: Sequence[tuple[int, Any]]) -> np.ndarray:
    """``(N,) int64`` receive times of a collected topic's ``[(receive_ns, msg), ...]``."""
    return np.array([t for t, _ in items], dtype=np.int64)


def header_stamps_ns(items: Sequence[tuple[int, Any]]) -> np.ndarray:
    """``(N,) int64`` ``header.stamp`` of each collected message, in ns."""
    return np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in items], dtype=np.int64)


def call_trigger(service: str, timeout: float = 60.0) -> Any:
    """Call a std_srvs/Trigger service from an rclpy context of its own; returns the response (None if no
    answer came within ``timeout``). Raises TimeoutError when the service is not offered within 20 s."""
    import rclpy
    from std_srvs.srv import Trigger

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("rbot_trigger_client", context=context)
        client = node.create_client(Trigger, service)
        if not client.wait_for_service(timeout_sec=20.0):
            raise TimeoutError(f"{service} is not offered")
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        future = client.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        return future.result()
    finally:
        rclpy.try_shutdown(context=context)
