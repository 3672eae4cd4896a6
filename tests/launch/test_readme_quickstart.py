"""The README's quick start, run as written: the commands between ``<!-- quickstart:begin -->`` and
``<!-- quickstart:end -->`` are parsed from README.md and typed as a user types them. The first (``ros2 launch``)
runs as a terminal's foreground job; the others run one after the other, as in a second shell, each until it
exits (bounded). Meanwhile every output of every node of the bringup answers within 30 s of the launch's start
(fk_node's ``~/ee_pose`` and ``/tf``, paired_registration_node's ``~/transform``, icp_node's ``~/transform`` and
``~/pose``), and Ctrl-C ends it all with exit code 0 and no traceback.
"""
from __future__ import annotations

import pathlib
import re
import shlex
import subprocess
import time

import pytest
from _ros_tools import Launch, requires_ros_tools, ros2, sourced
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from tf2_msgs.msg import TFMessage

pytestmark = [pytest.mark.live, requires_ros_tools]

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"
ANSWER_S = 30.0  # the requirement: every output within 30 s of the launch's start
OUTPUTS = {"/fk_node/ee_pose": PoseStamped, "/tf": TFMessage, "/paired_registration_node/transform": TransformStamped,
           "/icp_node/transform": TransformStamped, "/icp_node/pose": PoseWithCovarianceStamped}


def quickstart_commands(text: str) -> list[str]:
    """The command lines of the README's quick-start block, comments and blank lines dropped."""
    block = re.search(r"<!-- quickstart:begin -->(.*?)<!-- quickstart:end -->", text, re.S)
    assert block, "README.md has no <!-- quickstart:begin --> ... <!-- quickstart:end --> block"
    fenced = re.search(r"```(?:bash|sh|console)?\n(.*?)```", block.group(1), re.S)
    assert fenced, "the quick-start block has no fenced code block"
    return [shlex.join(shlex.split(line, comments=True)) for line in fenced.group(1).splitlines()
            if shlex.split(line, comments=True)]


def test_the_parser_reads_commands_as_a_shell_does():
    text = ("x\n<!-- quickstart:begin -->\n```bash\nros2 launch a b.launch.py sim:=true   # c\n\n"
            "ros2 param set /n p 'a b'  # d\n```\n<!-- quickstart:end -->\n")
    assert quickstart_commands(text) == ["ros2 launch a b.launch.py sim:=true", "ros2 param set /n p 'a b'"]


def test_readme_quickstart_as_written(tmp_path, probe):
    commands = quickstart_commands(README.read_text())
    assert commands[0].startswith("ros2 launch "), commands
    got = {topic: probe.collect(cls, topic) for topic, cls in OUTPUTS.items()}
    for items in got.values():
        del items[:]
    t0 = time.monotonic()
    launch = Launch(log=tmp_path / "quickstart.log", command=commands[0]).start()
    try:
        try:
            probe.wait_for(lambda: all(got.values()), ANSWER_S, "every output of the bringup")
        except AssertionError:
            silent = [t for t, items in got.items() if not items]
            raise AssertionError(f"no message on {silent} within {ANSWER_S} s\n{launch.describe()}") from None
        answered_s = time.monotonic() - t0
        for command in commands[1:]:
            proc = subprocess.run(sourced(command), capture_output=True, text=True, timeout=60)
            assert proc.returncode == 0 and proc.stdout.strip(), (command, proc.stdout, proc.stderr)
            if command.startswith("ros2 param set"):
                assert "Set parameter successful" in proc.stdout, (command, proc.stdout)
        launch.assert_clean_exit(launch.ctrl_c())
    finally:
        launch.close()
        ros2("daemon", "stop", check=False)
    print(f"every output answered {answered_s:.1f} s after the launch started")
