#!/usr/bin/env python3
"""Live demo of the message layer: a node publishes a real Kinect scan as PointCloud2, another summarises it.

Runs ``cloud_publisher_node`` and ``cloud_summary_node`` as two separate processes over real DDS (this host only,
its own ROS_DOMAIN_ID unless one is set), waits until the receiver has summarised a few clouds, prints what the
receiver got, and exits 0 (1 if nothing arrived within the timeout).

    python tools/demo_cloud.py [--path FILE.pcd] [--messages 3] [--timeout 30]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

from rbot_sim.demo_nodes import spawn, stop

REPO = pathlib.Path(__file__).resolve().parents[1]


def _text(f) -> str:
    f.seek(0)
    return f.read()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--path", default="", help="point file to publish (default: kinect_seq_0.pcd from the data folder)")
    ap.add_argument("--messages", type=int, default=3, help="clouds the receiver summarises before stopping")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for them")
    opts = ap.parse_args()

    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    # Reliable QoS: a 640x480 frame is 4.9 MB, and over best-effort UDP on a loaded host most fragmented
    # samples are dropped (the nodes' default is the sensor-data QoS, as a real driver would use).
    pub_params = {"rate_hz": 2.0, "topic": "demo_cloud", "reliable": "true"}
    if opts.path:
        pub_params["path"] = str(pathlib.Path(opts.path).resolve())
    print(f"[demo] ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}: publishing "
          f"{opts.path or 'kinect_seq_0.pcd'} on /demo_cloud at 2 Hz; the receiver summarises {opts.messages}",
          flush=True)

    with tempfile.TemporaryFile("w+") as s_out, tempfile.TemporaryFile("w+") as s_err, \
            tempfile.TemporaryFile("w+") as p_err:
        summary = spawn("summary", {"topic": "demo_cloud", "max_messages": opts.messages, "reliable": "true"},
                        env=env, stdout=s_out, stderr=s_err, cwd=str(REPO))
        publisher = spawn("publisher", pub_params, env=env, stdout=subprocess.DEVNULL, stderr=p_err, cwd=str(REPO))
        try:
            summary.wait(timeout=opts.timeout)
        except subprocess.TimeoutExpired:
            print(f"[demo] fewer than {opts.messages} clouds within {opts.timeout:.0f} s", file=sys.stderr)
        finally:
            stop(summary)
            stop(publisher)
        summary_out, summary_err, publisher_err = _text(s_out), _text(s_err), _text(p_err)

    got = [json.loads(line) for line in (summary_out or "").splitlines() if line.startswith("{")]
    for s in got:
        print(f"[demo] received {s['width']}x{s['height']} cloud in {s['frame_id']!r}: {s['points']} points, "
              f"{s['finite']} finite; bounds {s.get('min')} .. {s.get('max')} m; centroid {s.get('centroid')} m")
    if len(got) < opts.messages:
        print("[demo] FAILED. receiver stderr:\n" + summary_err[-2000:] + "\npublisher stderr:\n"
              + publisher_err[-2000:], file=sys.stderr)
        return 1
    print(f"[demo] ok: {len(got)} clouds went publisher -> DDS -> receiver")
    return 0


if __name__ == "__main__":
    sys.exit(main())
