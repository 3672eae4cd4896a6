"""Registration speed against Open3D and small_gicp, run in the same process, at equal accuracy.

    .venv/bin/python benchmarks/bench_registration.py [--repeats 3] [--threads N] [--skip-full] [--skip-memory]
    .venv/bin/python benchmarks/bench_registration.py --only-memory

1. ICP on the Kinect pair kinect_seq_0 -> kinect_seq_1 (~271k finite points each; NaN rows dropped first),
   ours against Open3D's ``registration_icp`` and small_gicp's ``align`` (``ICP`` / ``PLANE_ICP``),
   point-to-plane and point-to-point, at full resolution and at 1 cm voxels. Start: identity; correspondences
   gated at 5 cm; the same thread count for all three (``--threads``, default: every core; numba's and
   Open3D's OpenMP pools and small_gicp's ``num_threads``), idle OpenMP workers sleeping
   (``OMP_WAIT_POLICY=PASSIVE``: three pools and the machine's other jobs share the cores).
   - **The same inputs.** All three get the same points: at 1 cm, the voxel centroids of
     ``rbot_registration.preprocess.voxel_downsample`` (the downsampling is timed in its own row, ours
     against Open3D's ``voxel_down_sample`` and small_gicp's ``voxelgrid_sampling``). Ours and Open3D get the
     same target normals (ours, k = 30 PCA); small_gicp cannot take given normals (``PointCloud.normals()``
     is a copy), so it estimates its own (``estimate_normals``, k = 30: the same PCA, the normals agree to
     |cos| > 0.99999). Normal estimation is timed in its own row and is in no ICP time.
   - **What each ICP time includes.** Ours: ``prepare_target`` (copy, normalise the normals, kd-tree) +
     ``icp`` (which also forms the Hessian, covariance and degeneracy report at the solution). Open3D: the two
     ``PointCloud``s from numpy (+ normals) + ``registration_icp`` (its kd-tree is built inside). small_gicp:
     the source ``PointCloud`` from numpy (point-to-point: the target's too) + its ``KdTree`` + ``align``
     (Levenberg–Marquardt, as its Python ``align`` runs it).
   - **Two regimes.** "fixed": exactly N iterations for all (stopping off), the per-iteration cost.
     "converged": each library run to tight convergence with its own stopping rule (ours: update twist norm
     below 1e-7 rad / m; small_gicp: rotation and translation update below 1e-7; Open3D: relative fitness and
     RMSE change below 1e-9), at most 200 iterations. The time is each one's time to get there, and the row
     says whether the answers are at equal accuracy: within 0.01 deg and 0.1 mm of a tightly converged
     Open3D reference (1e-14, up to 500 iterations at 1 cm, 300 at full resolution) and of each other.
   - **small_gicp's point-to-plane is a different cost.** Its ``PointToPlaneICPFactor`` minimises
     ``Σ |n ∘ (q - T p)|²`` with an element-wise product (``plane_icp_factor.hpp``: ``err = normal.array() *
     residual.array()``), not ``Σ (n · (T p - q))²``; so it lands at another minimum (about 0.1 deg and 2 mm
     from ours and Open3D's on this pair), and equal accuracy cannot be reached. The row says so and gives
     its time to its own converged answer.
   - Best of ``--repeats`` runs, the three interleaved so that all see the same machine load.
   - Warm-up, stated: with numba installed, ours runs per-point loops compiled by numba and cached on disk
     (``python -m rbot_registration.warmup`` fills that cache at setup). Before anything is timed,
     :func:`_warm_up` runs both methods once, untimed, which loads them (a one-off per process, like
     importing a library); Open3D's and small_gicp's code is compiled ahead of time.
2. Peak memory (``ru_maxrss``, read as ``VmHWM``): each library's full-resolution point-to-plane ICP
   (downsampling and normals excluded, as above) in a fresh process of its own that imports only that
   library; printed as the peak of that process and its growth over the peak after loading the data.
3. Paired registration: 100,000 six-point problems, batched ``kabsch_batched`` / ``horn_batched`` against a
   per-problem loop of ``scipy.spatial.transform.Rotation.align_vectors`` on centred points.
4. Accuracy (``registration_accuracy.py``, same peers): truth errors p50 / p95 on the simulated depth bag and
   ``--accuracy-frames`` rendered viewpoints for each of ours (unweighted, ``noise_model="kinect_v1"``), Open3D
   (point-to-plane, GICP) and small_gicp (PLANE_ICP, GICP), the covariance's coverage with its binomial
   interval, cycle and forward/backward errors on the real Kinect sequence, each with met / NOT met against the
   best peer.

Ratios are ours / peer time: < 1 means we are faster.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time


def _threads_from_argv(argv) -> int:
    for i, a in enumerate(argv):
        if a == "--threads" and i + 1 < len(argv):
            return int(argv[i + 1])
        if a.startswith("--threads="):
            return int(a.split("=", 1)[1])
    return os.cpu_count() or 1


# Thread pools are sized when the libraries load: set them before any import. Open3D bundles a TBB older than
# numba accepts, so numba would try it first, warn, and fall back to OpenMP.
THREADS = _threads_from_argv(sys.argv)
os.environ["OMP_NUM_THREADS"] = os.environ["NUMBA_NUM_THREADS"] = str(THREADS)
# Idle OpenMP workers sleep instead of spinning: three libraries' pools share the cores (and, on a shared
# machine, other people's jobs), and a spinning pool steals them from the next library's parallel loop.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from rbot_msgs_py.data import data_file  # noqa: E402
from rbot_msgs_py.files import read_points, structured_to_xyz  # noqa: E402

MAX_DIST = 0.05
N_FIXED = 30
EQUAL_DEG, EQUAL_MM = 0.01, 0.1
SG_TYPE = {"point_to_plane": "PLANE_ICP", "point_to_point": "ICP"}


def _diff(A, B):
    """(degrees, millimetres) between two transforms."""
    D = np.linalg.inv(A) @ B
    return math.degrees(Rotation.from_matrix(D[:3, :3]).magnitude()), 1000 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def _equal(d) -> bool:
    return d[0] <= EQUAL_DEG and d[1] <= EQUAL_MM


def _best(fn, repeats):
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _load(name):
    return structured_to_xyz(read_points(data_file(f"{name}.pcd")))[0]


def _peak_mb() -> float:
    """This process's peak RSS in MB: ``VmHWM`` (the ``ru_maxrss`` of its own address space; ``getrusage`` in a
    child of a big process also counts the pages it shared with the parent at ``fork``), else ``ru_maxrss``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --------------------------------------------------------------------------------------------------- the three
