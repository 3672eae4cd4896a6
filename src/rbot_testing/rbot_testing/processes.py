"""Child processes for topic-level tests: a node, ``rbot-bag``, any command, run in its own process group with its
stdout and stderr captured, always stopped (SIGINT, then SIGKILL) and reaped, its output put in the failure.

    from rbot_testing.processes import running

    with running(["ros2", "run", "my_pkg", "my_node"], ready=r"ready") as node:  # waits (bounded) for the line
        ...                                                                       # the test, node.output_text()

Every wait here is bounded and names what it waited for when it gives up.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any


class NodeProcessError(RuntimeError):
    """A child process failed (exited early, exited non-zero, or never became ready); includes its stderr."""


class NodeProcess:
    """A child process (a node, ``rbot-bag``, ...) with its stdout/stderr captured in temporary files.

    It runs in its own process group; :meth:`stop` sends SIGINT to that group, waits ``timeout`` seconds,
    then SIGKILLs it. Prefer the :func:`running` context manager, which always stops it.
    """

    def __init__(
        self,
        argv: Sequence[str],
        *,
        env: Mapping[str, str] | None = None,
        cwd: pathlib.Path | str | None = None,
        name: str | None = None,
    ) -> None:
        self.argv = [str(a) for a in argv]
        self.name = name or pathlib.Path(self.argv[0]).name
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.cwd = cwd
        self._out = tempfile.TemporaryFile(mode="w+b")
        self._err = tempfile.TemporaryFile(mode="w+b")
        self.popen: subprocess.Popen | None = None

    def start(self) -> NodeProcess:
        self.popen = subprocess.Popen(
            self.argv, stdout=self._out, stderr=self._err, env=self.env, cwd=self.cwd, start_new_session=True
        )
        return self

    @property
    def pid(self) -> int:
        if self.popen is None:
            raise NodeProcessError(f"{self.name} was not started")
        return self.popen.pid

    def poll(self) -> int | None:
        """The exit code, or None while running."""
        return None if self.popen is None else self.popen.poll()

    def _read(self, fh: Any) -> str:
        fh.flush()
        pos = fh.tell()
        fh.seek(0)
        text = fh.read().decode(errors="replace")
        fh.seek(pos)
        return text

    def stdout_text(self) -> str:
        return self._read(self._out)

    def stderr_text(self) -> str:
        return self._read(self._err)

    def output_text(self) -> str:
        return self.stdout_text() + self.stderr_text()

    def describe(self, tail: int = 4000) -> str:
        """Command, exit code and the tail of stdout/stderr, for assertion messages."""
        return (
            f"{' '.join(self.argv)} (pid {self.popen.pid if self.popen else '-'}, exit {self.poll()})\n"
            f"--- stdout (tail) ---\n{self.stdout_text()[-tail:]}\n--- stderr (tail) ---\n{self.stderr_text()[-tail:]}"
        )

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match:
        """Wait until stdout+stderr matches the regex ``pattern``; NodeProcessError if it exits or times out."""
        deadline = time.monotonic() + timeout
        regex = re.compile(pattern)
        while True:
            match = regex.search(self.output_text())
            if match:
                return match
            if self.poll() is not None:
                raise NodeProcessError(f"{self.name} exited before printing {pattern!r}:\n{self.describe()}")
            if time.monotonic() > deadline:
                raise NodeProcessError(f"{self.name} did not print {pattern!r} within {timeout} s:\n{self.describe()}")
            time.sleep(0.05)

    def wait(self, timeout: float) -> int:
        """Wait for a normal exit; NodeProcessError (after killing it) if it takes longer than ``timeout``."""
        try:
            return self.popen.wait(timeout=timeout)  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            self.kill()
            raise NodeProcessError(f"{self.name} did not exit within {timeout} s:\n{self.describe()}") from None

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid, sig)

    def kill(self) -> None:
        """SIGKILL the process group and reap it."""
        self.send_signal(signal.SIGKILL)
        if self.popen is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout=5)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait up to ``timeout`` s, then SIGKILL. Returns the exit code (negative: killed by signal)."""
        if self.popen is None:
            return None
        if self.poll() is None:
            self.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.poll()


@contextlib.contextmanager
def running(
    argv: Sequence[str],
    *,
    ready: str | None = None,
    ready_timeout: float = 30.0,
    stop_timeout: float = 10.0,
    env: Mapping[str, str] | None = None,
    cwd: pathlib.Path | str | None = None,
    check: bool = True,
) -> Iterator[NodeProcess]:
    """Run ``argv`` as a child for the ``with`` block; stop it (SIGINT, then SIGKILL) afterwards.

    ``ready``: a regex to wait for in its output before the block starts (e.g. a node's startup log line).
    If the block raises, the child's output is added to the exception as a note. With ``check``, a child
    that died during the block (before we stopped it) raises :class:`NodeProcessError` with its stderr.
    """
    proc = NodeProcess(argv, env=env, cwd=cwd).start()
    try:
        if ready is not None:
            proc.wait_for_output(ready, ready_timeout)
        yield proc
        died = proc.poll()
    except BaseException as exc:
        proc.stop(stop_timeout)
        if not isinstance(exc, NodeProcessError):
            exc.add_note(f"child process output:\n{proc.describe()}")
        raise
    proc.stop(stop_timeout)
    if check and died is not None and died != 0:
        raise NodeProcessError(f"{proc.name} exited with {died} during the test:\n{proc.describe()}")
