"""The progress line of ``rbot-bag play`` on a terminal (rosbag2 #1762, #1976): position, rate, remaining time.

Shown on a terminal only (the CLI passes ``sys.stderr`` when it is a tty, nothing otherwise), rewritten in place
twice a second with a carriage return, like ``record --progress``; the last state stays on the line at the end.
"""

from __future__ import annotations

import threading
from typing import Any

PERIOD_S = 0.5


def progress_line(position_s: float, duration_s: float, rate: float, paused: bool) -> str:
    """``"  12.3 / 60.0 s  rate 1.00x  remaining 47.7 s"`` (remaining in wall time at the current rate)."""
    remaining = max(0.0, duration_s - position_s) / rate if rate > 0 else float("inf")
    state = "  paused" if paused else ""
    return (
        f"[rbot-bag play] {position_s:8.1f} / {duration_s:.1f} s  rate {rate:.2f}x  remaining {remaining:.1f} s{state}"
    )


def show_progress(run: Any, stop: threading.Event, stream: Any) -> None:
    """Write ``run``'s progress to ``stream`` until it is done (a thread's target)."""
    first = run.schedule[0][0]
    duration = (run.schedule[-1][0] - first) / 1e9
    line = ""
    while not run.done and not stop.is_set():
        position = min(max(0, run.bag_now() - first) / 1e9, duration)
        line = progress_line(position, duration, run.control.rate, run.control.paused)
        stream.write("\r" + line + "\x1b[K")
        stream.flush()
        stop.wait(PERIOD_S)
    if line:
        played = run.schedule[min(run.idx, len(run.schedule)) - 1][0] - first if run.idx else 0
        stream.write("\r" + progress_line(played / 1e9, duration, run.control.rate, False) + "\x1b[K\n")
        stream.flush()
