"""fk_node's joint sources (issue 23, robot_state_publisher's #195, #57, #216): the JointState topics it merges
(``source_list``, joint_state_publisher's name, each topic with its own ``source_qos``), the joints held at a
constant position because no topic publishes them (``constant_positions``: a passive wheel, a locked axis), and
the joints whose transforms it must not publish because another node owns them (``exclude_joints``).

The parameter checks return a reason or None (:class:`rbot_msgs_py.node_utils.Parameters`' ``check``); the
parsers raise ValueError naming the entry that was wrong.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence

from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rbot_msgs_py.node_utils import sensor_qos

__all__ = ["SOURCE_QOS", "ConstantJoints", "UnknownNames", "check_constants", "check_names", "check_qos",
           "check_topics", "names", "parse_constants", "source_profiles"]

#: What a source's subscription asks for. sensor_data (best effort, volatile) matches every publisher and never
#: stalls it; reliable does not lose a gripper's rare message; transient_local also gets the last message a
#: latched publisher sent before fk_node started (a locked joint published once).
SOURCE_QOS = ("sensor_data", "reliable", "transient_local")


def _profile(kind: str, depth: int) -> QoSProfile:
    if kind == "sensor_data":
        return sensor_qos(depth)
    durability = DurabilityPolicy.TRANSIENT_LOCAL if kind == "transient_local" else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


def names(value: Sequence[str] | None) -> list[str]:
    """A string-array parameter's non-empty entries (an unset one, None, is empty)."""
    return [v for v in (value or ()) if v]


def check_topics(value: Sequence[str]) -> str | None:
    topics = list(value)
    if not names(topics) or len(names(topics)) != len(topics):
        return f"must list one or more non-empty topic names; got {topics}"
    if len(set(topics)) != len(topics):
        return f"lists a topic twice: {topics}"
    return None


def check_qos(value: Sequence[str]) -> str | None:
    bad = [v for v in value if v not in SOURCE_QOS]
    if not value or bad:
        return f"entries must be one of {', '.join(SOURCE_QOS)}; got {list(value)}"
    return None


def source_profiles(topics: Sequence[str], kinds: Sequence[str], depth: int) -> list[QoSProfile]:
    """One QoS per topic: ``kinds`` has one entry for all topics or one per topic (ValueError otherwise)."""
    if len(kinds) not in (1, len(topics)):
        raise ValueError(f"source_qos has {len(kinds)} entries for {len(topics)} topics in source_list: give one "
                         f"for all or one per topic")
    per_topic = list(kinds) * len(topics) if len(kinds) == 1 else list(kinds)
    return [_profile(k, depth) for k in per_topic]


def parse_constants(value: Sequence[str] | None) -> dict[str, float]:
    """``["joint=position", ...]`` (radians or metres) -> {joint: position}; ValueError naming a bad entry."""
    out: dict[str, float] = {}
    for entry in names(value):
        name, sep, number = entry.partition("=")
        name = name.strip()
        try:
            position = float(number)
        except ValueError:
            position = math.nan
        if not sep or not name or not math.isfinite(position):
            raise ValueError(f"entry {entry!r} is not 'joint=position' with a finite position")
        if name in out:
            raise ValueError(f"joint {name!r} is given twice")
        out[name] = position
    return out


def check_constants(value: Sequence[str]) -> str | None:
    try:
        parse_constants(value)
    except ValueError as exc:
        return str(exc)
    return None


def check_names(value: Sequence[str]) -> str | None:
    given = names(value)
    if len(set(given)) != len(given):
        return f"lists a joint twice: {given}"
    return None


class UnknownNames:
    """Names in the sources' JointStates that are not the robot's joints (another robot's, a typo): each is
    warned about once (while fewer than KEPT are remembered; beyond, warnings are still throttled), in at most
    one line per PERIOD_S listing at most SHOWN of them."""

    KEPT, PERIOD_S, SHOWN = 1024, 1.0, 8

    def __init__(self, logger: RcutilsLogger) -> None:
        self._log = logger
        self._seen: set[str] = set()
        self._pending: list[str] = []  # new names not yet in a warning line (at most SHOWN)
        self._count, self._logged = 0, -self.PERIOD_S

    def clear(self) -> None:
        """A new robot: its unknown names are warned about afresh."""
        self._seen = set()

    def note(self, unknown: Sequence[str], joints: Sequence[str]) -> None:
        new = [n for n in unknown if n not in self._seen]
        if not new:
            return
        self._seen.update(new[:max(self.KEPT - len(self._seen), 0)])
        self._pending.extend(new[:max(self.SHOWN - len(self._pending), 0)])
        self._count += len(new)
        self.flush(joints)

    def flush(self, joints: Sequence[str] | None) -> None:
        """The warning line held back by the period, if it is due (``joints``: the robot's, None without one)."""
        now = time.monotonic()
        if not self._count or now - self._logged < self.PERIOD_S or joints is None:
            return
        more = self._count - len(self._pending)
        listed = ", ".join(repr(n) for n in self._pending) + (f" and {more} more" if more > 0 else "")
        self._log.warning(f"joint_states names {listed} are not joints of robot {list(joints[:6])}...; ignoring "
                          f"them (each warned once, at most one line per {self.PERIOD_S:.0f} s)")
        self._pending, self._count, self._logged = [], 0, now


class ConstantJoints:
    """``constant_positions`` for the robot being served: handed to its merger as presets, and the joints no topic
    has set yet (``riding``, places in the merger's order) sent on /tf with every JointState's transforms, or alone
    every ALONE_PERIOD_S while no JointState comes. Guarded by the node's lock."""

    ALONE_PERIOD_S = 1.0

    def __init__(self, logger: RcutilsLogger, value: Sequence[str] | None) -> None:
        self._log = logger
        self.positions = parse_constants(value)
        self.riding: tuple[int, ...] = ()
        self._last = time.monotonic()  # when the last JointState came

    def set(self, value: Sequence[str] | None) -> None:
        self.positions = parse_constants(value)

    def preset(self, index: dict[str, int], merger) -> None:
        """Hand the positions of the robot's joints (``index``: name -> place) to ``merger`` (None: no joints)."""
        if merger is None:
            self.riding = ()
            return
        ours = {n: v for n, v in self.positions.items() if n in index}
        if len(ours) < len(self.positions):
            self._log.warning(f"constant_positions: {sorted(set(self.positions) - set(ours))} are not moving "
                              f"joints of this robot; ignored")
        self.riding = tuple(sorted(index[n] for n in merger.preset(ours)))

    def heard(self, indices: Sequence[int]) -> None:
        """A JointState set these joints: a constant joint among them is the topic's from now on."""
        self._last = time.monotonic()
        if self.riding and set(self.riding).intersection(indices):
            self.riding = tuple(i for i in self.riding if i not in indices)

    def with_riding(self, indices: tuple[int, ...]) -> tuple[int, ...]:
        return tuple(sorted(set(indices).union(self.riding))) if self.riding else indices

    def alone_due(self) -> bool:
        return bool(self.riding) and time.monotonic() - self._last > self.ALONE_PERIOD_S
