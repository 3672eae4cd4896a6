"""Message classes and message definitions, looked up by their ROS type name (``pkg/msg/Type``).

The live side (record, play) needs the Python class of a type to create a subscription or publisher, even
for raw bytes: rclpy takes its type support from the class. The bag needs the type's definition text and its
RIHS01 hash; those come from rosbags' Jazzy typestore, extended from the ``.msg`` files in
``<prefix>/share/<pkg>/msg`` for types it does not ship (custom packages).
"""

from __future__ import annotations

import functools
import importlib
import os
import pathlib
import sys
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore


class UnknownMessageType(ValueError):
    """A message type whose Python package cannot be imported here (named in the message)."""


@functools.lru_cache(maxsize=None)
def message_class(msgtype: str) -> Any:
    """The rclpy message class for ``pkg/msg/Type``; raises :class:`UnknownMessageType` if not importable."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        raise UnknownMessageType(f"not a ROS 2 type name (pkg/msg/Type): {msgtype!r}")
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise UnknownMessageType(f"cannot import {msgtype}: {type(exc).__name__}: {exc}") from None


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


def _share_dirs() -> list[pathlib.Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    return [pathlib.Path(p) / "share" for p in prefixes]


def _register_from_share(msgtype: str, depth: int = 0) -> None:
    store = _typestore()
    if msgtype in store.types or depth > 20:
        return
    pkg, kind, name = msgtype.split("/")
    for share in _share_dirs():
        path = share / pkg / kind / f"{name}.msg"
        if path.is_file():
            types = get_types_from_msg(path.read_text(), msgtype)
            store.register(types)
            break
    else:
        raise UnknownMessageType(f"no definition for {msgtype} in rosbags' Jazzy store or {_share_dirs()}")


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> tuple[str, str]:
    """``(definition text in rosbag2's ros2msg form, RIHS01 hash)`` for ``pkg/msg/Type``."""
    store = _typestore()
    for _ in range(50):  # register missing dependencies one at a time
        try:
            _register_from_share(msgtype)
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            return msgdef, store.hash_rihs01(msgtype)
        except KeyError as exc:
            missing = str(exc.args[0]) if exc.args else ""
            if "/" not in missing or missing == msgtype:
                raise UnknownMessageType(f"incomplete definition for {msgtype}: missing {missing}") from None
            _register_from_share(missing if "/msg/" in missing else missing.replace("/", "/msg/", 1))
    raise UnknownMessageType(f"could not resolve the definition of {msgtype}")
