"""A ``ROS_DOMAIN_ID`` that no other test session on this host is using, held for as long as the session runs.

Two pytest sessions on one machine that share a domain see each other's topics: a test collects another run's
messages, or its node answers the other's inputs (ros2/launch#534, launch_ros#304). Picking a number (from the pid,
at random) makes that unlikely; a lease makes it impossible among the kit's sessions: domain ``d`` is taken by
holding an exclusive ``flock`` on ``<tmp>/rbot_testing_domains/<d>.lock``. The kernel drops the lock when the
process ends, however it ends (SIGKILL included), so a crashed run never leaves a domain taken.

Discovery is also kept on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so a session never hears
other machines on the same domain. Processes that are not kit sessions (a node started by hand) are not leased:
the kit prefers a domain given in the environment when it is free, then counts down from :data:`HIGHEST`,
away from the small numbers people pick.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import tempfile
from collections.abc import Iterable

#: Fast DDS maps domain ``d`` to UDP ports 7400 + 250 d + ...; up to 101 they stay below Linux's ephemeral ports.
HIGHEST = 101
LOWEST = 1  # 0 is every ROS install's default domain: never lease it


class NoFreeDomain(RuntimeError):
    """Every domain in the range is held by another session."""


class DomainLease:
    """Domain ``domain_id``, held until :meth:`release` (or the process exits)."""

    def __init__(self, domain_id: int, handle: int) -> None:
        self.domain_id = domain_id
        self._fd: int | None = handle

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the only descriptor drops the flock
            self._fd = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"DomainLease({self.domain_id}, {'held' if self._fd is not None else 'released'})"


def lock_dir() -> pathlib.Path:
    path = pathlib.Path(tempfile.gettempdir()) / "rbot_testing_domains"
    path.mkdir(mode=0o777, exist_ok=True)
    return path


def try_lease(domain_id: int, directory: pathlib.Path | None = None) -> DomainLease | None:
    """Lease ``domain_id`` if no other holder has it; None if one does."""
    if not LOWEST <= domain_id <= HIGHEST:
        raise ValueError(f"ROS domain id must be in {LOWEST}..{HIGHEST} for the kit's leases, got {domain_id}")
    path = (directory or lock_dir()) / f"{domain_id}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for a person looking
    return DomainLease(domain_id, fd)


def lease_domain(prefer: Iterable[int] = (), avoid: Iterable[int] = (),
                 directory: pathlib.Path | None = None) -> DomainLease:
    """A free domain: the first free one of ``prefer`` (in range), else the highest free one not in ``avoid``."""
    avoid = set(avoid)
    candidates = [d for d in prefer if LOWEST <= d <= HIGHEST]
    candidates += [d for d in range(HIGHEST, LOWEST - 1, -1) if d not in avoid and d not in candidates]
    for domain_id in candidates:
        lease = try_lease(domain_id, directory)
        if lease is not None:
            return lease
    raise NoFreeDomain(f"every ROS domain {LOWEST}..{HIGHEST} is leased by another test session "
                       f"(locks in {directory or lock_dir()})")


def env_domain() -> int | None:
    """The ``ROS_DOMAIN_ID`` of the environment as an int (None if unset, empty or not a number)."""
    with contextlib.suppress(KeyError, ValueError):
        return int(os.environ["ROS_DOMAIN_ID"])
    return None


def isolation_env(domain_id: int) -> dict[str, str]:
    """The variables that put a process on ``domain_id`` with discovery on this host only."""
    return {"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
