"""The registration and bag parts of bench_scaling.py (see its docstring): each returns a list of Curves.

icp: one point-to-plane registration (kd-tree, normals k = 20, 10 fixed iterations, 5 cm correspondences, 2
threads) of kinect_seq_1 onto kinect_seq_0 (271k finite points each), both resampled to n points in scan order
(a subset below 271k; above it every point plus jittered copies, 0.5 mm), for rbot, Open3D and small_gicp; each
run in a process of its own, which reports its peak RSS (ru_maxrss: loading the scan, the library and the ICP;
the loading is the same for all three).  Plots: scaling_icp.png, scaling_icp_memory.png.  The memory part also
prints, side by side for the three: the ICP's own increment on the Kinect pair (every finite point of both
scans; the process's peak RSS minus its RSS just before the registration, after loading, importing and a small
warm-up run), and the RSS of a process that only imports numpy, numpy and numba, our ICP module, that and one
compiled call (numba's runtime, loaded from its cache), open3d and small_gicp: what numba costs on its own, which
rbot pays and the peers do not (the rest of rbot's figure is ours).

paired: one Kabsch problem of n fiducials (3 to 10k), rbot's register_paired against scipy's
Rotation.align_vectors on the centred points (the same rotation; align_vectors gives no translation, FRE or
residuals).  Plot: scaling_paired.png.

bag: reading every message (raw bytes) of a generated mcap bag of 1 MB to 1 GB (16 KB std_msgs/String messages),
for rbot's open_bag, the mcap library's reader and rosbags' AnyReader, as MB/s.  Plot: scaling_bag.png.
"""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
from scaling_curves import Curve, time_us

REPO = pathlib.Path(__file__).resolve().parents[1]
ICP_SIZES = (10_000, 30_000, 100_000, 300_000, 1_000_000)
PAIRED_SIZES = (3, 10, 30, 100, 1000, 10_000)
BAG_MB = (1, 10, 100, 1000)
LIB = "numpy + rbot_registration.icp"  # the import-only process the first compiled call is measured against

_ICP_CHILD = r"""
import json, os, resource, sys, time
import numpy as np
who, n = sys.argv[1], int(sys.argv[2])
def rss_now():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
from rbot_msgs_py.data import data_file
from rbot_msgs_py.files import read_points, structured_to_xyz
def cloud(name, seed):
    xyz = structured_to_xyz(read_points(data_file(name)))[0]
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    rng = np.random.default_rng(seed)
    if n == 0:  # the Kinect pair as it is
        return xyz
    if n <= len(xyz):
        idx = np.sort(rng.choice(len(xyz), n, replace=False))
        return xyz[idx]
    idx = np.sort(np.concatenate([np.arange(len(xyz)), rng.integers(0, len(xyz), n - len(xyz))]))
    return xyz[idx] + rng.normal(0, 0.0005, (n, 3))  # scan order kept; the copies jittered
src, tgt = cloud("kinect_seq_1.pcd", 1), cloud("kinect_seq_0.pcd", 0)
if who == "rbot":
    from rbot_registration.icp import IcpSettings, icp, prepare_target
    s = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05, max_iterations=10, tolerance=0.0,
                    transform_epsilon=0.0, normal_k=20)
    prepare_target(tgt[:2000], settings=s); icp(src[:2000], prepare_target(tgt[:2000], settings=s), s)  # warm
    run = lambda: icp(src, prepare_target(tgt, settings=s), s)
elif who == "open3d":
    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    reg = o3d.pipelines.registration
    def run():
        t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
        s_ = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
        return reg.registration_icp(s_, t, 0.05, np.eye(4), reg.TransformationEstimationPointToPlane(),
                                    reg.ICPConvergenceCriteria(1e-30, 1e-30, 10))
else:
    import small_gicp
    def run():
        t, s_ = small_gicp.PointCloud(tgt), small_gicp.PointCloud(src)
        tree = small_gicp.KdTree(t, num_threads=2)
        small_gicp.estimate_normals(t, tree, num_neighbors=20, num_threads=2)
        return small_gicp.align(t, s_, tree, registration_type="PLANE_ICP", max_correspondence_distance=0.05,
                                num_threads=2, max_iterations=10, rotation_epsilon=0.0, translation_epsilon=0.0)
base = rss_now()
t0 = time.perf_counter(); run(); dt = time.perf_counter() - t0
print(json.dumps({"s": dt, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "base_mb": base}))
"""


