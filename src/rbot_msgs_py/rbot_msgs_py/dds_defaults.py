"""The Fast DDS settings rbot ships (docs/dds.md), and the one place that decides whether they apply.

Launch files and ``rbot-bringup`` use the shipped profile (``config/fastdds_rbot.xml``: UDPv4 only, with socket
buffers for 5 MB clouds; it avoids the shared-memory wedge after a peer's SIGKILL, eProsima/Fast-DDS#5469) unless
the user has chosen their own DDS setup: any of :data:`USER_CHOICES` set in the environment, even to an empty
string, keeps the user's environment untouched. One limit is rmw_fastrtps's, not ours: with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` it replaces every participant's transports by shared memory + UDP,
whatever the profile says (docs/dds.md); Jazzy's default range (SUBNET) keeps the profile's.

    *shipped_dds_actions(),        # first item of a launch file's LaunchDescription
    apply_shipped_dds()            # in a process, before rclpy.init()
"""
from __future__ import annotations

import os
import pathlib
from collections.abc import MutableMapping
from typing import Any

__all__ = ["PROFILE_FILE", "PROFILE_VARIABLE", "USER_CHOICES", "shipped_profile", "shipped_dds_env",
           "apply_shipped_dds", "shipped_dds_actions"]

PROFILE_FILE = "fastdds_rbot.xml"
PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: A user who sets any of these has made their own DDS choice, which we keep (Fast DDS 2.14 reads the first two,
#: newer releases the FASTDDS_ name; the builtin-transports variable is a transport choice too).
USER_CHOICES = (PROFILE_VARIABLE, "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION",
                "FASTDDS_BUILTIN_TRANSPORTS")


def shipped_profile() -> pathlib.Path:
    """The installed profile: the package's share folder (colcon, a Jazzy host), else ``config/`` beside this
    package's sources (an editable install, where the share folder is not on the ament index)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            path = pathlib.Path(get_package_share_directory("rbot_msgs_py")) / "config" / PROFILE_FILE
            if path.is_file():
                return path
        except (PackageNotFoundError, OSError):  # OSError: no AMENT_PREFIX_PATH (an unsourced shell)
            pass
    except ImportError:
        pass
    path = pathlib.Path(__file__).resolve().parents[1] / "config" / PROFILE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"rbot's Fast DDS profile {PROFILE_FILE!r} is not installed (looked in the "
                                f"rbot_msgs_py share folder and in {path.parent})")
    return path


def shipped_dds_env(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """The variables to add to ``environ`` (default: this process's) for the shipped DDS setup; empty when the
    user chose their own (any of :data:`USER_CHOICES` is set)."""
    environ = os.environ if environ is None else environ
    if any(name in environ for name in USER_CHOICES):
        return {}
    return {PROFILE_VARIABLE: str(shipped_profile())}


def apply_shipped_dds(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set the shipped DDS setup in ``environ`` (default: this process's, which Fast DDS reads when rclpy creates
    the first participant) unless the user chose their own; returns what was set."""
    environ = os.environ if environ is None else environ
    added = shipped_dds_env(environ)
    environ.update(added)
    return added


def shipped_dds_actions() -> list[Any]:
    """Launch actions that give every process of a launch file the shipped DDS setup, or none when the user chose
    their own. Decided once, from the environment ``ros2 launch`` was started in."""
    from launch.actions import SetEnvironmentVariable

    return [SetEnvironmentVariable(name, value) for name, value in shipped_dds_env().items()]