def _ours(source, target, normals, method, regime):
    from rbot_registration.icp import IcpSettings, icp, prepare_target

    if regime == "fixed":
        settings = IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=N_FIXED,
                               tolerance=0.0, transform_epsilon=0.0)
    else:
        settings = IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=200,
                               tolerance=0.0, transform_epsilon=1e-7)

    def run():
        res = icp(source, prepare_target(target, normals, settings), settings)
        return res.T_target_source, f"{res.iterations} it ({res.stop_reason})"
    return run


def _open3d(source, target, normals, method, regime, reference_iterations=500):
    import open3d as o3d

    reg = o3d.pipelines.registration
    est = reg.TransformationEstimationPointToPlane() if method == "point_to_plane" \
        else reg.TransformationEstimationPointToPoint()
    criteria = {"fixed": reg.ICPConvergenceCriteria(0.0, 0.0, N_FIXED),
                "converged": reg.ICPConvergenceCriteria(1e-9, 1e-9, 200),
                "reference": reg.ICPConvergenceCriteria(1e-14, 1e-14, reference_iterations)}[regime]

    def run():
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
        if normals is not None:
            tgt.normals = o3d.utility.Vector3dVector(normals)
        res = reg.registration_icp(src, tgt, MAX_DIST, np.eye(4), est, criteria)
        return np.asarray(res.transformation), "its own stopping rule"
    return run


