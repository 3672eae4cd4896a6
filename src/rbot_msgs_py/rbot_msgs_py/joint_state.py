"""sensor_msgs/JointState -> vectors in a fixed joint order.

A robot's joints often arrive split over several publishers (arm driver, gripper driver…), each message naming
its joints in its own order. :class:`JointStateMerger` keeps the last known value of every joint of interest;
:func:`joint_state_to_vector` reads one message that carries them all.

Validation (JointStateError, message says what and the sizes/values): ``position``/``velocity``/``effort``
must each be empty or as long as ``name``; names must be unique; values must be finite. Names the merger does
not know are not an error: they are reported in :attr:`JointStateUpdate.unknown_names`. A rejected message
changes nothing. Units: radians / metres (prismatic), rad/s, N·m.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np
from sensor_msgs.msg import JointState

from rbot_msgs_py.time import time_to_ns

__all__ = ["JointStateError", "JointStateUpdate", "JointStateMerger", "joint_state_to_vector"]


class JointStateError(ValueError):
    """A JointState is inconsistent (length mismatch, duplicate names, NaN/inf) or lacks required joints."""


@dataclass(frozen=True)
class JointStateUpdate:
    """What one merged JointState changed.

    updated: names of the merger's joints the message carried, in the merger's joint order.
    unknown_names: names in the message that the merger does not track, in message order.
    stamp_ns: the message's header stamp, int nanoseconds.
    complete: whether, after this message, every joint has a known position.
    indices: the places of ``updated`` in the merger's ``joint_names``.
    """

    updated: tuple[str, ...]
    unknown_names: tuple[str, ...]
    stamp_ns: int
    complete: bool
    indices: tuple[int, ...] = ()


def _duplicates(names: Sequence[str]) -> None:
    seen: set[str] = set()
    dups = sorted({x for x in names if x in seen or seen.add(x)})
    if dups:
        raise JointStateError(f"JointState names {dups} appear more than once in {list(names)}")


def _values(msg: JointState, names: Sequence[str]) -> dict[str, np.ndarray]:
    """The message's non-empty value arrays, checked against its ``names`` (lengths, finiteness)."""
    n = len(names)
    values = {}
    for field in ("position", "velocity", "effort"):
        v = np.asarray(getattr(msg, field), dtype=np.float64)
        if v.size == 0:
            continue
        if v.shape != (n,):
            raise JointStateError(f"JointState has {n} names but {v.size} {field} values (names: {list(names)})")
        if not np.isfinite(v).all():
            bad = ~np.isfinite(v)
            which = [names[i] for i in np.flatnonzero(bad)]
            raise JointStateError(f"JointState {field} is not finite for {which}: {v[bad].tolist()}")
        values[field] = v
    return values


def _checked(msg: JointState) -> tuple[list[str], dict[str, np.ndarray]]:
    """The message's names and its non-empty value arrays, after the consistency checks."""
    names = list(msg.name)
    _duplicates(names)
    return names, _values(msg, names)


