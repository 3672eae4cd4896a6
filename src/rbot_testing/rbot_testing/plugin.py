"""rbot_testing's pytest plugin (entry point ``pytest11: rbot_testing``), loaded in every pytest run of the
environment it is installed in; ``-p no:rbot_testing`` turns it off.

At start-up it leases a ``ROS_DOMAIN_ID`` no other kit session on this host holds (:mod:`rbot_testing.domain`; the
environment's own ``ROS_DOMAIN_ID`` when that one is free) and sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
(and drops ``ROS_STATIC_PEERS``) before any test or conftest starts a node, so the session's nodes and every
child they start are isolated by construction. ``--ros-domain=keep`` leaves the environment as it is.
The header line of the run says which domain it got.

Fixtures (each imports rclpy only when a test asks for it, so the plugin costs nothing elsewhere):
``ros_domain`` (session), ``isolated_domain`` (a domain of the test's own), ``bag_player``, ``topic_collector``,
``ros_process``. Comparison helpers are plain functions: :mod:`rbot_testing.compare`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from rbot_testing import domain as _domain

_LEASE = pytest.StashKey["_domain.DomainLease | None"]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("rbot_testing", "rbot_testing (ROS 2 topic-level tests)")
    group.addoption("--ros-domain", choices=("lease", "keep"), default=None,
                    help="lease: a ROS_DOMAIN_ID no other session on this host holds (default); "
                         "keep: use the environment's ROS_DOMAIN_ID and discovery settings as they are")
    parser.addini("ros_domain", "lease or keep (see --ros-domain)", default="lease")


def _isolate(domain_id: int, env: Any) -> None:
    env.update(_domain.isolation_env(domain_id))
    env.pop("ROS_STATIC_PEERS", None)  # static peers would reach other hosts whatever the discovery range


@pytest.hookimpl(tryfirst=True)  # before conftests' pytest_configure, which may start nodes or setdefault the id
def pytest_configure(config: pytest.Config) -> None:
    mode = config.getoption("ros_domain") or config.getini("ros_domain")
    if mode not in ("lease", "keep"):
        raise pytest.UsageError(f"rbot_testing: ros_domain must be 'lease' or 'keep', got {mode!r}")
    lease = None
    if mode == "lease":
        wanted = _domain.env_domain()
        lease = _domain.lease_domain(prefer=[wanted] if wanted is not None else [])
        _isolate(lease.domain_id, os.environ)
    config.stash[_LEASE] = lease


def pytest_unconfigure(config: pytest.Config) -> None:
    lease = config.stash.get(_LEASE, None)
    if lease is not None:
        lease.release()


def pytest_report_header(config: pytest.Config) -> str:
    lease = config.stash.get(_LEASE, None)
    if lease is None:
        return f"rbot_testing: ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '(unset)')} as given (--ros-domain=keep)"
    return f"rbot_testing: ROS_DOMAIN_ID={lease.domain_id} (leased for this session), discovery LOCALHOST"


@pytest.fixture(scope="session")
def ros_domain(pytestconfig: pytest.Config) -> int:
    """The session's ``ROS_DOMAIN_ID`` (leased at start-up unless ``--ros-domain=keep``)."""
    lease = pytestconfig.stash.get(_LEASE, None)
    return lease.domain_id if lease is not None else (_domain.env_domain() or 0)


@pytest.fixture
def isolated_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A domain of this test's own (leased, localhost discovery), in ``os.environ`` for the test: rclpy contexts
    and children started during the test use it; it is released after the test."""
    with _domain.lease_domain(avoid=[_domain.env_domain() or 0]) as lease:
        for key, value in _domain.isolation_env(lease.domain_id).items():
            monkeypatch.setenv(key, value)
        monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
        yield lease.domain_id


@pytest.fixture
def bag_player() -> Iterator[Any]:
    """A :class:`rbot_testing.playback.BagPlayer`: ``bag_player.play(bag, expect={topic: n}, timeout=...)``."""
    from rbot_testing.playback import BagPlayer

    player = BagPlayer()
    try:
        yield player
    finally:
        player.close()


@pytest.fixture
def topic_collector() -> Iterator[Any]:
    """An empty :class:`rbot_testing.collect.TopicCollector`: ``add(topic, cls, qos=None)``, then
    ``wait_for_publishers(timeout)`` before the inputs start, and ``wait_for(topic, n, timeout)``."""
    from rbot_testing.collect import TopicCollector

    with TopicCollector() as collector:
        yield collector


@pytest.fixture
def ros_process() -> Iterator[Callable[..., Any]]:
    """``ros_process(argv, ready=regex, ready_timeout=30)``: start a child (a node) now, stopped after the test
    (SIGINT, then SIGKILL); a child that died during the test fails it with its stderr."""
    from rbot_testing.processes import running

    with contextlib.ExitStack() as stack:
        yield lambda argv, **kwargs: stack.enter_context(running(argv, **kwargs))