def _small_gicp(source, target_cloud, method, regime):
    """``target_cloud``: the target as a small_gicp.PointCloud (with its normals for point-to-plane) or, for
    point-to-point, the (M, 3) array (then its PointCloud is made in the timed stage)."""
    import small_gicp as sg

    eps = 0.0 if regime == "fixed" else 1e-7
    iterations = N_FIXED if regime == "fixed" else 200

    def run():
        tgt = target_cloud if isinstance(target_cloud, sg.PointCloud) else sg.PointCloud(target_cloud)
        tree = sg.KdTree(tgt, num_threads=THREADS)
        res = sg.align(tgt, sg.PointCloud(source), tree, registration_type=SG_TYPE[method],
                       max_correspondence_distance=MAX_DIST, num_threads=THREADS, max_iterations=iterations,
                       rotation_epsilon=eps, translation_epsilon=eps)
        return np.asarray(res.T_target_source), f"{res.iterations} it (converged={res.converged})"
    return run


def _sg_target_with_normals(target):
    import small_gicp as sg

    cloud = sg.PointCloud(target)
    sg.estimate_normals(cloud, sg.KdTree(cloud, num_threads=THREADS), num_neighbors=30, num_threads=THREADS)
    return cloud


# --------------------------------------------------------------------------------------------------- ICP rows
def bench_icp(source, target, voxel, repeats, rows):
    from rbot_registration.normals import estimate_normals
    from rbot_registration.preprocess import voxel_downsample

    if voxel:
        source, target = voxel_downsample(source, voxel), voxel_downsample(target, voxel)
    normals = estimate_normals(target, k=30)
    label = "1 cm voxels" if voxel else "full resolution"
    for method in ("point_to_plane", "point_to_point"):
        plane = method == "point_to_plane"
        nrm = normals if plane else None
        sg_target = _sg_target_with_normals(target) if plane else target
        ref, _ = _open3d(source, target, nrm, method, "reference", 500 if voxel else 300)()
        for regime in ("fixed", "converged"):
            fns = {"ours": _ours(source, target, nrm, method, regime),
                   "Open3D": _open3d(source, target, nrm, method, regime),
                   "small_gicp": _small_gicp(source, sg_target, method, regime)}
            times, outs = {k: math.inf for k in fns}, {}
            for _ in range(repeats):  # interleaved
                for name, fn in fns.items():
                    t, outs[name] = _best(fn, 1)
                    times[name] = min(times[name], t)
            name = f"ICP {method} {label} {regime if regime == 'converged' else f'fixed {N_FIXED} it'}"
            _icp_rows(name, times, outs, ref, regime, plane, source.shape[0], rows)


def _icp_rows(name, times, outs, ref, regime, plane, n_points, rows):
    T = {k: v[0] for k, v in outs.items()}
    to_ref = {k: _diff(T[k], ref) for k in T}
    acc = "; ".join(f"{k} {d[0]:.4f} deg {d[1]:.3f} mm" for k, d in to_ref.items())
    info = "; ".join(f"{k} {v[1]}" for k, v in outs.items())
    for peer in ("Open3D", "small_gicp"):
        pair = _diff(T["ours"], T[peer])
        if regime == "fixed":
            verdict = "per-iteration cost (same iteration count)"
        elif _equal(pair) and _equal(to_ref["ours"]) and _equal(to_ref[peer]):
            verdict = "EQUAL ACCURACY"
        elif peer == "small_gicp" and plane:
            verdict = "NOT equal accuracy: small_gicp minimises another point-to-plane cost (module docstring)"
        else:
            verdict = "NOT equal accuracy"
        rows.append((f"{name} vs {peer}", times["ours"], times[peer],
                     f"{verdict}; ours-vs-{peer} {pair[0]:.4f} deg {pair[1]:.3f} mm; to reference: {acc}; "
                     f"{info}; {n_points} pts"))
        _print_row(rows[-1])


