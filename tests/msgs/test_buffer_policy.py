"""run_node's large-buffer policy (rbot_msgs_py.node_utils._set_large_buffer_policy), by what the kernel sees: the
minor page faults of taking 3.7 MB frames one after another on a second thread, as icp_node's scan thread does
(the raw take's two copies, and 1 MB of the frame's own arrays beside them). Returned buffers are fresh mappings
every frame (about one fault per 4 KiB page); reused ones are faulted in once. With no setting at all, glibc's own
heuristic (a threshold raised to the last large buffer freed, and a trim at twice that) faults them in again
too: that case is here so that the reuse test is seen to be able to fail. Each case runs in a process of its own,
since mallopt is process-wide. The suite runs on Linux with glibc (Jazzy's platforms); where the C library is
another, the policy is a no-op by design and these tests fail, which is what icp_node would then pay.
"""
from __future__ import annotations

import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, threading
import numpy as np
from rbot_msgs_py.node_utils import _set_large_buffer_policy
if sys.argv[1] != "none":
    _set_large_buffer_policy(int(sys.argv[1]))
src = np.ones(3_686_400, np.uint8)
out = []
def take_frames():
    for frame in range(12):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        serialized = src.copy()  # a raw take's two copies: the rmw's buffer, then Python's bytes
        taken = bytes(serialized)
        work = np.empty(1_000_000, np.uint8)  # the frame's own arrays (sampled points, matches)
        work[::4096] = 1
        out.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        del serialized, taken, work
t = threading.Thread(target=take_frames)
t.start(); t.join()
print(json.dumps(out))
"""
PAGES = 3_686_400 // 4096  # pages of one copy


def _faults(reuse_up_to: int | str) -> list[int]:
    res = subprocess.run([sys.executable, "-c", CHILD, str(reuse_up_to)], capture_output=True, text=True,
                         timeout=120, check=True)
    return json.loads(res.stdout)


def test_returned_buffers_are_faulted_in_again_for_every_frame():
    faults = _faults(0)
    assert min(faults[2:]) >= PAGES, faults  # at least one copy's pages each frame, after the first two


def test_without_a_setting_glibc_faults_the_frames_in_again():
    faults = _faults("none")
    assert min(faults[2:]) >= PAGES, faults


def test_reused_buffers_are_faulted_in_once():
    from rbot_registration.nodes.icp_node import SCAN_BUFFERS

    faults = _faults(SCAN_BUFFERS)
    assert faults[0] >= PAGES, faults  # the first frame maps the heap's pages
    assert max(faults[2:]) < PAGES // 20, faults  # then the frames reuse them
