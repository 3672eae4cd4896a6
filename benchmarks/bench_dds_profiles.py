"""What each Fast DDS setup costs the large-data case (docs/dds.md): rbot-sim's 1 kHz JointStates and 10 Hz full
640x480 clouds (~5 MB each) recorded by ``rbot-bag record`` in another process, once per profile, both processes
with the same profile:

- ``shipped``: rbot's profile (rbot_msgs_py/config/fastdds_rbot.xml: UDPv4 only, 4 MiB socket buffers);
- ``udp-kernel-buffers``: the same with the kernel's default 212 KiB buffers (a host where net.core.rmem_max was
  not raised);
- ``large-data``: rbot_bag's shared-memory profile (64 MiB segment + UDPv4), the fastest, and the one exposed to
  the shared-memory wedge after a peer's SIGKILL (eProsima/Fast-DDS#5469).

    python benchmarks/bench_dds_profiles.py [--seconds 15] [--only shipped,large-data]

Each line gives drops per topic (published minus recorded, from the simulator's truth), the JointStates' delivery
latency p50 / p99 / max, and the rate the clouds really went out at (a reliable writer blocked by slow delivery
sends fewer). The load average is printed beside each run; compare runs of one invocation only.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_bags  # noqa: E402  (beside this file)

import rbot_bag  # noqa: E402
from rbot_msgs_py.dds_defaults import shipped_profile  # noqa: E402


def _kernel_buffers_profile(tmp: pathlib.Path) -> pathlib.Path:
    text = shipped_profile().read_text().replace("<sendBufferSize>4194304", "<sendBufferSize>212992")
    path = tmp / "udp_kernel_buffers.xml"
    path.write_text(text.replace("<receiveBufferSize>4194304", "<receiveBufferSize>212992"))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds recorded per profile (default 10)")
    ap.add_argument("--only", default="shipped,udp-kernel-buffers,large-data")
    args = ap.parse_args()
    os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # LOCALHOST would put shared memory back (docs/dds.md)
    with tempfile.TemporaryDirectory(prefix="bench_dds_") as d:
        tmp = pathlib.Path(d)
        profiles = {"shipped": shipped_profile(), "udp-kernel-buffers": _kernel_buffers_profile(tmp),
                    "large-data": rbot_bag.LARGE_DATA_PROFILE}
        original = rbot_bag.LARGE_DATA_PROFILE
        for name in args.only.split(","):
            print(f"== {name}: {profiles[name]} ({bench_bags.load()})", flush=True)
            rbot_bag.LARGE_DATA_PROFILE = profiles[name]  # bench_record loads this profile into both processes
            try:
                (tmp / name).mkdir()
                bench_bags.bench_record(tmp / name, args.seconds)
            finally:
                rbot_bag.LARGE_DATA_PROFILE = original
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
