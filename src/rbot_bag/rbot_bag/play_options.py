"""Options of ``rbot-bag play``: its summary, the QoS it offers (and ros2 bag's QoS override files), remaps.

QoS and lossless replay: each topic is offered the recorded profile (reliable if every recorded publisher was,
transient local if every one was, so a latched topic stays latched). A reliable volatile topic is published
with KEEP_ALL history: the middleware keeps every sample until each reliable reader has acknowledged it, so
even ``--as-fast-as-possible`` delivers every message to a reliable subscriber (flow control; a KEEP_LAST
writer overwrites samples it has not yet delivered). ``lossy`` keeps KEEP_LAST 100 (faster, may drop).
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from rbot_bag.drops import drop_table


class PlayOptionError(ValueError):
    """A play option with a value that cannot work (named in the message)."""


@dataclasses.dataclass(frozen=True)
class PlaySummary:
    """What one playback published. Timing errors are in ms (``nan`` when playing as fast as possible)."""

    counts: dict[str, int]
    skipped: dict[str, str]
    timing_error_p50_ms: float
    timing_error_p99_ms: float
    timing_error_max_ms: float
    wall_s: float
    loops: int
    recovery_note: str
    runqueue_wait_ms: float = float("nan")
    gc_ms: float = 0.0
    realtime_priority: int = 0
    timing_errors_ns: np.ndarray = dataclasses.field(
        repr=False, compare=False, default_factory=lambda: np.zeros(0, np.int64)
    )
    unacked: tuple[str, ...] = ()  # reliable topics not acknowledged by every matched subscriber at the end
    late: dict[str, int] = dataclasses.field(default_factory=dict)  # published > late_ms after their due time
    republished: dict[str, int] = dataclasses.field(default_factory=dict)  # latched values sent again (seek, offset)
    late_ms: float = 50.0

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def drops(self) -> dict[str, dict[str, Any]]:
        """Per topic: ``sent``, ``lost`` (0, or None where a reliable reader did not acknowledge everything by the
        end, so the player cannot tell how many it missed), ``late`` (published > ``late_ms`` after due) and
        ``republished`` (latched values sent again at an offset, seek or loop)."""
        return {
            topic: {
                "sent": n,
                "lost": None if topic in self.unacked else 0,
                "late": self.late.get(topic, 0),
                "republished": self.republished.get(topic, 0),
            }
            for topic, n in sorted(self.counts.items())
        }

    def to_json(self) -> dict[str, Any]:
        """The summary for scripts (``rbot-bag play --json``)."""
        return {
            "published": self.total,
            "wall_s": self.wall_s,
            "loops": self.loops,
            "late_ms": self.late_ms,
            "topics": self.drops(),
            "skipped": dict(self.skipped),
            "timing_error_ms": {"p50": self.timing_error_p50_ms, "p99": self.timing_error_p99_ms,
                                "max": self.timing_error_max_ms},
            "recovery_note": self.recovery_note,
        }

    def report(self) -> str:
        rate = self.total / self.wall_s if self.wall_s > 0 else float("nan")
        lines = [f"published {self.total} messages in {self.wall_s:.3f} s ({rate:.0f} msg/s, {self.loops} pass(es))"]
        lines += drop_table(self.drops(), "sent", f"late (> {self.late_ms:g} ms)")
        lines += [f"  skipped {t} ({m}: not importable)" for t, m in sorted(self.skipped.items())]
        lines.append(
            f"timing error vs schedule: p50 {self.timing_error_p50_ms:.3f} ms, "
            f"p99 {self.timing_error_p99_ms:.3f} ms, max {self.timing_error_max_ms:.3f} ms"
        )
        lines.append(
            f"publishing thread: waited {self.runqueue_wait_ms:.1f} ms for a CPU (runnable, not running), "
            f"{self.gc_ms:.1f} ms in the garbage collector; "
            + (f"SCHED_FIFO priority {self.realtime_priority}" if self.realtime_priority else "normal scheduling")
        )
        if self.unacked:
            lines.append(f"note: not acknowledged by every subscriber: {', '.join(self.unacked)} (a subscriber that "
                         "went away, or one matched on the player's side only: it may have missed messages)")
        if self.recovery_note:
            lines.append("note: " + self.recovery_note.replace("\n", "\n      "))
        return "\n".join(lines)


# The policy fields of a QoS override; their values are rclpy's short keys (keep_last, best_effort,
# transient_local, system_default, best_available, ...), parsed with rclpy's own get_from_short_key, as ros2 bag does.
_POLICIES = {"history": HistoryPolicy, "reliability": ReliabilityPolicy, "durability": DurabilityPolicy,
             "liveliness": LivelinessPolicy}


def publisher_qos(
    offered: Sequence[Mapping[str, Any]], override: Mapping[str, Any] | None = None, lossy: bool = False
) -> QoSProfile:
    """The profile to offer for recorded profiles ``offered`` (rosbag2 v9 dicts), with an optional override.

    Reliable volatile topics get KEEP_ALL (lossless, see the module doc) unless ``lossy``."""
    reliable = bool(offered) and all(str(p.get("reliability")).lower() == "reliable" for p in offered)
    latched = bool(offered) and all(str(p.get("durability")).lower() == "transient_local" for p in offered)
    depth = max([int(p.get("depth", 1) or 1) for p in offered] + [1])
    if not latched:
        depth = max(depth, 100)
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
    if reliable and not latched and not lossy:
        profile.history = HistoryPolicy.KEEP_ALL
    return apply_qos_override(profile, override)


def apply_qos_override(profile: QoSProfile, override: Mapping[str, Any] | None) -> QoSProfile:
    """``profile`` with the fields of a ros2 bag QoS override entry (history, depth, reliability, durability,
    liveliness; deadline, lifespan, liveliness_lease_duration as ``{sec, nsec}``) replaced."""
    for key, value in (override or {}).items():
        if key == "depth":
            profile.depth = int(value)
        elif key in _POLICIES:
            policy = _POLICIES[key]
            try:
                setattr(profile, key, policy.get_from_short_key(str(value)))
            except KeyError:
                raise PlayOptionError(f"QoS override {key}: {value!r} is not one of {policy.short_keys()}") from None
        elif key == "avoid_ros_namespace_conventions":
            profile.avoid_ros_namespace_conventions = bool(value)
        elif key in ("deadline", "lifespan", "liveliness_lease_duration"):
            if not isinstance(value, Mapping):
                raise PlayOptionError(f"QoS override {key}: expected {{sec, nsec}}, got {value!r}")
            ns = int(value.get("sec", 0)) * 10**9 + int(value.get("nsec", 0))
            setattr(profile, key, rclpy.duration.Duration(nanoseconds=ns))
        else:
            raise PlayOptionError(
                f"unsupported QoS override key {key!r} (history, depth, reliability, durability, liveliness)"
            )
    return profile


def load_qos_overrides(path: pathlib.Path | str | None) -> dict[str, dict[str, Any]]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` file: ``{topic: {reliability: ..., ...}}``."""
    if path is None:
        return {}
    from rbot_bag.bagdir import read_text_safely

    try:
        data = yaml.safe_load(read_text_safely(pathlib.Path(path))) or {}
    except yaml.YAMLError as exc:
        raise PlayOptionError(f"{path}: not YAML ({exc})") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise PlayOptionError(f"{path}: expected a mapping topic -> QoS fields, got {type(data).__name__}")
    return data


def parse_remaps(remaps: Sequence[str] | Mapping[str, str] | None) -> dict[str, str]:
    """``["old:=new", ...]`` (or a mapping) as ``{old: new}``."""
    if remaps is None:
        return {}
    if isinstance(remaps, Mapping):
        return dict(remaps)
    out = {}
    for item in remaps:
        if ":=" not in item:
            raise PlayOptionError(f"remap {item!r} is not of the form old:=new")
        old, new = item.split(":=", 1)
        out[old] = new
    return out
