"""Registration accuracy against the peers, on the same frames: against truth (simulated depth) and truth-free
(cycle consistency on the real Kinect sequence). ``bench_registration.py`` calls :func:`accuracy_section` (the
file is not named ``bench_*`` so that ``make bench`` runs it once, there); run alone with

    .venv/bin/python benchmarks/registration_accuracy.py [--frames 40]

1. **Truth.** The simulated depth frames (rbot_sim: ray-cast table scene, Kinect noise model, docs/depth_sim.md):
   the 19 frames of the fixture bag tests/fixtures/bags/depth_sim (read with rosbags, as recorded) and ``--frames``
   more viewpoints rendered in this process around the scene. The model: the scene mesh sampled at 2.5 mm with
   exact normals (rbot_sim.sim_depth). Every method starts each frame from the truth moved by 3° and 3 cm, with the
   same correspondence distance (ours' derived default, 20 model spacings) and at most 50 iterations:
   ours point-to-plane (exact normals) unweighted (``noise_model="none"``, the default) and maximum-likelihood
   weighted (``noise_model="kinect_v1"``, rbot_registration.sensor_noise), the latter with a Huber kernel too
   (``kernel="huber"``, the textbook 1.345·MAD scale: the noise model leaves out the model's own misfit at
   edges, which is heavy-tailed), Open3D point-to-plane (the same
   normals), Open3D GICP, small_gicp PLANE_ICP and GICP (their own normals / covariances from 20 neighbours;
   small_gicp takes no given normals).
   Printed: the error ``|log(T_est T_true⁻¹)|`` p50 / p95 in degrees and mm; for each of ours, "met" or "NOT
   met" against the best peer at each of the four figures (the smallest of any peer's), and the covariance's
   coverage: frames inside its 99 % χ² ellipsoid, with the Clopper–Pearson 95 % interval and the binomial
   probability of seeing that few inside if the true rate were 99 % (below 0.05: distinguishable from 99 %).
   **Scan to scan** (:func:`scan_pair_errors`): rendered frame k+1 onto frame k, the first 40 such pairs, with
   the truth between the two cameras; ours one way and both ways against the same peers, and ours GICP
   (``method="gicp"``, rbot_registration.gicp: the peers' estimator, 20 neighbours' covariances of its own)
   against their GICP, alone (the same estimator as small_gicp's) and with Huber's kernel on the Mahalanobis
   distances (``kernel="huber"``, the textbook 1.345·MAD scale, as the point-to-plane table uses it: frame k+1
   overlaps frame k only in part, and the gate lets its unseen parts pull); with the time per pair of ours and
   small_gicp's GICP (the source's covariances and the registration; the target prepared beforehand for both;
   2 threads each), and their ratio.
2. **Cycle.** kinect_seq_0/1/2 at full resolution, point-to-plane, 5 cm correspondences, from identity:
   ``T_0←2 · T_2←1 · T_1←0`` against the identity, and forward/backward ``T_1←0 · T_0←1``, in degrees and mm,
   for each of ours, ours with correspondences both ways (``bidirectional=True``, rbot_registration.both_ways:
   scan-to-scan, so not in the truth table, whose target is a whole model), Open3D and small_gicp, with met /
   NOT met against the best peer. Ours and Open3D share the normals (rbot's k = 30 PCA); small_gicp estimates
   its own.

The noise model's weights were derived from the simulator's published model (docs/depth_sim.md), not fitted
to any frames; the bag's frames are the ones the choices were first tried on (the Huber kernel among them), the
rendered viewpoints and the real sequence the ones they are judged on.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import time
from dataclasses import replace

os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp tbb workqueue")

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402  (before numba, as in bench_registration)
import small_gicp  # noqa: E402
import trimesh  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from scipy.stats import beta, binom  # noqa: E402

from rbot_msgs_py.data import data_file  # noqa: E402
from rbot_msgs_py.files import read_points, structured_to_xyz  # noqa: E402
from rbot_registration.accuracy import (  # noqa: E402
    angle_mm,
    chi2_bound,
    cycle_error,
    forward_backward_error,
    mahalanobis2,
    pose_error,
)
from rbot_registration.icp import IcpSettings, icp, prepare_target  # noqa: E402
from rbot_registration.normals import estimate_normals  # noqa: E402
from rbot_registration.spacing import derived_max_correspondence_distance  # noqa: E402

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "bags"
reg = o3d.pipelines.registration
ITERATIONS = 50
OURS = {"ours point-to-plane": {}, "ours point-to-plane kinect_v1": {"noise_model": "kinect_v1"},
        "ours point-to-plane kinect_v1 huber": {"noise_model": "kinect_v1", "kernel": "huber"}}
# scan-to-scan only (a whole model's unseen side would be pulled onto the view's edges): the cycle table
OURS_SCANS = {**OURS, "ours point-to-plane both ways": {"bidirectional": True}}
GICP = IcpSettings(method="gicp", max_iterations=ITERATIONS, normal_k=20)  # the peers' 20 neighbours


def _start(T: np.ndarray) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([1.0, -2.0, 2.0]) / 3.0).as_matrix() @ T[:3, :3]
    S[:3, 3] = T[:3, 3] + np.array([2.0, -2.0, 1.0]) / 100.0
    return S


def _bag_frames() -> tuple[list[tuple[np.ndarray, np.ndarray]], dict, list[np.ndarray]]:
    """[(finite scan points, T_scene_camera)] of the fixture bag, its truth's camera section, and each frame as the
    organized (H, W, 3) image it was sent as (the projective path's input)."""
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import PointCloud2

    from rbot_msgs_py.pointcloud2 import cloud_to_array, cloud_to_xyz

    cam = json.loads((FIXTURES / "depth_sim.truth.json").read_text())["camera"]
    truth = {f["stamp_ns"]: np.array(f["T_scene_camera"]) for f in cam["frames"]}
    out, organized = [], []
    with AnyReader([FIXTURES / "depth_sim"]) as reader:
        for _, _, raw in reader.messages():
            msg = deserialize_message(bytes(raw), PointCloud2)
            out.append((cloud_to_xyz(msg)[0], truth[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec]))
            arr = cloud_to_array(msg)
            organized.append(np.stack([arr["x"], arr["y"], arr["z"]], axis=-1))
    return out, cam, organized


def _rendered_frames(count: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[np.ndarray]]:
    """[(finite points, T_scene_camera)] of ``count`` rendered viewpoints, and each as its organized image."""
    from rbot_sim.depth_camera import frame_rng
    from rbot_sim.sim_depth import SimulatedDepth

    sim = SimulatedDepth(seed=21, decimation=4)
    out, organized = [], []
    for k in range(count):
        T = sim.path.at(0.66 * k)
        image = sim.camera.render(T, frame_rng(sim.seed, k)).points
        xyz = image.reshape(-1, 3).astype(np.float64)
        out.append((xyz[np.isfinite(xyz).all(axis=1)], T))
        organized.append(image)
    return out, organized


class _Peers:
    """The peers, each ``register(source, init) -> T_target_source`` against one prepared target."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, gate: float) -> None:
        self.gate = gate
        self.o3d_target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        self.o3d_target.normals = o3d.utility.Vector3dVector(normals)
        self.o3d_target_cov = o3d.geometry.PointCloud(self.o3d_target)
        self.o3d_target_cov.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(20))
        self.sg_target = small_gicp.PointCloud(points)
        small_gicp.estimate_normals_covariances(self.sg_target, num_neighbors=20)
        self.sg_tree = small_gicp.KdTree(self.sg_target)
        self.criteria = reg.ICPConvergenceCriteria(1e-9, 1e-9, ITERATIONS)

    def open3d(self, source, init, gicp=False):
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
        if gicp:
            src.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(20))
            return reg.registration_generalized_icp(src, self.o3d_target_cov, self.gate, init,
                                                    reg.TransformationEstimationForGeneralizedICP(),
                                                    self.criteria).transformation
        return reg.registration_icp(src, self.o3d_target, self.gate, init, reg.TransformationEstimationPointToPlane(),
                                    self.criteria).transformation

    def small_gicp(self, source, init, kind="GICP"):
        src = small_gicp.PointCloud(source)
        small_gicp.estimate_normals_covariances(src, num_neighbors=20, num_threads=2)
        res = small_gicp.align(self.sg_target, src, self.sg_tree, init_T_target_source=init, registration_type=kind,
                               max_correspondence_distance=self.gate, max_iterations=ITERATIONS,
                               rotation_epsilon=1e-7, translation_epsilon=1e-7, num_threads=2)
        return res.T_target_source


def _percentiles(errors) -> str:
    e = np.asarray(errors)
    p50, p95 = np.percentile(e, 50, axis=0), np.percentile(e, 95, axis=0)
    return f"p50 {p50[0]:.4f}° {p50[1]:.3f} mm   p95 {p95[0]:.4f}° {p95[1]:.3f} mm"


def _verdicts(figures: dict, ours: tuple[str, ...], labels: tuple[str, ...]) -> None:
    """Print, for each of ours, each figure against the smallest of any peer's (met when <=)."""
    peers = {k: np.asarray(v) for k, v in figures.items() if k not in ours}
    for name in ours:
        mine = np.asarray(figures[name]).ravel()
        parts = []
        for i, label in enumerate(labels):
            best_name, best = min(((k, v.ravel()[i]) for k, v in peers.items()), key=lambda kv: kv[1])
            # equal to 1e-6 (ours unweighted and Open3D's point-to-plane are the same estimator) is met
            verdict = "met" if mine[i] <= best * (1 + 1e-6) else "NOT met"
            parts.append(f"{label} {mine[i]:.4g} vs {best:.4g} ({best_name}; ratio {mine[i] / best:.5f}): {verdict}")
        print(f"  {name}:\n    " + "\n    ".join(parts))


def coverage_line(d2, probability: float = 0.99) -> str:
    """Frames inside the ``probability`` ellipsoid, their Clopper–Pearson 95 % interval, and the binomial
    probability of at most that many inside if the true rate were ``probability``."""
    n = len(d2)
    k = int(np.sum(np.asarray(d2) <= chi2_bound(probability)))
    lo = beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
    hi = beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return (f"{k}/{n} = {k / n:.1%} inside the {probability:.0%} ellipsoid (95 % interval {lo:.1%}-{hi:.1%}; "
            f"P(<= {k} | {probability:.0%}) = {binom.cdf(k, n, probability):.3g}); median d² {np.median(d2):.2f}, "
            f"mean {np.mean(d2):.2f} (χ²(6): 5.35, 6)")


#: icp_node's depth-camera path (association: projective), plain and weighed as the kd-tree rows above, with the
#: node's rule: a frame projective association does not lock on to is registered again by the kd-tree
#: (ProjectiveTracker.register_or_nearest); how many did is printed
PROJECTIVE = {"ours projective": "ours point-to-plane", "ours projective kinect_v1 huber":
              "ours point-to-plane kinect_v1 huber"}


def truth_errors(frames, points, normals, label: str, organized=None) -> dict:
    """Per method, the frames' errors against truth; prints p50/p95, verdicts and ours' covariance coverage.
    With ``organized`` (each frame's image), also the projective path that icp_node takes for a depth camera."""
    settings = {name: IcpSettings(method="point_to_plane", max_correspondence_distance=None,
                                  max_iterations=ITERATIONS, **kw) for name, kw in OURS.items()}
    target = prepare_target(points, normals, settings["ours point-to-plane"])
    gate = derived_max_correspondence_distance(frames[0][0], target.points, target.tree)
    peers = _Peers(points, normals, gate)
    methods = {**{name: None for name in OURS}, "Open3D point-to-plane": lambda s, i: peers.open3d(s, i),
               "Open3D GICP": lambda s, i: peers.open3d(s, i, gicp=True),
               "small_gicp PLANE_ICP": lambda s, i: peers.small_gicp(s, i, "PLANE_ICP"),
               "small_gicp GICP": lambda s, i: peers.small_gicp(s, i, "GICP")}
    ours = tuple(OURS) + (tuple(PROJECTIVE) if organized is not None else ())
    trackers = {}
    if organized is not None:
        from rbot_registration.projective import ProjectiveTracker

        trackers = {name: ProjectiveTracker(target, replace(settings[kd], max_correspondence_distance=gate))
                    for name, kd in PROJECTIVE.items()}
        methods = {**{name: None for name in PROJECTIVE}, **methods}
    errors = {name: [] for name in methods}
    d2 = {name: [] for name in ours}
    fell_back = {name: 0 for name in trackers}
    for k, (source, T_true) in enumerate(frames):
        init = _start(T_true)
        for name, run in methods.items():
            if run is None:
                if name in trackers:
                    r, how = trackers[name].register_or_nearest(organized[k], init)
                    fell_back[name] += how != "projective"
                else:
                    r = icp(source, target, settings[name], init)
                T = r.T_target_source
                d2[name].append(mahalanobis2(pose_error(T, T_true), r.covariance))
            else:
                T = run(source, init)
            errors[name].append(angle_mm(np.asarray(T) @ np.linalg.inv(T_true)))
    print(f"\ntruth errors, {label}: {len(frames)} frames, start 3°/3 cm off, correspondences {gate * 1e3:.1f} mm")
    for name, e in errors.items():
        print(f"  {name:<30} {_percentiles(e)}")
    figures = {name: np.percentile(np.asarray(e), [50, 95], axis=0) for name, e in errors.items()}
    _verdicts(figures, ours, ("p50 deg", "p50 mm", "p95 deg", "p95 mm"))
    for name, d in d2.items():
        print(f"  {name} covariance: {coverage_line(d)}")
    for name, n in fell_back.items():
        print(f"  {name}: {n} of {len(frames)} frames registered again by the kd-tree (not locked on by projection)")
    return figures


def scan_pair_errors(frames) -> dict:
    """Scan-to-scan against truth: each rendered frame k+1 onto frame k (both noisy, partly overlapping), truth
    ``T_k←k+1 = T_scene_k⁻¹ T_scene_k+1``, from it moved by 3° / 3 cm; ours one way and both ways and the peers,
    every frame's normals rbot's k = 30 PCA (small_gicp its own), the derived gate of frame 0 onto itself."""
    normals = [estimate_normals(f, k=30) for f, _ in frames]
    settings = {name: IcpSettings(method="point_to_plane", max_correspondence_distance=None,
                                  max_iterations=ITERATIONS, **kw) for name, kw in OURS_SCANS.items()}
    targets = [prepare_target(f, n, settings["ours point-to-plane"]) for (f, _), n in zip(frames, normals)]
    gate = derived_max_correspondence_distance(targets[0].points, targets[0].points, targets[0].tree)
    settings = {name: replace(st, max_correspondence_distance=gate) for name, st in settings.items()}
    settings["ours GICP"] = replace(GICP, max_correspondence_distance=gate)
    settings["ours GICP huber"] = replace(GICP, max_correspondence_distance=gate, kernel="huber")
    gicp_targets = [prepare_target(f, settings=GICP) for f, _ in frames]  # its own 20 neighbours' normals
    errors = {name: [] for name in (*settings, "Open3D point-to-plane", "Open3D GICP", "small_gicp PLANE_ICP",
                                    "small_gicp GICP")}
    seconds = {"ours GICP": [], "ours GICP huber": [], "small_gicp GICP": []}
    for k in range(len(frames) - 1):
        peers = _Peers(np.array(targets[k].points), np.array(targets[k].normals), gate)  # writable copies
        T_true = np.linalg.inv(frames[k][1]) @ frames[k + 1][1]
        init, source = _start(T_true), frames[k + 1][0]
        for name in errors:
            t0 = time.perf_counter()
            if name in settings:
                src = targets[k + 1] if settings[name].bidirectional else source
                tgt = gicp_targets[k] if settings[name].method == "gicp" else targets[k]
                T = icp(src, tgt, settings[name], init).T_target_source
            elif name.startswith("Open3D"):
                T = peers.open3d(source, init, gicp=name.endswith("GICP"))
            else:
                T = peers.small_gicp(source, init, name.split()[1])
            if name in seconds:
                seconds[name].append(time.perf_counter() - t0)
            errors[name].append(angle_mm(np.asarray(T) @ np.linalg.inv(T_true)))
    print(f"\nscan-to-scan truth errors, rendered frame k+1 onto frame k: {len(frames) - 1} pairs, start 3°/3 cm off, "
          f"correspondences {gate * 1e3:.1f} mm")
    for name, e in errors.items():
        print(f"  {name:<30} {_percentiles(e)}")
    figures = {name: np.percentile(np.asarray(e), [50, 95], axis=0) for name, e in errors.items()}
    _verdicts(figures, tuple(settings), ("p50 deg", "p50 mm", "p95 deg", "p95 mm"))
    ours_gicp = ("ours GICP", "ours GICP huber")
    _verdicts({**{n: figures[n] for n in ours_gicp}, "small_gicp GICP": figures["small_gicp GICP"]}, ours_gicp,
              ("issue 21's target, against small_gicp GICP: p50 deg", "p50 mm", "p95 deg", "p95 mm"))
    sg_s = np.asarray(seconds["small_gicp GICP"])
    for name in ours_gicp:
        ours_s = np.asarray(seconds[name])
        print(f"  time per pair (2 threads each), {name} p50 {np.median(ours_s) * 1e3:.2f} ms, total "
              f"{ours_s.sum() * 1e3:.1f} ms; small_gicp GICP p50 {np.median(sg_s) * 1e3:.2f} ms, total "
              f"{sg_s.sum() * 1e3:.1f} ms; ratio of totals {ours_s.sum() / sg_s.sum():.2f} "
              f"({'met' if ours_s.sum() <= sg_s.sum() else 'NOT met'}: <= 1); load {os.getloadavg()[0]:.2f}")
    return figures


def _kinect(name: str) -> np.ndarray:
    return structured_to_xyz(read_points(data_file(name)))[0]


def cycle_errors() -> dict:
    """Cycle and forward/backward errors on kinect_seq_0/1/2 (full resolution, point-to-plane, 5 cm)."""
    clouds = [_kinect(f"kinect_seq_{i}.pcd") for i in range(3)]
    normals = [estimate_normals(c, k=30) for c in clouds]
    settings = {name: IcpSettings(method="point_to_plane", max_correspondence_distance=0.05,
                                  max_iterations=ITERATIONS, **kw) for name, kw in OURS_SCANS.items()}
    targets = [prepare_target(c, n, settings["ours point-to-plane"]) for c, n in zip(clouds, normals)]
    peers = [_Peers(c, n, 0.05) for c, n in zip(clouds, normals)]

    def ours(name):
        both = settings[name].bidirectional  # the source's normals too: the same k = 30 PCA ones
        return lambda s, t: np.asarray(icp(targets[s] if both else clouds[s], targets[t],
                                           settings[name]).T_target_source)

    methods = {**{name: ours(name) for name in OURS_SCANS},
               "Open3D point-to-plane": lambda s, t: np.asarray(peers[t].open3d(clouds[s], np.eye(4))),
               "Open3D GICP": lambda s, t: np.asarray(peers[t].open3d(clouds[s], np.eye(4), gicp=True)),
               "small_gicp PLANE_ICP": lambda s, t: peers[t].small_gicp(clouds[s], np.eye(4), "PLANE_ICP"),
               "small_gicp GICP": lambda s, t: peers[t].small_gicp(clouds[s], np.eye(4), "GICP")}
    print(f"\ncycle consistency, kinect_seq_0/1/2 ({', '.join(str(c.shape[0]) for c in clouds)} points), "
          "5 cm, from identity:")
    out = {}
    for name, reg_ in methods.items():
        T10, T21, T02, T01 = reg_(0, 1), reg_(1, 2), reg_(2, 0), reg_(1, 0)
        if not all(np.isfinite(T).all() for T in (T10, T21, T02, T01)):
            print(f"  {name:<30} no answer: a non-finite transform (left out of the verdicts)")
            continue
        cyc, fb = cycle_error(T10, T21, T02), forward_backward_error(T10, T01)
        out[name] = (cyc, fb)
        print(f"  {name:<30} T0<-2·T2<-1·T1<-0: {cyc[0]:.4f}° {cyc[1]:.3f} mm   "
              f"T1<-0·T0<-1: {fb[0]:.4f}° {fb[1]:.3f} mm")
    _verdicts(out, tuple(OURS_SCANS), ("cycle deg", "cycle mm", "fwd/bwd deg", "fwd/bwd mm"))
    return out


def accuracy_section(frames: int = 40) -> dict:
    """Both tables (module docstring); returns their figures."""
    bag, cam, bag_images = _bag_frames()
    mesh = trimesh.load(FIXTURES / cam["mesh_file"])
    from rbot_sim.scene import sample_model

    points, normals = sample_model(mesh, cam["model_sampling"]["spacing_m"], cam["model_sampling"]["seed"])
    out = {"bag": truth_errors(bag, points, normals, "fixture bag depth_sim", bag_images)}
    if frames:
        rendered, images = _rendered_frames(frames)
        out["rendered"] = truth_errors(rendered, points, normals, "rendered viewpoints (seed 21)", images)
        out["scan pairs"] = scan_pair_errors(rendered[:41])
    out["cycle"] = cycle_errors()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=40, help="rendered viewpoints beside the bag's frames")
    args = p.parse_args(argv)
    print(f"load average at start: {os.getloadavg()}; open3d {o3d.__version__}, small_gicp (pip 1.0.1)")
    accuracy_section(args.frames)
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
