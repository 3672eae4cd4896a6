"""Domain leases: a held domain is never handed out twice, a lease ends with its process however it ends, and a
session prefers the environment's domain only when it is free (rbot_testing.domain; the requirement: two test
sessions on one host never share a ROS_DOMAIN_ID)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from rbot_testing import domain


def test_a_held_domain_is_not_leased_again(tmp_path):
    a = domain.lease_domain(directory=tmp_path)
    b = domain.lease_domain(directory=tmp_path)
    assert a.domain_id == domain.HIGHEST and b.domain_id == domain.HIGHEST - 1
    assert domain.try_lease(a.domain_id, tmp_path) is None
    c = domain.lease_domain(prefer=[a.domain_id, 40], directory=tmp_path)  # the first free preferred one
    assert c.domain_id == 40
    a.release()
    again = domain.try_lease(a.domain_id, tmp_path)
    assert again is not None
    for lease in (b, c, again):
        lease.release()


def test_avoid_and_range(tmp_path):
    with domain.lease_domain(avoid=[domain.HIGHEST], directory=tmp_path) as lease:
        assert lease.domain_id == domain.HIGHEST - 1
    with pytest.raises(ValueError, match="0"):
        domain.try_lease(0, tmp_path)


def test_no_free_domain_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(domain, "HIGHEST", 3)
    held = [domain.lease_domain(directory=tmp_path) for _ in range(3)]
    assert sorted(h.domain_id for h in held) == [1, 2, 3]
    with pytest.raises(domain.NoFreeDomain, match="every ROS domain 1..3 is leased"):
        domain.lease_domain(directory=tmp_path)
    for h in held:
        h.release()


def test_a_killed_holder_frees_its_domain(tmp_path):
    code = ("import sys, time; from rbot_testing import domain; "
            f"lease = domain.try_lease(55, __import__('pathlib').Path({str(tmp_path)!r})); "
            "print('held' if lease else 'busy', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        assert domain.try_lease(55, tmp_path) is None
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    deadline = time.monotonic() + 5
    while (lease := domain.try_lease(55, tmp_path)) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert lease is not None, "the domain of a SIGKILLed holder stayed leased"
    lease.release()


def test_plugin_imports_no_ros():
    """The plugin loads in every pytest run of the environment: importing it must not pull rclpy in."""
    out = subprocess.run([sys.executable, "-c", "import sys, rbot_testing.plugin; "
                          "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'launch', 'numpy')))"],
                         capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_this_session_runs_on_its_lease(ros_domain, pytestconfig):
    """The plugin's lease is what the session uses (tests/conftest.py's setdefault keeps it), and it is held."""
    if pytestconfig.getoption("ros_domain") == "keep":
        pytest.skip("--ros-domain=keep: the session runs on the environment's domain, unleased")
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert domain.try_lease(ros_domain) is None, f"domain {ros_domain} is not held by this session"
