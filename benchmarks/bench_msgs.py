"""PointCloud2 -> finite (N, 3) float64 xyz for a 640x480 Kinect frame: rbot vs ros2_numpy vs plain numpy.

    .venv/bin/python benchmarks/bench_msgs.py [--repeat 60]

The message is built from the real scan kinect_seq_0.pcd (data/pcl, or $RBOT_DATA_DIR) as a Kinect driver would
publish it: organized 640x480, FLOAT32 x y z rgba, in two layouts: point_step 16 (x y z rgba packed) and
point_step 32 (PCL's PointXYZRGBA: x y z, 4 bytes padding, rgba at 16, padding to 32). Every contender must
produce the same thing, the finite points as a (M, 3) float64 array (checked before timing):

  rbot        rbot_msgs_py.pointcloud2.cloud_to_xyz(msg)  (zero-copy view, mask, one gather, one cast)
  ros2_numpy  ros2_numpy.point_cloud2.point_cloud2_to_array(msg)["xyz"] (0.0.5, installed --no-deps; it runs
              under numpy 2 but gives all points as float32 and assumes x y z at offset 0), then the same
              finite filter and cast a user would add: xyz[np.isfinite(xyz).all(1)].astype(float64)
  baseline    the straightforward per-field numpy code: np.frombuffer with the fields' dtype, column_stack of
              x, y, z as float64, np.isfinite(...).all(1), boolean index

Rounds interleave the contenders; median and p90 of time.perf_counter per call are printed in ms, with
ratio = peer median / rbot median (> 1: rbot is faster). The host is shared: the 1-min load is printed.
Target (issue 2): rbot <= 5 ms per frame and not slower than the peer.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from sensor_msgs.msg import PointField

from rbot_msgs_py.data import DataFileNotFoundError, data_file
from rbot_msgs_py.files import read_pcd
from rbot_msgs_py.pointcloud2 import cloud_to_xyz, create_cloud

KINECT = "kinect_seq_0.pcd"


def kinect_message(point_step: int):
    arr = read_pcd(data_file(KINECT))  # (480, 640): x y z float32, rgba uint32
    rgba_offset = 12 if point_step == 16 else 16
    fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
              PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
              PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
              PointField(name="rgba", offset=rgba_offset, datatype=PointField.FLOAT32, count=1)]
    pts = np.zeros(arr.shape, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("rgba", "f4")])
    for c in "xyz":
        pts[c] = arr[c]
    pts["rgba"] = arr["rgba"].view(np.float32)  # the packed colour bits, as drivers store them
    return create_cloud("camera_depth_optical_frame", fields, pts, stamp_ns=1, point_step=point_step)


def rbot(msg):
    return cloud_to_xyz(msg)[0]


def ros2_numpy_peer():
    try:
        from ros2_numpy.point_cloud2 import point_cloud2_to_array
    except Exception as exc:  # noqa: BLE001 - report why the peer is missing, keep benchmarking the rest
        print(f"ros2_numpy unavailable: {type(exc).__name__}: {exc}")
        return None

    def run(msg):
        xyz = point_cloud2_to_array(msg)["xyz"]
        return xyz[np.isfinite(xyz).all(axis=1)].astype(np.float64)
    return run


_DT = {PointField.FLOAT32: "f4", PointField.FLOAT64: "f8"}


def baseline(msg):
    dtype = np.dtype({"names": [f.name for f in msg.fields], "formats": [_DT[f.datatype] for f in msg.fields],
                      "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
    arr = np.frombuffer(msg.data, dtype=dtype)
    xyz = np.column_stack([arr["x"].astype(np.float64), arr["y"].astype(np.float64), arr["z"].astype(np.float64)])
    return xyz[np.isfinite(xyz).all(axis=1)]


def time_all(contenders: dict, msg, repeat: int) -> dict[str, np.ndarray]:
    for fn in contenders.values():  # warm-up
        fn(msg)
    times = {name: [] for name in contenders}
    for _ in range(repeat):
        for name, fn in contenders.items():
            t0 = time.perf_counter()
            fn(msg)
            times[name].append(time.perf_counter() - t0)
    return {name: np.array(t) * 1e3 for name, t in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=60)
    args = ap.parse_args()
    try:
        data_file(KINECT)
    except DataFileNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 1
    load = os.getloadavg()[0]
    print(f"PointCloud2 -> finite (N, 3) float64, 640x480 Kinect frame; {args.repeat} interleaved rounds; "
          f"1-min load {load:.2f} on {os.cpu_count()} cores")
    ok = True
    for step in (16, 32):
        msg = kinect_message(step)
        contenders = {"rbot": rbot}
        peer = ros2_numpy_peer()
        if peer is not None:
            contenders["ros2_numpy"] = peer
        contenders["baseline"] = baseline
        ref = rbot(msg)
        for name, fn in contenders.items():
            if not np.array_equal(fn(msg), ref):
                print(f"  {name} disagrees with rbot on point_step {step}", file=sys.stderr)
                return 1
        ms = time_all(contenders, msg, args.repeat)
        ours = float(np.median(ms["rbot"]))
        print(f"\npoint_step {step}: {msg.width}x{msg.height}, {ref.shape[0]} finite points, "
              f"{len(msg.data) / 1e6:.1f} MB")
        print(f"  {'':12s} {'median ms':>10s} {'p90 ms':>8s} {'ratio':>7s}")
        for name, t in ms.items():
            med, p90 = float(np.median(t)), float(np.percentile(t, 90))
            ratio = "" if name == "rbot" else f"{med / ours:6.2f}x"
            print(f"  {name:12s} {med:10.2f} {p90:8.2f} {ratio:>7s}")
        peer_best = min(float(np.median(t)) for n, t in ms.items() if n != "rbot")
        verdict = "meets" if ours <= 5.0 and ours <= peer_best else "MISSES"
        ok &= verdict == "meets"
        print(f"  target <= 5 ms and not slower than the peers: {verdict}")
    return 0 if ok else 2


if __name__ == "__main__":
    sys.exit(main())
