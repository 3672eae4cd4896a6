"""Topic-level: the Kinect frame goes publisher process -> Fast DDS -> receiver process, and arrives intact.

Both ends are the demo nodes, run as separate processes with the venv's python on this session's
ROS_DOMAIN_ID (tests/conftest.py); reliable QoS and a 2 Hz resend, so discovery timing cannot lose the frame.
The reference xyz comes from Open3D's PCD reader, not from our own.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rbot_sim.demo_nodes import spawn, stop

pytestmark = [pytest.mark.live, pytest.mark.slow]


def test_kinect_frame_over_dds_equals_file(tmp_path, data_dir):
    import open3d as o3d

    pcd = data_dir / "kinect_seq_0.pcd"
    out_npy = tmp_path / "received.npy"
    topic = f"live_cloud_{os.getpid()}"
    with open(tmp_path / "recv.out", "w+") as r_out, open(tmp_path / "recv.err", "w+") as r_err, \
            open(tmp_path / "pub.err", "w+") as p_err:
        receiver = spawn("summary", {"topic": topic, "reliable": "true", "max_messages": 1,
                                     "save_xyz": str(out_npy)}, stdout=r_out, stderr=r_err)
        publisher = spawn("publisher", {"topic": topic, "reliable": "true", "rate_hz": 2.0, "path": str(pcd),
                                        "frame_id": "kinect"}, stdout=subprocess.DEVNULL, stderr=p_err)
        try:
            rc = receiver.wait(timeout=90)
        except subprocess.TimeoutExpired:
            rc = None
        finally:
            stop(receiver)
            stop(publisher)
        r_out.seek(0), r_err.seek(0), p_err.seek(0)
        stdout, logs = r_out.read(), r_err.read() + "\n--- publisher ---\n" + p_err.read()
    assert rc == 0, f"receiver did not get a cloud within 90 s (rc={rc}):\n{logs[-3000:]}"

    ref = o3d.io.read_point_cloud(str(pcd), remove_nan_points=False, remove_infinite_points=False)
    ref_xyz = np.asarray(ref.points)
    got = np.load(out_npy)
    assert got.shape == (307200, 3) and got.dtype == np.float64
    np.testing.assert_array_equal(got, ref_xyz)  # NaN where the file has NaN, bit-equal elsewhere

    summary = json.loads([ln for ln in stdout.splitlines() if ln.startswith("{")][-1])
    assert (summary["width"], summary["height"], summary["points"]) == (640, 480, 307200)
    assert summary["finite"] == int(np.isfinite(ref_xyz).all(axis=1).sum())
    assert summary["frame_id"] == "kinect"
    np.testing.assert_allclose(summary["centroid"], np.nanmean(ref_xyz[np.isfinite(ref_xyz).all(1)], axis=0),
                               atol=1e-4)


def test_demo_cloud_script_exits_zero_with_the_summary(repo_root, data_dir):
    import open3d as o3d

    ref = np.asarray(o3d.io.read_point_cloud(str(data_dir / "kinect_seq_0.pcd"), remove_nan_points=False,
                                             remove_infinite_points=False).points)
    finite = int(np.isfinite(ref).all(axis=1).sum())
    proc = subprocess.run([sys.executable, str(repo_root / "tools" / "demo_cloud.py"), "--messages", "2",
                           "--timeout", "90"], capture_output=True, text=True, timeout=150, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    received = [ln for ln in proc.stdout.splitlines() if ln.startswith("[demo] received")]
    assert len(received) == 2 and f"{len(ref)} points, {finite} finite" in received[0]