class JointStateMerger:
    """Merges partial JointState messages into the last known state of ``joint_names`` (in that order).

    ``positions``, ``velocities`` and ``efforts`` are (n,) float64 copies, NaN where a joint was never heard of.
    Messages are applied in arrival order; a joint keeps the value from the last message that carried it.
    """

    def __init__(self, joint_names: Sequence[str]) -> None:
        names = list(joint_names)
        if not names:
            raise JointStateError("JointStateMerger needs at least one joint name")
        if any(not isinstance(n, str) or not n for n in names):
            raise JointStateError(f"joint names must be non-empty strings, got {names}")
        if len(set(names)) != len(names):
            raise JointStateError(f"joint names must be unique, got {names}")
        self._names = tuple(names)
        self._index = {n: i for i, n in enumerate(names)}
        self._state = {f: np.full(len(names), np.nan) for f in ("position", "velocity", "effort")}
        self._heard = np.zeros(len(names), dtype=bool)  # joints some message gave a position
        self._stamp_ns: Optional[int] = None
        # What a list of names means for this merger (source and target places, updated, unknown), per distinct
        # list: a robot's publishers send the same names every time, so each list is checked and mapped once.
        self._layouts: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, tuple[str, ...], tuple[int, ...],
                                                   tuple[str, ...]]] = {}

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    _LAYOUTS_KEPT = 64  # distinct name lists remembered (beyond, the memory is cleared and refilled)
    _LAYOUT_NAMES = 256  # longer name lists are mapped every time: remembering them would cost unbounded memory

    def update(self, msg: JointState) -> JointStateUpdate:
        """Merge one (possibly partial) JointState; raises JointStateError (state untouched) if it is invalid."""
        key = tuple(msg.name)
        layout = self._layouts.get(key)
        if layout is None:
            _duplicates(key)
            layout = self._layout(key)
        src, dst, updated, indices, unknown = layout
        values = _values(msg, key)
        stamp_ns = time_to_ns(msg.header.stamp)
        if len(dst):
            for field, v in values.items():
                self._state[field][dst] = v[src]
            if "position" in values:
                self._heard[dst] = True
        self._stamp_ns = stamp_ns
        return JointStateUpdate(updated=updated, unknown_names=unknown, stamp_ns=stamp_ns, complete=self.complete,
                                indices=indices)

    def _layout(self, names: tuple[str, ...]):
        ours = [(i, self._index[n]) for i, n in enumerate(names) if n in self._index]
        src = np.array([i for i, _ in ours], dtype=np.intp)
        dst = np.array([j for _, j in ours], dtype=np.intp)
        indices = tuple(sorted(j for _, j in ours))
        layout = (src, dst, tuple(self._names[j] for j in indices), indices,
                  tuple(n for n in names if n not in self._index))
        if len(names) <= self._LAYOUT_NAMES:
            if len(self._layouts) >= self._LAYOUTS_KEPT:
                self._layouts.clear()
            self._layouts[names] = layout
        return layout

    def preset(self, positions: Mapping[str, float]) -> tuple[str, ...]:
        """Give joints that no message has set yet a position (velocity 0): a passive or locked joint. A message
        that carries the joint wins over it from then on. Returns the joints that took the preset, merger order;
        raises JointStateError (nothing changed) for a name it does not track or a value that is not finite."""
        unknown = [n for n in positions if n not in self._index]
        if unknown:
            raise JointStateError(f"preset names {unknown} are not among the joints {list(self._names)}")
        bad = {n: v for n, v in positions.items() if not np.isfinite(v)}
        if bad:
            raise JointStateError(f"preset positions are not finite: {bad}")
        taken = sorted(self._index[n] for n in positions if not self._heard[self._index[n]])
        self._state["position"][taken] = [positions[self._names[i]] for i in taken]
        self._state["velocity"][taken] = 0.0
        return tuple(self._names[i] for i in taken)

    @property
    def heard(self) -> np.ndarray:
        """(n,) bool, the joints some merged message gave a position (a copy)."""
        return self._heard.copy()

    @property
    def positions(self) -> np.ndarray:
        """(n,) float64 last known positions in joint_names order; NaN where never received."""
        return self._state["position"].copy()

    @property
    def velocities(self) -> np.ndarray:
        """(n,) float64 last known velocities; NaN where never received."""
        return self._state["velocity"].copy()

    @property
    def efforts(self) -> np.ndarray:
        """(n,) float64 last known efforts; NaN where never received."""
        return self._state["effort"].copy()

    @property
    def complete(self) -> bool:
        """True once every joint has a known position."""
        return bool(np.isfinite(self._state["position"]).all())

    @property
    def missing(self) -> tuple[str, ...]:
        """Joints whose position has never been received."""
        return tuple(n for n, p in zip(self._names, self._state["position"]) if np.isnan(p))

    @property
    def stamp_ns(self) -> Optional[int]:
        """Stamp (int ns) of the last message merged, or None before the first."""
        return self._stamp_ns


def joint_state_to_vector(msg: JointState, joint_names: Sequence[str]) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """``(positions (n,), velocities (n,) or None)`` of one JointState, reordered to ``joint_names``.

    The message must carry a position for every name in joint_names (extra joints are ignored); velocities are
    None when the message has none. Raises JointStateError otherwise, or for the checks in the module docstring.
    """
    names, values = _checked(msg)
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in joint_names if n not in index]
    if missing:
        raise JointStateError(f"JointState lacks joints {missing} (it has {names})")
    if "position" not in values:
        raise JointStateError(f"JointState has names {names} but no positions")
    order = np.array([index[n] for n in joint_names], dtype=np.intp)
    velocities = values["velocity"][order] if "velocity" in values else None
    return values["position"][order], velocities
