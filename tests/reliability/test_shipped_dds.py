"""The DDS setup users run (issue 22 §2): the launch files and rbot-bringup load rbot's profile
(rbot_msgs_py/config/fastdds_rbot.xml, UDPv4 only: no shared memory for eProsima/Fast-DDS#5469 to wedge) unless
the user chose their own, which is kept.

What a process really uses is read from outside it: a Fast DDS participant with its shared-memory transport maps
``/dev/shm/fastrtps_*`` segments into the process (``/proc/PID/maps``); one over UDPv4 alone maps none. A launched
node's environment is read from ``/proc/PID/environ``.
"""
from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

import rbot_bag
from rbot_msgs_py import dds_defaults
from rbot_msgs_py.dds_defaults import PROFILE_VARIABLE, USER_CHOICES, shipped_dds_env, shipped_profile

REPO = pathlib.Path(__file__).resolve().parents[2]
NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"


def test_shipped_profile_carries_no_shared_memory_transport() -> None:
    """The requirement: no SHM transport (the wedge of #5469 is in it), builtin transports off (else Fast DDS adds
    SHM back), and UDP socket buffers that hold a 5 MB cloud's burst of fragments."""
    root = ET.parse(shipped_profile()).getroot()
    kinds = [t.findtext(f"{NS}type") for t in root.iter(f"{NS}transport_descriptor")]
    assert kinds == ["UDPv4"], kinds
    participant = root.find(f"{NS}participant")
    assert participant.get("is_default_profile") == "true"
    assert participant.findtext(f"{NS}rtps/{NS}useBuiltinTransports").strip() == "false"
    udp = next(root.iter(f"{NS}transport_descriptor"))
    for field in ("sendBufferSize", "receiveBufferSize"):
        assert int(udp.findtext(f"{NS}{field}")) >= 4 * 2**20, field


def test_shipped_profile_is_the_installed_one() -> None:
    """The launch files on a colcon install find the file through the ament index; an editable install beside the
    sources finds config/ there. Both are the same bytes as the source."""
    src = REPO / "src" / "rbot_msgs_py" / "config" / dds_defaults.PROFILE_FILE
    assert shipped_profile().read_bytes() == src.read_bytes()
    assert shipped_dds_env({}) == {PROFILE_VARIABLE: str(shipped_profile())}


@pytest.mark.parametrize("name", USER_CHOICES)
@pytest.mark.parametrize("value", ["/home/me/my_profile.xml", ""])
def test_a_user_choice_is_kept(name: str, value: str) -> None:
    env = {name: value, "ROS_DOMAIN_ID": "7"}
    assert shipped_dds_env(env) == {}
    assert dds_defaults.apply_shipped_dds(env) == {} and env == {name: value, "ROS_DOMAIN_ID": "7"}


def test_launch_actions_follow_the_environment(monkeypatch) -> None:
    pytest.importorskip("launch", reason="launch is not installed (make setup-test beside ../shared)")
    for name in USER_CHOICES:
        monkeypatch.delenv(name, raising=False)
    [action] = dds_defaults.shipped_dds_actions()
    assert type(action).__name__ == "SetEnvironmentVariable"
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    assert dds_defaults.shipped_dds_actions() == []


def shm_segments(pid: int) -> set[str]:
    """The Fast DDS shared-memory files a process has mapped."""
    with open(f"/proc/{pid}/maps", encoding="utf-8") as fh:
        return {line.split()[-1] for line in fh if "/dev/shm/fastrtps_" in line}


#: What the test session sets (conftest) and a user's shell does not: the DDS choices and the discovery range.
SESSION_ONLY = (*USER_CHOICES, "ROS_AUTOMATIC_DISCOVERY_RANGE")


def user_env(**chosen: str) -> dict[str, str]:
    """This test run's environment as a user's shell would have it: none of the DDS choices the test session made
    (RMW_IMPLEMENTATION, the LOCALHOST range), only ``chosen``. The domain stays the session's own."""
    env = {k: v for k, v in os.environ.items() if k not in SESSION_ONLY}
    return {**env, **chosen, "PYTHONUNBUFFERED": "1"}


def _wait_ready(proc: subprocess.Popen, log: pathlib.Path, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while "ready" not in log.read_text(errors="replace"):
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-3000:]
        time.sleep(0.1)
    time.sleep(1.0)  # discovery has started: the transports are open


CASES = {"shipped": ({}, False),
         "user profile": ({PROFILE_VARIABLE: str(rbot_bag.LARGE_DATA_PROFILE)}, True),  # SHM + UDP, 64 MiB
         "user RMW": ({"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, True),  # Fast DDS's builtin SHM + UDP
         # rmw_fastrtps (Jazzy) replaces every participant's transports by SHM + UDP for this range, whatever
         # the profile says (docs/dds.md): what this test asserts is that limit, written down
         "LOCALHOST range": ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, True)}


@pytest.mark.live
@pytest.mark.parametrize("case", CASES)
def test_rbot_bringup_uses_the_shipped_profile_unless_the_user_chose(tmp_path, case: str) -> None:
    chosen, shm = CASES[case]
    exe = shutil.which("rbot-bringup", path=str(pathlib.Path(sys.executable).parent))
    log = tmp_path / "bringup.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([exe, "--nodes", "paired_registration_node"], stdout=out, stderr=subprocess.STDOUT,
                                env=user_env(**chosen), start_new_session=True)
    try:
        _wait_ready(proc, log)
        assert bool(shm_segments(proc.pid)) == shm, (case, shm_segments(proc.pid))
    finally:
        os.killpg(proc.pid, 9)
        proc.wait(10)


@pytest.mark.live
@pytest.mark.parametrize("case", ["shipped", "user profile"])
def test_a_launched_node_gets_the_shipped_profile_unless_the_user_chose(tmp_path, monkeypatch, case: str) -> None:
    from _ros_tools import Launch, missing_tools

    if missing_tools():
        pytest.skip(missing_tools())
    chosen, shm = CASES[case]
    for name in SESSION_ONLY:
        monkeypatch.delenv(name, raising=False)
    for name, value in chosen.items():
        monkeypatch.setenv(name, value)
    with Launch("rbot_registration", "paired_registration_node.launch.py", log=tmp_path / "launch.log") as launch:
        pid = int(launch.wait_for_output(r"process started with pid \[(\d+)\]", 60.0).group(1))
        launch.wait_for_output(r"\bready\b", 90.0)
        time.sleep(1.0)
        environ = dict(kv.split("=", 1) for kv in open(f"/proc/{pid}/environ").read().split("\0") if "=" in kv)
        if PROFILE_VARIABLE in chosen:
            assert environ.get(PROFILE_VARIABLE) == chosen[PROFILE_VARIABLE], launch.describe()
        else:  # the installed copy, found through the ament index of the sourced workspace
            assert environ.get(PROFILE_VARIABLE), launch.describe()
            assert pathlib.Path(environ[PROFILE_VARIABLE]).read_bytes() == shipped_profile().read_bytes()
        assert bool(shm_segments(pid)) == shm, (case, shm_segments(pid))
        assert re.search(r"process started with pid", launch.output())
