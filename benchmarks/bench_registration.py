"""Registration speed against peers run in the same process with the same settings.

    .venv/bin/python benchmarks/bench_registration.py [--repeats 3] [--skip-full]

1. ICP on the Kinect pair kinect_seq_0 -> kinect_seq_1 (both NaN-free: ~271k finite points each), against
   Open3D's ``registration_icp``: point-to-plane and point-to-point, at full resolution and at 1 cm voxels.
   - Same settings for both: max correspondence distance 5 cm, same iteration cap, same start (identity).
   - Same normals for both: estimated once by ``rbot_registration.normals.estimate_normals`` (k = 30 PCA,
     oriented to the sensor origin) and handed to Open3D; normal estimation is timed separately (ours vs
     Open3D's ``estimate_normals(KDTreeSearchParamKNN(30))``) and is not in the ICP times.
   - Timed stage, for both: from numpy arrays to the transform. Ours: ``prepare_target`` (copy, kd-tree)
     + ``icp``. Open3D: building the two ``PointCloud``s from numpy (+ normals) + ``registration_icp`` (which
     builds its kd-tree inside). At 1 cm the voxel downsampling of both clouds is in the stage too (ours
     ``voxel_downsample``, Open3D ``voxel_down_sample``; they give the same voxels, see the tests).
     Checked both ways: Open3D's stage does no work that ours skips (it finds the correspondences, fitness
     and RMSE, as ours does); ours does more than Open3D's — it normalises the given normals, and at the
     solution it forms the 6x6 Gauss–Newton Hessian, the covariance and the degeneracy report (~10 ms at
     full resolution; Open3D would need a separate ``get_information_matrix_from_point_clouds``, which
     searches the correspondences again, so it is not added to its stage). The ratios are therefore, if
     anything, slightly against us.
   - Two regimes: "fixed" (stopping off for both, exactly N iterations: the per-iteration cost), and
     "converged" (each with its own stopping rule: ours ``tolerance`` 5e-9 m² / ``transform_epsilon`` 1e-6,
     Open3D's relative fitness / RMSE 1e-6 — a 1e-6 m change of an RMSE of ~2.4 mm is a change of
     2 * 2.4e-3 * 1e-6 ≈ 5e-9 m² in the mean-square error, so the two rules are alike), where the answer's distance from a tightly converged reference is printed
     next to the time, so the time ratio is at equal accuracy.
   - Best of ``--repeats`` runs, ours and Open3D interleaved so that both see the same machine load.
   - Warm-up, stated: with numba installed, ours runs a few per-point loops compiled by numba (cached on
     disk, ``cache=True``). Before anything is timed, :func:`_warm_up` runs both ICP methods once, untimed, on
     the 1 cm clouds, which loads (or, the first time on a machine, compiles) them: ~0.2 s once per process
     (several seconds for a first-ever compile), a one-off like importing a library, not a per-call cost;
     Open3D's code is compiled ahead of time. Without numba, ours uses the same numpy code as before.
2. Paired registration: 100,000 six-point problems, batched ``kabsch_batched`` / ``horn_batched`` against a
   per-problem loop of ``scipy.spatial.transform.Rotation.align_vectors`` on centred points.

Ratios are ours / peer time: < 1 means we are faster.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

# Open3D bundles a TBB older than numba accepts: numba would try it first, warn, and fall back to OpenMP.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")

import open3d as o3d  # imported first, so its OpenMP runtime starts with its own defaults
import numpy as np
from scipy.spatial.transform import Rotation

from rbot_msgs_py.data import data_file
from rbot_msgs_py.files import read_points, structured_to_xyz
from rbot_registration import kdtree
from rbot_registration.icp import IcpSettings, icp, prepare_target
from rbot_registration.normals import estimate_normals
from rbot_registration.preprocess import voxel_downsample

reg = o3d.pipelines.registration
MAX_DIST = 0.05


def _diff(A, B):
    D = np.linalg.inv(A) @ B
    return math.degrees(Rotation.from_matrix(D[:3, :3]).magnitude()), 1000 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def _best(fn, repeats):
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _load(name):
    return structured_to_xyz(read_points(data_file(f"{name}.pcd")))[0]


def _ours(source, target, normals, settings, voxel):
    def run():
        s, t, n = source, target, normals
        if voxel:
            s, t = voxel_downsample(s, voxel), voxel_downsample(t, voxel)
        return icp(s, prepare_target(t, n, settings), settings)
    return run


def _open3d(source, target, normals, settings, voxel, criteria):
    est = reg.TransformationEstimationPointToPlane() if settings.method == "point_to_plane" \
        else reg.TransformationEstimationPointToPoint()

    def run():
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
        if voxel:
            src, tgt = src.voxel_down_sample(voxel), tgt.voxel_down_sample(voxel)
        if normals is not None:
            tgt.normals = o3d.utility.Vector3dVector(normals)
        return reg.registration_icp(src, tgt, settings.max_correspondence_distance, np.eye(4), est, criteria)
    return run


def bench_icp(source, target, voxel, repeats, rows):
    tgt_for_normals = voxel_downsample(target, voxel) if voxel else target
    normals = estimate_normals(tgt_for_normals, k=30)
    normals_o3d = normals
    if voxel:  # Open3D's voxels are the same set in another order: give it the same normals, in its order
        from scipy.spatial import cKDTree

        theirs = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target)).voxel_down_sample(voxel).points)
        dist, idx = cKDTree(tgt_for_normals).query(theirs)
        assert dist.max() < 1e-12 and len(theirs) == len(tgt_for_normals)
        normals_o3d = normals[idx]
    label = f"{'1 cm voxels' if voxel else 'full resolution'}"
    for method in ("point_to_plane", "point_to_point"):
        nrm = normals if method == "point_to_plane" else None
        nrm_o3d = normals_o3d if method == "point_to_plane" else None
        # Reference: tightly converged (Open3D, 300 iterations, stopping at 1e-12).
        ref = _open3d(source, target, nrm_o3d, IcpSettings(method=method, max_correspondence_distance=MAX_DIST), voxel,
                      reg.ICPConvergenceCriteria(1e-12, 1e-12, 300 if voxel else 150))().transformation
        n_fixed = 30
        regimes = [
            ("fixed %d it" % n_fixed,
             IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=n_fixed,
                         tolerance=0.0, transform_epsilon=0.0),
             reg.ICPConvergenceCriteria(0.0, 0.0, n_fixed)),
            ("converged",
             IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=100,
                         tolerance=5e-9, transform_epsilon=1e-6),
             reg.ICPConvergenceCriteria(1e-6, 1e-6, 100)),
        ]
        for regime, settings, criteria in regimes:
            ours_fn = _ours(source, target, nrm, settings, voxel)
            theirs_fn = _open3d(source, target, nrm_o3d, settings, voxel, criteria)
            t_ours, t_theirs = math.inf, math.inf
            for _ in range(repeats):  # interleaved
                a, res = _best(ours_fn, 1)
                b, peer = _best(theirs_fn, 1)
                t_ours, t_theirs = min(t_ours, a), min(t_theirs, b)
            deg, mm = _diff(res.T_target_source, peer.transformation)
            e_ours, e_peer = _diff(res.T_target_source, ref), _diff(peer.transformation, ref)
            rows.append((f"ICP {method} {label} {regime}", t_ours, t_theirs,
                         f"ours-vs-Open3D {deg:.4f} deg {mm:.3f} mm; vs reference ours {e_ours[0]:.4f} deg "
                         f"{e_ours[1]:.3f} mm, Open3D {e_peer[0]:.4f} deg {e_peer[1]:.3f} mm; ours "
                         f"{res.iterations} it ({res.stop_reason}), {res.num_source_points} pts"))
            _print_row(rows[-1])


def _warm_up(source, target):
    """Load ours' numba-compiled loops (see the module docstring): one untimed run of each method."""
    s, t = voxel_downsample(source, 0.01), voxel_downsample(target, 0.01)
    for method in ("point_to_plane", "point_to_point"):
        settings = IcpSettings(method=method, max_correspondence_distance=MAX_DIST, max_iterations=30,
                               tolerance=0.0, transform_epsilon=0.0)
        icp(s, prepare_target(t, None, settings), settings)