def icp_scaling(repeat: int = 3, sizes: tuple[int, ...] = ICP_SIZES) -> list[Curve]:
    """ICP time (s) and added peak RSS (MB) against points, each run in a fresh process (module docstring)."""
    env = {"OMP_NUM_THREADS": "2", "NUMBA_NUM_THREADS": "2", "OMP_WAIT_POLICY": "PASSIVE"}
    import os

    env = {**os.environ, **env}
    time_c = {w: Curve(w, [], [], unit="s", xunit="point", ours=w == "rbot", group="icp")
              for w in ("rbot", "open3d", "small_gicp")}
    mem_c = {w: Curve(f"{w} process peak RSS", [], [], unit="MB", xunit="point", ours=w == "rbot", group="memory")
             for w in time_c}
    for n in sizes:
        for who in time_c:
            runs = []
            for _ in range(max(1, min(repeat, 3))):
                out = subprocess.run([sys.executable, "-c", _ICP_CHILD, who, str(n)], capture_output=True, text=True,
                                     env=env, timeout=600, check=True)
                runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
            time_c[who].x.append(n)
            time_c[who].y.append(min(r["s"] for r in runs))
            mem_c[who].x.append(n)
            mem_c[who].y.append(min(r["rss_mb"] for r in runs))
    return list(time_c.values()), list(mem_c.values())


def icp_time(repeat: int) -> list[Curve]:
    times, mems = icp_scaling(repeat)
    icp_time.memory = mems  # the memory curves of the same runs, for icp_memory
    return times


def icp_memory(repeat: int) -> list[Curve]:
    curves = getattr(icp_time, "memory", None) or icp_scaling(repeat)[1]
    _memory_notes(repeat)
    return curves


_IMPORT_CHILD = r"""
import resource, sys
for name in sys.argv[1:]:
    if name == "first-call":  # numba's runtime: one compiled loop loaded from the cache and run
        import numpy as np
        from rbot_registration import _kernels
        _kernels.transform_points(np.zeros((1, 3)), np.eye(4), np.empty((1, 3)))
    else:
        __import__(name)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def _memory_notes(repeat: int) -> None:
    """The Kinect pair's ICP increment for the three, and what importing numba costs on its own (module doc)."""
    import os

    env = {**os.environ, "OMP_NUM_THREADS": "2", "NUMBA_NUM_THREADS": "2", "OMP_WAIT_POLICY": "PASSIVE"}
    parts = []
    for who in ("rbot", "open3d", "small_gicp"):
        runs = [json.loads(subprocess.run([sys.executable, "-c", _ICP_CHILD, who, "0"], capture_output=True,
                                          text=True, env=env, timeout=600, check=True).stdout.strip().splitlines()[-1])
                for _ in range(max(1, min(repeat, 3)))]
        best = min(runs, key=lambda r: r["rss_mb"] - r["base_mb"])
        parts.append(f"{who} +{best['rss_mb'] - best['base_mb']:.0f} MB (peak {best['rss_mb']:.0f} MB)")
    print("  ICP's own increment on the Kinect pair (271k points each, peak minus the RSS just before): "
          + "; ".join(parts))
    sizes = {}
    for label, mods in (("numpy", ["numpy"]), ("numpy + numba", ["numpy", "numba"]),
                        ("numpy + rbot_registration.icp", ["numpy", "rbot_registration.icp"]),
                        ("that + one compiled call", ["numpy", "rbot_registration.icp", "first-call"]),
                        ("numpy + open3d", ["numpy", "open3d"]), ("numpy + small_gicp", ["numpy", "small_gicp"])):
        out = subprocess.run([sys.executable, "-c", _IMPORT_CHILD, *mods], capture_output=True, text=True, env=env,
                             timeout=120, check=True)
        sizes[label] = float(out.stdout.strip().splitlines()[-1])
    print("  peak RSS of a process that only imports: " + "; ".join(f"{k} {v:.0f} MB" for k, v in sizes.items()))
    print(f"  a bare import numba costs {sizes['numpy + numba'] - sizes['numpy']:.0f} MB, and numba's runtime (the "
          f"first compiled call, loaded from the cache) {sizes['that + one compiled call'] - sizes[LIB]:.0f} MB more: "
          "rbot pays both, the peers neither (they pay their own import: "
          f"open3d {sizes['numpy + open3d'] - sizes['numpy']:.0f} MB, "
          f"small_gicp {sizes['numpy + small_gicp'] - sizes['numpy']:.0f} MB)")



