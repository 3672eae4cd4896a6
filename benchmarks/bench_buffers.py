"""What run_node's large-buffer policy costs a node that takes a stream of large messages (issue 21).

    .venv/bin/python benchmarks/bench_buffers.py [--frames 300] [--mb 3.69]

A raw take of one depth frame copies it twice: from Fast DDS's history into the rmw's serialized message, and
from that into a Python ``bytes``. Each policy of :func:`rbot_msgs_py.node_utils._set_large_buffer_policy` runs
in a process of its own (``mallopt`` is process-wide), doing those two copies per frame on a thread that is not
the main one (icp_node's scan thread, with its own malloc arena), with ``--work-mb`` of the frame's own arrays
(sampled points, matches) beside them:

- ``reuse_buffers_up_to=0`` (every node but icp_node): each buffer is a fresh mapping, faulted in and zeroed by
  the kernel, and returned when freed;
- ``reuse_buffers_up_to=SCAN_BUFFERS`` (icp_node): the heap keeps the pages for the next frame;
- glibc's own thresholds, for comparison (no setting at all): it raises its mapping threshold to the last large
  buffer freed and trims the heap at twice that, so the two copies alone keep their pages, but with the frame's
  own arrays beside them (``--work-mb``, 1 MB by default) the heap is trimmed and faulted in again every frame.

Printed per policy: CPU ms per frame (the thread's own), minor page faults per frame, and the process's private
RSS at the end, which is what the reuse costs in memory. The floor is the same two copies into buffers made once.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, threading, time
import numpy as np
from rbot_msgs_py.node_utils import _set_large_buffer_policy
policy, frames, size, work = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
if policy not in ("floor", "glibc"):
    _set_large_buffer_policy(int(policy))
src = np.random.default_rng(0).integers(0, 255, size, dtype=np.uint8)  # the frame in DDS's history
out = {}
def run():
    a, b, c = np.empty(size, np.uint8), np.empty(size, np.uint8), np.empty(work, np.uint8)
    for rep in range(2):  # the first pass sets the heap's high-water mark
        t, f = time.thread_time(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(frames):
            if policy == "floor":
                a[:] = src
                b[:] = a
                c[::4096] = 1
            else:
                serialized = src.copy()  # the rmw's serialized message
                taken = bytes(serialized)  # rclpy's bytes
                arrays = np.empty(work, np.uint8)  # the frame's own arrays beside them
                arrays[::4096] = 1
                del serialized, taken, arrays
        out["ms"] = (time.thread_time() - t) / frames * 1e3
        out["faults"] = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f) / frames
th = threading.Thread(target=run)
th.start(); th.join()
with open("/proc/self/status") as fh:
    out["rss_mb"] = next(int(l.split()[1]) for l in fh if l.startswith("RssAnon:")) / 1024
print(json.dumps(out))
"""


def measure(policy: str, frames: int, size: int, work: int) -> dict:
    res = subprocess.run([sys.executable, "-c", CHILD, policy, str(frames), str(size), str(work)], capture_output=True,
                         text=True, check=True, timeout=600)
    return json.loads(res.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--mb", type=float, default=640 * 480 * 12 / 1e6, help="frame size (default: VGA xyz float32)")
    ap.add_argument("--work-mb", type=float, default=1.0, help="the frame's own arrays beside the copies (0: none)")
    args = ap.parse_args(argv)
    from rbot_registration.nodes.icp_node import SCAN_BUFFERS

    size = int(args.mb * 1e6)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[0]
    print(f"two copies of a {size / 1e6:.2f} MB frame and {args.work_mb:g} MB of its own arrays, {args.frames} frames, "
          f"on a second thread (load {load})")
    rows = [("floor: buffers made once", "floor"), ("glibc's own thresholds (no mallopt)", "glibc"),
            ("reuse_buffers_up_to=0", "0"),
            (f"reuse_buffers_up_to={SCAN_BUFFERS} (icp_node)", str(SCAN_BUFFERS))]
    figures = {}
    for label, policy in rows:
        figures[policy] = r = measure(policy, args.frames, size, int(args.work_mb * 1e6))
        print(f"  {label:<42} {r['ms']:6.2f} ms/frame  {r['faults']:7.1f} page faults/frame  "
              f"private RSS at the end {r['rss_mb']:6.1f} MB")
    print(f"  icp_node's policy / returning every buffer: {figures[str(SCAN_BUFFERS)]['ms'] / figures['0']['ms']:.2f}x "
          "the CPU per frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
