"""What the tests play and what they compare with: a bag recorded from the tracker, and the truth of that run.

Here they are rbot's fixture bag and the simulator's ground truth beside it (tests/fixtures/bags/tracker*). In
your copy, point BAG and TRUTH at your own recording and at whatever you trust for it (a calibrated rig, a
simulator, a survey): the tests only need ``truth()`` to return ``{header stamp in ns: 4x4 T}``.
"""
from __future__ import annotations

import json
import os
import pathlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
FIXTURES = pathlib.Path(os.environ.get("MY_ROBOT_BAGS", HERE.parents[2] / "tests" / "fixtures" / "bags"))
BAG = FIXTURES / "tracker"
TRUTH = FIXTURES / "tracker.truth.json"
LAUNCH = HERE.parent / "launch" / "my_robot.launch.py"

#: The node's inputs (what the bag plays) and the output the tests check.
FIDUCIALS, MODEL = "/tracker/fiducials", "/tracker/model_fiducials"
TRANSFORM = "/registration/transform"
#: The requirement the tests hold the node to, per frame: 1 degree and 1 millimetre, 97 % of the frames answered.
DEG, MM, ANSWERED = 1.0, 1.0, 0.97


def truth() -> dict[int, np.ndarray]:
    """``{stamp_ns: T_tracker_model}`` per frame; dropped frames (not in the bag) are left out. The node publishes
    the inverse, ``T_model_tracker``, so the tests compare with ``invert=True``: the millimetres are then those of
    the model's origin, where the requirement is set, not of the tracker's, 1.5 m away."""
    frames = json.loads(TRUTH.read_text())["tracker"]["frames"]
    return {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in frames if not f["dropped"]}