def paired_scaling(repeat: int = 7, sizes: tuple[int, ...] = PAIRED_SIZES) -> list[Curve]:
    """One Kabsch problem (µs) against the number of fiducials: rbot register_paired vs scipy align_vectors."""
    from scipy.spatial.transform import Rotation

    from rbot_registration.paired import register_paired

    ours = Curve("rbot register_paired", [], [], xunit="fiducial", group="paired")
    peer = Curve("scipy align_vectors", [], [], xunit="fiducial", ours=False, group="paired")
    for n in sizes:
        rng = np.random.default_rng(n)
        model = rng.uniform(-0.1, 0.1, (n, 3))
        measured = Rotation.random(random_state=n).apply(model) + rng.normal(0, 2.5e-4, (n, 3))

        def scipy_kabsch(model=model, measured=measured):
            mc, qc = model.mean(axis=0), measured.mean(axis=0)
            return Rotation.align_vectors(model - mc, measured - qc)

        for c, fn in ((ours, lambda: register_paired(model, measured)), (peer, scipy_kabsch)):
            c.x.append(n)
            c.y.append(time_us(fn, repeat))
    return [ours, peer]


def _bag(path: pathlib.Path, mb: int) -> None:
    from bench_bags import synthetic_bag
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    data = serialize_message(String(data="x" * (16 * 1024 - 16)))
    synthetic_bag(path, "/blob", "std_msgs/msg/String", [data] * max(1, mb * 1024 * 1024 // len(data)), 1000.0)


def _readers(bag: pathlib.Path) -> dict:
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from rbot_bag.storage import open_bag

    def ours():
        with open_bag(bag) as contents:
            return sum(len(m.data) for m in contents.messages())

    def mcap_lib():
        with open(next(bag.glob("*.mcap")), "rb") as fh:
            return sum(len(m.data) for _s, _c, m in make_reader(fh).iter_messages(log_time_order=True))

    def rosbags():
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            return sum(len(raw) for _c, _t, raw in reader.messages())

    return {"rbot open_bag": ours, "mcap library": mcap_lib, "rosbags AnyReader": rosbags}


def bag_scaling(repeat: int = 3, sizes: tuple[int, ...] = BAG_MB) -> list[Curve]:
    """Read throughput (MB/s) against bag size for rbot, the mcap library and rosbags (module docstring)."""
    curves = {}
    with tempfile.TemporaryDirectory(prefix="rbot-scaling-") as tmp:
        for mb in sizes:
            bag = pathlib.Path(tmp) / f"bag{mb}"
            _bag(bag, mb)
            size_mb = sum(f.stat().st_size for f in bag.glob("*.mcap")) / 2**20
            for name, fn in _readers(bag).items():
                c = curves.setdefault(name, Curve(name, [], [], unit="MB/s", xunit="MB", ours=name.startswith("rbot"),
                                                  group="bag", higher_is_better=True))
                best = min(_seconds(fn) for _ in range(max(1, min(repeat, 3))))
                c.x.append(size_mb)
                c.y.append(size_mb / best)
            for f in bag.glob("*"):
                f.unlink()
    return list(curves.values())


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t
