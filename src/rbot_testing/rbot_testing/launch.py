"""``PlayBag``: a launch action that plays a bag into a launch description, losslessly, once every topic it plays
has the subscribers it expects, and reports when it is done. Needs the ``launch`` package (ROS 2's launch).

    from launch import LaunchDescription
    from launch.actions import EmitEvent
    from launch.events import Shutdown
    from rbot_testing.launch import PlayBag

    play = PlayBag("tests/fixtures/bags/tracker", expect={"/tracker/fiducials": 1}, wait_timeout=30.0,
                   on_done=[EmitEvent(event=Shutdown(reason="bag played"))])
    LaunchDescription([my_node, play])

It is an ``ExecuteProcess`` of ``python -m rbot_testing.play`` (:mod:`rbot_testing.play`): the wait is bounded
(``wait_timeout``), and when it runs out the process exits 2 with a line naming each topic that had too few
subscribers; ``on_done`` (actions, or a callable ``(event, context)``) runs when it exits, whatever its code, the
way ``OnProcessExit`` does (the event carries ``returncode``). In launch_testing, check it in a post-shutdown test
with ``launch_testing.asserts.assertExitCodes(proc_info, process=play)``, or wait for it with
``proc_info.assertWaitForShutdown(process=play, timeout=...)``.
"""

from __future__ import annotations

import pathlib
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from launch.actions import ExecuteProcess
from launch.event_handlers import OnProcessExit


def play_command(
    bag: pathlib.Path | str | Any,
    *,
    expect: int | Mapping[str, int] = 1,
    wait_timeout: float = 30.0,
    timeout: float = 600.0,
    rate: float = 1.0,
    remap: Mapping[str, str] | None = None,
    topics: Sequence[str] | None = None,
    clock_hz: float | None = None,
) -> list[str]:
    """The ``python -m rbot_testing.play`` argv for these options (see :class:`PlayBag`)."""
    bag_arg = str(bag) if isinstance(bag, str | pathlib.Path) else bag  # a substitution is resolved by launch
    cmd = [sys.executable, "-m", "rbot_testing.play", bag_arg, "--wait-timeout", str(wait_timeout),
           "--timeout", str(timeout), "--rate", str(rate)]
    if isinstance(expect, Mapping):
        if expect:
            cmd += ["--expect", *[f"{t}={int(n)}" for t, n in expect.items()]]
    else:
        cmd += ["--subscribers", str(int(expect))]
    if remap:
        cmd += ["--remap", *[f"{old}:={new}" for old, new in remap.items()]]
    if topics:
        cmd += ["--topics", *topics]
    if clock_hz:
        cmd += ["--clock", str(clock_hz)]
    return cmd


class PlayBag(ExecuteProcess):
    """Play ``bag`` (a path, or a substitution such as ``LaunchConfiguration("bag")``) once its topics have their
    subscribers: ``expect`` is a count for every played topic, or ``{published topic: n}`` (topics it does not name
    wait for 1). ``timeout`` bounds the whole run. ``on_done``: actions or a callable, run when the player exits.
    Other keywords go to ``ExecuteProcess``."""

    def __init__(
        self,
        bag: pathlib.Path | str | Any,
        *,
        expect: int | Mapping[str, int] = 1,
        wait_timeout: float = 30.0,
        timeout: float = 600.0,
        rate: float = 1.0,
        remap: Mapping[str, str] | None = None,
        topics: Sequence[str] | None = None,
        clock_hz: float | None = None,
        on_done: Any = None,
        name: str = "play_bag",
        output: str = "screen",
        **kwargs: Any,
    ) -> None:
        cmd = play_command(bag, expect=expect, wait_timeout=wait_timeout, timeout=timeout, rate=rate, remap=remap,
                           topics=topics, clock_hz=clock_hz)
        super().__init__(cmd=cmd, name=name, output=output, sigterm_timeout="10", **kwargs)
        self.bag = bag
        self._on_done = on_done

    def execute(self, context: Any) -> Any:
        if self._on_done is not None:
            context.register_event_handler(OnProcessExit(target_action=self, on_exit=self._on_done))
        return super().execute(context)
