"""Late joiners of latched topics across processes (issue 22 §1): 100 of 100 late subscribers get
``/robot_description``, the ICP model (a 9.6k-point PointCloud2, ~115 kB) and ``/tf_static``.

The samples are published once by this test's node (Fast DDS's default transports, as a user's
robot_state_publisher); the subscribers are 100 participants made after that, in 4 other processes at once
(late_joiners.py), with a user's DDS environment, so the shipped profile. ``make stress`` runs this under load.
"""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from harness import make_scene
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from rbot_msgs_py.dds_defaults import shipped_dds_env
from rbot_msgs_py.node_utils import LATCHED_QOS, TF_STATIC_QOS
from rbot_msgs_py.pointcloud2 import create_cloud_xyz

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.full]

JOINERS, PROCESSES, TIMEOUT_S = 100, 4, 30.0
WHOLE_RUN_S = 240.0  # 14 s quiet and at load 8 (25 joiners a process, 6 at once); bounded below pytest's 300 s
HERE = pathlib.Path(__file__).resolve().parent


def _tf_static() -> TFMessage:
    out = []
    for k, child in enumerate(("camera_link", "tracker", "marker")):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = "base_link", child
        t.transform.translation.x, t.transform.rotation.w = 0.1 * (k + 1), 1.0
        out.append(t)
    return TFMessage(transforms=out)


def test_100_late_subscribers_get_every_latched_sample(user_probe, data_dir, tmp_path) -> None:
    scene, urdf = make_scene(data_dir)
    cloud = create_cloud_xyz(scene.icp_model, "model")
    assert len(cloud.data) > 100_000
    for topic, cls, msg, qos in (("/robot_description", String, String(data=urdf), LATCHED_QOS),
                                 ("/late/model", PointCloud2, cloud, LATCHED_QOS),
                                 ("/tf_static", TFMessage, _tf_static(), TF_STATIC_QOS)):
        user_probe.publisher(cls, topic, qos).publish(msg)
    env = {**os.environ, **shipped_dds_env(os.environ), "PYTHONUNBUFFERED": "1"}
    per = JOINERS // PROCESSES
    logs = [tmp_path / f"joiners_{k}.log" for k in range(PROCESSES)]
    procs = []
    for log in logs:
        with open(log, "w") as out:
            procs.append(subprocess.Popen([sys.executable, str(HERE / "late_joiners.py"), str(per), str(TIMEOUT_S)],
                                          env=env, stdout=out, stderr=subprocess.STDOUT))
    deadline = time.monotonic() + WHOLE_RUN_S  # under pytest's own timeout, so that a stuck joiner is named
    stuck = []
    for p, log in zip(procs, logs):
        try:
            p.wait(max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
            stuck.append(f"{log.name} still running after {WHOLE_RUN_S:.0f} s; its last lines: "
                         f"{log.read_text(errors='replace').splitlines()[-3:]}")
    outs = [log.read_text(errors="replace") for log in logs]
    assert not stuck, stuck
    lines = [line for out in outs for line in out.splitlines() if line.startswith("joiner ")]
    full = [line for line in lines if "'/late/model', '/robot_description', '/tf_static']" in line]
    seconds = np.array([float(line.split(" in ")[1].split()[0]) for line in full])
    if seconds.size:
        print(f"late joiners: {len(full)} of {JOINERS} got all three samples; time to all three p50 "
              f"{np.percentile(seconds, 50):.2f} s, max {seconds.max():.2f} s")
    assert len(lines) == JOINERS, "\n".join(o[-2000:] for o in outs)
    assert len(full) == JOINERS, [line for line in lines if line not in full]
