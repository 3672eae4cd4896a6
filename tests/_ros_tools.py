"""The real ROS 2 tools in the tests: a skip with the reason where they are missing, and ``ros2 launch`` run as a
user runs it from a terminal.

The tools (the ``ros2`` CLI, ``launch``, ``launch_ros``, ``launch_testing``, ``tf2_ros``) come from
``/opt/ros/jazzy`` on a ROS host, or from ``../shared/ros2-jazzy-python`` (``make setup-test``); a clone with
neither runs everything else and skips these tests, each saying what is missing. The commands run in a bash that
has sourced the workspace (``ros2_ws/install/local_setup.bash``, and ``/opt/ros/jazzy`` first where it exists), as
a user's shell would, so ``ros2 launch PKG FILE`` finds our packages through the ament index.
"""
from __future__ import annotations

import contextlib
import importlib.util
import os
import pathlib
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
WORKSPACE_SETUP = REPO / "ros2_ws" / "install" / "local_setup.bash"
ROS_SETUP = pathlib.Path("/opt/ros/jazzy/setup.bash")
MODULES = ("launch", "launch_ros", "launch_testing", "tf2_ros", "ros2cli")


def _path() -> str:
    """PATH with this interpreter's bin first: the venv's console scripts (``ros2``, ours) even when pytest was
    started as ``.venv/bin/python -m pytest`` from a shell without the venv activated."""
    return os.pathsep.join([str(pathlib.Path(sys.executable).parent), os.environ.get("PATH", "")])


def missing_tools() -> str | None:
    """Why the real ROS tools cannot run here, or None when they can."""
    missing = [m for m in MODULES if importlib.util.find_spec(m) is None]
    missing += [exe for exe in ("ros2", "launch_test") if shutil.which(exe, path=_path()) is None]
    if missing:
        return (f"the real ROS 2 tools are missing ({', '.join(missing)}): install ROS 2 Jazzy (/opt/ros/jazzy), or "
                "run `make setup-test` beside ../shared/ros2-jazzy-python")
    if not WORKSPACE_SETUP.is_file():
        return f"{WORKSPACE_SETUP.relative_to(REPO)} is missing: run `make setup` (colcon build of ros2_ws)"
    return None


#: Mark for a test that needs the real ``ros2``, ``launch``, ``launch_testing`` or ``tf2_ros``.
requires_ros_tools = pytest.mark.skipif(missing_tools() is not None, reason=missing_tools() or "")


def sourced(command: str) -> list[str]:
    """argv of a bash that sources ROS (where installed) and our workspace, then runs ``command``."""
    setup = (f"source {shlex.quote(str(ROS_SETUP))}; " if ROS_SETUP.is_file() else "")
    setup += f"source {shlex.quote(str(WORKSPACE_SETUP))}"
    venv_bin = shlex.quote(str(pathlib.Path(sys.executable).parent))
    return ["bash", "-c", f"set +u; export PATH={venv_bin}:\"$PATH\"; {setup}; exec {command}"]


def _default_sigint() -> None:
    """SIGINT at its default, as in a terminal's foreground job. A run started with SIGINT ignored (``nohup``, a
    script's ``&`` job) passes SIG_IGN on through exec; launch then never sees the Ctrl-C while rclpy's nodes,
    which install their own handler, do, exit cleanly, and are respawned (``respawn=True``), so launch never ends."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Launch:
    """``ros2 launch ARGS...`` in a process group of its own, as a terminal's foreground job; output to a file.

    :meth:`ctrl_c` is a terminal's Ctrl-C: SIGINT to every process of the group at once (launch then sends its
    children its own SIGINT). Every wait is bounded; :meth:`close` SIGKILLs whatever is left.
    """

    def __init__(self, *args: str, log: pathlib.Path, command: str = "ros2 launch") -> None:
        """``command ARGS...`` (``args`` quoted for the shell; none: ``command`` is the whole command line)."""
        self.argv = sourced(f"{command} {shlex.join(args)}" if args else command)
        self.is_launch = (args and command == "ros2 launch") or command.startswith("ros2 launch ")
        self.log_path = log
        self.proc: subprocess.Popen | None = None

    def start(self) -> Launch:
        self._log = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        env = dict(os.environ, PATH=_path(), PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        self.proc = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True, cwd=REPO, preexec_fn=_default_sigint)
        return self

    def __enter__(self) -> Launch:
        return self if self.proc is not None else self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def output(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def describe(self) -> str:
        return f"$ {self.argv[-1]}\n--- output ---\n{self.output()[-6000:]}"

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match:
        """The first match of ``pattern`` in the output; fails naming the pattern if none comes in ``timeout`` s."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            match = regex.search(self.output())
            if match:
                return match
            if self.proc.poll() is not None or time.monotonic() > deadline:
                state = "exited" if self.proc.poll() is not None else f"ran {timeout} s"
                raise AssertionError(f"launch {state} without printing {pattern!r}\n{self.describe()}")
            time.sleep(0.1)

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._dump_stacks()
            raise AssertionError(f"launch still running after {timeout} s\n{self.describe()}") from None

    def _dump_stacks(self) -> None:
        """SIGUSR1 to the group: rbot's nodes print every thread's stack to the output (run_node registers
        faulthandler for it), so a node that does not exit says where it is. The group is killed after."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGUSR1)
        time.sleep(1.0)

    def ctrl_c(self, timeout: float = 30.0) -> int:
        """A terminal's Ctrl-C (SIGINT to the whole group); the exit code of ``ros2 launch``."""
        os.killpg(self.proc.pid, signal.SIGINT)
        return self.wait(timeout)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # a child that outlived launch itself
        self._log.close()

    def assert_clean_exit(self, code: int) -> None:
        """Exit code 0, nothing printed a traceback, and (``ros2 launch``) every process it started finished
        cleanly."""
        out = self.output()
        started = re.findall(r"\[INFO\] \[([\w.-]+)\]: process started with pid", out)
        clean = set(re.findall(r"\[INFO\] \[([\w.-]+)\]: process has finished cleanly", out))
        assert code == 0, f"exit code {code}\n{self.describe()}"
        if self.is_launch:
            assert started and set(started) <= clean, f"not every process finished cleanly\n{self.describe()}"
        for bad in ("Traceback", "process has died", "Fatal Python error", "terminate called"):
            assert bad not in out, f"{bad!r} in the output\n{self.describe()}"


def ros2(*args: str, timeout: float = 30.0, check: bool = True) -> subprocess.CompletedProcess:
    """``ros2 ARGS...`` (the CLI, e.g. ``param get``), run to completion in the sourced shell."""
    proc = subprocess.run(sourced("ros2 " + shlex.join(args)), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, env=dict(os.environ, PATH=_path()))
    if check and proc.returncode != 0:
        raise AssertionError(f"ros2 {shlex.join(args)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def run_launch_test(path: pathlib.Path, timeout: float = 300.0) -> str:
    """``launch_test PATH`` (a launch_testing file) in a process group of its own, as ``colcon test`` or a user runs
    it; fails with its output unless it exits 0 within ``timeout`` s. Returns the output."""
    with subprocess.Popen(sourced(f"launch_test {shlex.quote(str(path))}"), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=REPO, start_new_session=True,
                          env=dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")) as proc:
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            raise AssertionError(f"launch_test {path.name} ran over {timeout} s\n{out[-6000:]}") from None
    assert proc.returncode == 0, f"launch_test {path.name} exited {proc.returncode}\n{out[-8000:]}"
    return out
