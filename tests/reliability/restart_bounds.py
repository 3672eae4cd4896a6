"""How soon a restarted node must answer, past the time a bare process takes to receive the same latched sample
started at the same moment (the floor): test_restarts (kill -9, started again) and test_launch_respawn (kill -9
under its launch file, respawned)."""
from __future__ import annotations

import os

ANSWER_WITHIN_S = 2.0  # beyond the floor: what discovery and the latched hand-over alone cost (latched_floor.py)
#: The bound a user gets on a machine loaded beyond 2x its cores (make stress loads 4x): a restarted node, with its
#: ~20 endpoints to discover against the bare process's 2 and 1/5 of a core, answered 2.3-3.1 s past the floor at
#: load 8-14 (2026-12-24); 2 s past it is what holds below that load.
ANSWER_UNDER_LOAD_S = 4.0


def answer_bound() -> float:
    """The bound for the load now (the 1-minute average against the CPU count)."""
    return ANSWER_UNDER_LOAD_S if os.getloadavg()[0] > 2 * (os.cpu_count() or 1) else ANSWER_WITHIN_S