def bench_normals(target, repeats, rows):
    t_ours, _ = _best(lambda: estimate_normals(target, k=30), repeats)

    def theirs():
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        return pcd
    t_theirs, _ = _best(theirs, repeats)
    rows.append(("normals k=30 full resolution (not in ICP times)", t_ours, t_theirs, f"{target.shape[0]} pts"))
    _print_row(rows[-1])


def bench_paired(repeats, rows, n_problems=100_000, n_points=6, n_loop=5000):
    from rbot_registration import paired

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
        fn = getattr(paired, name, None)
        if fn is None:
            print(f"  (rbot_registration.paired.{name} not present: skipped)")
            continue
        t_b, res = _best(lambda: fn(model, measured), repeats)
        rate = n_problems / t_b
        R_b = np.asarray(res.R)[:n_loop]
        agree = max(math.degrees(Rotation.from_matrix(np.swapaxes(R_b, 1, 2) @ R_loop).magnitude().max()), 0.0)
        rows.append((f"paired {name} {n_problems} x {n_points}-point problems", t_b, n_problems / rate_peer,
                     f"{rate:,.0f} problems/s (scipy loop {rate_peer:,.0f}/s); max rotation diff vs scipy "
                     f"{agree:.2e} deg"))
        _print_row(rows[-1])


def _print_row(row):
    name, a, b, note = row
    print(f"{name:<62} ours {a:8.3f} s  peer {b:8.3f} s  ratio {a / b:5.2f}x   {note}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-full", action="store_true", help="skip the full-resolution ICP runs")
    args = p.parse_args(argv)
    print(f"load average at start: {os.getloadavg()}; cores: {os.cpu_count()}; kd-tree: {kdtree.BACKEND}; "
          f"open3d {o3d.__version__}, numpy {np.__version__}")
    source, target = _load("kinect_seq_0"), _load("kinect_seq_1")
    print(f"Kinect pair: {source.shape[0]} and {target.shape[0]} finite points")
    t0 = time.perf_counter()
    _warm_up(source, target)
    print(f"warm-up (untimed; loads ours' numba-compiled loops): {time.perf_counter() - t0:.2f} s")
    rows: list = []
    if not args.skip_full:
        bench_icp(source, target, 0.0, args.repeats, rows)
    bench_icp(source, target, 0.01, args.repeats, rows)
    bench_normals(target, args.repeats, rows)
    bench_paired(args.repeats, rows)
    print(f"load average at end: {os.getloadavg()}")
    print("\nsummary (ratio = ours / peer time; < 1 is faster):")
    for row in rows:
        _print_row(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