def bench_preprocessing(target, repeats, rows):
    """Voxel downsampling (1 cm) and normals (k = 30) of the full-resolution target: each library's own."""
    import open3d as o3d
    import small_gicp as sg

    from rbot_registration.normals import estimate_normals
    from rbot_registration.preprocess import voxel_downsample

    def o3d_cloud():
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))

    def o3d_normals():
        pcd = o3d_cloud()
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        return pcd

    def sg_normals():
        cloud = sg.PointCloud(target)
        sg.estimate_normals(cloud, sg.KdTree(cloud, num_threads=THREADS), num_neighbors=30, num_threads=THREADS)
        return cloud

    jobs = [("voxel downsampling 1 cm, full-resolution target", lambda: voxel_downsample(target, 0.01),
             {"Open3D": lambda: o3d_cloud().voxel_down_sample(0.01),
              "small_gicp": lambda: sg.voxelgrid_sampling(sg.PointCloud(target), 0.01, num_threads=THREADS)}),
            ("normals k=30 (kd-tree included), full-resolution target", lambda: estimate_normals(target, k=30),
             {"Open3D": o3d_normals, "small_gicp": sg_normals})]
    for name, ours, peers in jobs:
        t_ours, _ = _best(ours, repeats)
        for peer, fn in peers.items():
            t_peer, _ = _best(fn, repeats)
            rows.append((f"{name} vs {peer}", t_ours, t_peer, f"{target.shape[0]} pts; not in the ICP times"))
            _print_row(rows[-1])


def _warm_up(source, target):
    """Load ours' numba-compiled loops (see the module docstring): one untimed run of each method."""
    from rbot_registration.icp import IcpSettings, icp, prepare_target
    from rbot_registration.preprocess import voxel_downsample

    s, t = voxel_downsample(source, 0.01), voxel_downsample(target, 0.01)
    for method in ("point_to_plane", "point_to_point"):
        settings = IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=30,
                               tolerance=0.0, transform_epsilon=0.0)
        icp(s, prepare_target(t, None, settings), settings)


# --------------------------------------------------------------------------------------------------- memory
def _child(lib: str) -> int:
    """One full-resolution point-to-plane ICP by ``lib`` in this fresh process; prints its peak RSS (JSON)."""
    source, target = _load("kinect_seq_0"), _load("kinect_seq_1")
    if lib == "ours":
        from rbot_registration.normals import estimate_normals
        normals = estimate_normals(target, k=30)
        _warm_up(source[:20000], target[:20000])
        before = _peak_mb()
        _ours(source, target, normals, "point_to_plane", "converged")()
    elif lib == "Open3D":
        import open3d as o3d
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        normals = np.asarray(pcd.normals).copy()
        del pcd
        before = _peak_mb()
        _open3d(source, target, normals, "point_to_plane", "converged")()
    else:
        cloud = _sg_target_with_normals(target)
        before = _peak_mb()
        _small_gicp(source, cloud, "point_to_plane", "converged")()
    print(json.dumps({"before": before, "peak": _peak_mb()}))
    return 0


def bench_memory(rows_mem):
    for lib in ("ours", "Open3D", "small_gicp"):
        out = subprocess.run([sys.executable, __file__, "--child", lib, "--threads", str(THREADS)],
                             capture_output=True, text=True, timeout=300, check=True)
        m = json.loads(out.stdout.strip().splitlines()[-1])
        rows_mem.append((lib, m["peak"], m["peak"] - m["before"]))
        print(f"peak RSS, point-to-plane ICP full resolution, {lib:<10}: {m['peak']:7.1f} MB "
              f"(+{m['peak'] - m['before']:6.1f} MB over the peak after loading the data and the library)", flush=True)


