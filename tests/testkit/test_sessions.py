"""Two pytest sessions started at once with the same ROS_DOMAIN_ID in their environment do not see each other: each
publishes on one topic and counts that topic's publishers while the other runs. The control pair, run with
``--ros-domain=keep`` on one domain, does see each other (so the check can fail). Each session is a real pytest
process with the kit's plugin loaded through its entry point, as in a user's run."""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

from rbot_testing import domain

pytestmark = pytest.mark.live

PROBE = '''
import os, pathlib, time
import rclpy
from std_msgs.msg import String


def _wait(path, what):
    deadline = time.monotonic() + 60
    while not path.exists():
        assert time.monotonic() < deadline, f"the other session never {what}"
        time.sleep(0.05)


def test_alone(ros_domain):
    me, other, d = os.environ["KIT_ME"], os.environ["KIT_OTHER"], pathlib.Path(os.environ["KIT_DIR"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("kit_probe_" + me, context=ctx)
    node.create_publisher(String, "/rbot_testing_probe", 10)
    (d / (me + ".domain")).write_text(str(ctx.get_domain_id()))
    (d / (me + ".ready")).touch()
    _wait(d / (other + ".ready"), "started")
    seen, end = 0, time.monotonic() + 4.0
    while time.monotonic() < end:
        seen = max(seen, node.count_publishers("/rbot_testing_probe"))
        time.sleep(0.05)
    (d / (me + ".seen")).write_text(str(seen))
    (d / (me + ".done")).touch()
    _wait(d / (other + ".done"), "finished")
    rclpy.try_shutdown(context=ctx)
'''


def _session(folder: pathlib.Path, me: str, other: str, domain_id: int, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "KIT_ME": me, "KIT_OTHER": other, "KIT_DIR": str(folder)}
    return subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(folder), *extra],
                            cwd=folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _folder(root: pathlib.Path, name: str) -> pathlib.Path:
    folder = root / name
    folder.mkdir()
    (folder / "test_probe.py").write_text(PROBE)
    # launch_testing's plugins stop pytest >= 8 at start-up (pytest.ini of this repository says why)
    (folder / "pytest.ini").write_text("[pytest]\naddopts = -p no:launch_testing -p no:launch_ros\n")
    return folder


def test_two_sessions_do_not_see_each_other(tmp_path):
    isolated, control = _folder(tmp_path, "isolated"), _folder(tmp_path, "control")
    with domain.lease_domain() as free, domain.lease_domain() as shared:
        wanted = free.domain_id
        free.release()  # both isolated sessions ask for this (free) domain; at most one may get it
        procs = [_session(isolated, "a", "b", wanted), _session(isolated, "b", "a", wanted),
                 _session(control, "a", "b", shared.domain_id, "--ros-domain=keep"),
                 _session(control, "b", "a", shared.domain_id, "--ros-domain=keep")]
        outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(outs)
    read = {(f.name, me): (int((f / f"{me}.domain").read_text()), int((f / f"{me}.seen").read_text()))
            for f in (isolated, control) for me in "ab"}
    (da, sa), (db, sb) = read[("isolated", "a")], read[("isolated", "b")]
    assert da != db, f"both sessions got domain {da}"
    assert sa == sb == 1, f"a session saw the other's publisher: {read}"
    assert read[("control", "a")] == read[("control", "b")] == (shared.domain_id, 2), read
