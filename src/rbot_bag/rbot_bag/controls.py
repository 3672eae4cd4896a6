"""Playback controls, as ``ros2 bag play`` has them: a shared :class:`PlaybackControl`, the keyboard, and services.

- Keyboard (when stdin is a terminal): space pauses/resumes, → plays the next message (while paused), ↑/↓
  raise/lower the rate by 10 %.
- Services (rosbag2_interfaces, on the player node, so ``/rbot_bag_player/pause`` etc.): ``~/pause``,
  ``~/resume``, ``~/toggle_paused``, ``~/is_paused``, ``~/get_rate``, ``~/set_rate``, ``~/play_next``,
  ``~/burst`` and ``~/seek``. Requests that move the playback (play next, burst, seek) are carried out by the
  publishing loop; the service reply waits for it (up to :data:`REPLY_TIMEOUT` s).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections import deque
from typing import Any

REPLY_TIMEOUT = 10.0
KEYS = {b" ": "toggle", b"\x1b[C": "next", b"\x1b[A": "faster", b"\x1b[B": "slower"}


class Request:
    """One request for the publishing loop; ``done`` is set when it was carried out, ``result`` its outcome."""

    def __init__(self, kind: str, value: Any = None) -> None:
        self.kind, self.value = kind, value
        self.result: Any = None
        self.done = threading.Event()


class PlaybackControl:
    """Paused flag, rate and pending requests, shared by threads; :attr:`version` changes on every change."""

    def __init__(self, rate: float = 1.0, paused: bool = False) -> None:
        self.cond = threading.Condition()
        self.rate = rate
        self.paused = paused
        self.version = 0
        self.requests: deque[Request] = deque()

    def _changed(self) -> None:
        self.version += 1
        self.cond.notify_all()

    def set_paused(self, paused: bool | None = None) -> bool:
        """Pause (True), resume (False) or toggle (None); returns the new state."""
        with self.cond:
            self.paused = (not self.paused) if paused is None else paused
            self._changed()
            return self.paused

    def set_rate(self, rate: float) -> bool:
        if not rate > 0 or rate != rate or rate == float("inf"):
            return False
        with self.cond:
            self.rate = float(rate)
            self._changed()
        return True

    def submit(self, kind: str, value: Any = None, wait: bool = True) -> Any:
        """Queue a request for the loop (``next``, ``burst``, ``seek``) and, with ``wait``, return its result."""
        request = Request(kind, value)
        with self.cond:
            self.requests.append(request)
            self._changed()
        if wait and not request.done.wait(REPLY_TIMEOUT):
            return None
        return request.result


class Keyboard:
    """Reads keys from a terminal on a daemon thread (cbreak mode, restored on :meth:`close`)."""

    def __init__(self, control: PlaybackControl, stream: Any = None, echo: Any = print) -> None:
        self.control, self.echo = control, echo
        self.fd = (stream or sys.stdin).fileno()
        self._saved = None
        self._stop = threading.Event()
        import termios
        import tty

        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self.thread = threading.Thread(target=self._run, name="rbot-bag-keys", daemon=True)
        self.thread.start()
        echo("keyboard controls: space pause/resume, right arrow play next, up/down rate +/-10 %", flush=True)

    def _run(self) -> None:
        import select

        pending = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.1)
            if not ready:
                continue
            chunk = os.read(self.fd, 16)
            if not chunk:
                return
            pending += chunk
            while pending:
                for key, action in KEYS.items():
                    if pending.startswith(key):
                        pending = pending[len(key) :]
                        self._act(action)
                        break
                else:
                    if pending.startswith(b"\x1b") and len(pending) < 3:
                        break  # the rest of an escape sequence is on its way
                    pending = pending[1:]

    def _act(self, action: str) -> None:
        c = self.control
        if action == "toggle":
            self.echo("paused" if c.set_paused() else "resumed", flush=True)
        elif action == "next":
            c.submit("next", wait=False)
            self.echo("play next", flush=True)
        else:
            c.set_rate(c.rate * (1.1 if action == "faster" else 1 / 1.1))
            self.echo(f"rate {c.rate:.3f}", flush=True)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=1.0)
        if self._saved is not None:
            import termios

            with contextlib.suppress(Exception):
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)


def create_services(node: Any, control: PlaybackControl) -> list[Any]:
    """The rosbag2_interfaces services on ``node``; returns them (keep a reference)."""
    from rosbag2_interfaces.srv import (
        Burst,
        GetRate,
        IsPaused,
        Pause,
        PlayNext,
        Resume,
        Seek,
        SetRate,
        TogglePaused,
    )

    def pause(_req: Any, resp: Any) -> Any:
        control.set_paused(True)
        return resp

    def resume(_req: Any, resp: Any) -> Any:
        control.set_paused(False)
        return resp

    def toggle(_req: Any, resp: Any) -> Any:
        control.set_paused(None)
        return resp

    def is_paused(_req: Any, resp: Any) -> Any:
        resp.paused = control.paused
        return resp

    def get_rate(_req: Any, resp: Any) -> Any:
        resp.rate = control.rate
        return resp

    def set_rate(req: Any, resp: Any) -> Any:
        resp.success = control.set_rate(req.rate)
        return resp

    def play_next(_req: Any, resp: Any) -> Any:
        resp.success = bool(control.submit("next"))
        return resp

    def burst(req: Any, resp: Any) -> Any:
        resp.actually_burst = int(control.submit("burst", int(req.num_messages)) or 0)
        return resp

    def seek(req: Any, resp: Any) -> Any:
        resp.success = bool(control.submit("seek", req.time.sec * 10**9 + req.time.nanosec))
        return resp

    table = [
        (Pause, "pause", pause),
        (Resume, "resume", resume),
        (TogglePaused, "toggle_paused", toggle),
        (IsPaused, "is_paused", is_paused),
        (GetRate, "get_rate", get_rate),
        (SetRate, "set_rate", set_rate),
        (PlayNext, "play_next", play_next),
        (Burst, "burst", burst),
        (Seek, "seek", seek),
    ]
    return [node.create_service(srv, f"~/{name}", fn) for srv, name, fn in table]