# --------------------------------------------------------------------------------------------------- paired
def bench_paired(repeats, rows, n_problems=100_000, n_points=6, n_loop=5000):
    from rbot_registration import paired_batched

    rng = np.random.default_rng(0)
    measured = rng.normal(size=(n_problems, n_points, 3))
    R = Rotation.random(n_problems, random_state=1).as_matrix()
    t = rng.normal(size=(n_problems, 1, 3))
    model = np.einsum("bij,bnj->bni", R, measured) + t + 1e-3 * rng.normal(size=measured.shape)

    def scipy_loop():
        out = np.empty((n_loop, 3, 3))
        for b in range(n_loop):
            m, q = model[b], measured[b]
            rot, _ = Rotation.align_vectors(m - m.mean(axis=0), q - q.mean(axis=0))
            out[b] = rot.as_matrix()
        return out
    t_loop, R_loop = _best(scipy_loop, 1)
    rate_peer = n_loop / t_loop
    for name in ("kabsch_batched", "horn_batched"):
        fn = getattr(paired_batched, name)
        t_b, res = _best(lambda: fn(model, measured), repeats)
        rate = n_problems / t_b
        R_b = np.asarray(res.R)[:n_loop]
        agree = max(math.degrees(Rotation.from_matrix(np.swapaxes(R_b, 1, 2) @ R_loop).magnitude().max()), 0.0)
        rows.append((f"paired {name} {n_problems} x {n_points}-point problems vs scipy loop", t_b,
                     n_problems / rate_peer, f"{rate:,.0f} problems/s (scipy loop {rate_peer:,.0f}/s); max rotation "
                     f"diff vs scipy {agree:.2e} deg"))
        _print_row(rows[-1])


def _print_row(row):
    name, a, b, note = row
    print(f"{name:<72} ours {a:8.3f} s  peer {b:8.3f} s  ratio {a / b:5.2f}x   {note}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=THREADS, help="threads for every library (default: all cores)")
    p.add_argument("--skip-full", action="store_true", help="skip the full-resolution ICP runs")
    p.add_argument("--skip-memory", action="store_true", help="skip the peak-memory processes")
    p.add_argument("--only-memory", action="store_true", help="run the peak-memory processes only (the figures do "
                   "not depend on the machine's load)")
    p.add_argument("--accuracy-frames", type=int, default=40, help="rendered viewpoints of the accuracy section")
    p.add_argument("--child", choices=("ours", "Open3D", "small_gicp"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        return _child(args.child)
    if args.only_memory:
        print(f"load average at start: {os.getloadavg()}; cores: {os.cpu_count()}; threads: {THREADS}")
        bench_memory([])
        return 0
    import open3d as o3d  # imported before numba loads, so its OpenMP runtime starts with its own defaults
    import small_gicp  # noqa: F401

    from rbot_registration import kdtree

    print(f"load average at start: {os.getloadavg()}; cores: {os.cpu_count()}; threads: {THREADS}; kd-tree: "
          f"{kdtree.BACKEND}; open3d {o3d.__version__}, small_gicp (pip 1.0.1), numpy {np.__version__}")
    source, target = _load("kinect_seq_0"), _load("kinect_seq_1")
    print(f"Kinect pair: {source.shape[0]} and {target.shape[0]} finite points")
    t0 = time.perf_counter()
    _warm_up(source, target)
    print(f"warm-up (untimed; loads ours' numba-compiled loops): {time.perf_counter() - t0:.2f} s")
    rows: list = []
    rows_mem: list = []
    bench_icp(source, target, 0.01, args.repeats, rows)
    if not args.skip_full:
        bench_icp(source, target, 0.0, args.repeats, rows)
    bench_preprocessing(target, args.repeats, rows)
    bench_paired(args.repeats, rows)
    if not args.skip_memory:
        bench_memory(rows_mem)
    from registration_accuracy import accuracy_section  # truth and cycle errors against the same peers

    accuracy_section(args.accuracy_frames)
    print(f"load average at end: {os.getloadavg()}; peak RSS of this process {_peak_mb():.0f} MB")
    print("\nsummary (ratio = ours / peer time; < 1 is faster):")
    for row in rows:
        _print_row(row)
    for lib, peak, growth in rows_mem:
        print(f"peak RSS (full-resolution point-to-plane ICP, own process) {lib:<10} {peak:7.1f} MB, +{growth:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
