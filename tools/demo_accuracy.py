"""The demo's accuracy section: icp_node against real truth, and the real Kinect sequence's cycle consistency.

1. The simulated depth bag (tests/fixtures/bags/depth_sim: ray-cast table scene, Kinect noise model,
   docs/depth_sim.md) is replayed into an icp_node whose model is the scene mesh sampled at 2.5 mm, started 3° and
   3 cm off the first frame's truth, tracking, at the default (data-derived) correspondence distance. Each frame's
   error ``log(T_est T_true⁻¹)`` is compared with the covariance the node reports on /diagnostics.
2. The real scans kinect_seq_0/1/2 (full resolution, point-to-plane, 5 cm) registered pairwise by the core, one
   way and both ways (``bidirectional``): cycle ``T_0←2 · T_2←1 · T_1←0`` and forward/backward ``T_1←0 · T_0←1``
   against the identity.

``icp_truth.png``: per frame, the rotation and translation errors against the 3σ band of the reported covariance
(3·√trace of the rotation / translation block), and the both-ways cycle figures.
"""
from __future__ import annotations

import json
import pathlib
import sys
from dataclasses import replace

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from rbot_msgs_py.data import data_file
from rbot_msgs_py.files import read_points, structured_to_xyz, write_pcd
from rbot_msgs_py.time import time_to_ns
from rbot_registration.accuracy import chi2_bound, cycle_error, forward_backward_error, mahalanobis2, pose_error
from rbot_registration.icp import IcpSettings, icp, prepare_target
from rbot_registration.normals import estimate_normals
from rbot_sim.scene import sample_model
from rbot_testing.playback import play_and_collect
from rbot_testing.processes import NodeProcess

REPO = pathlib.Path(__file__).resolve().parents[1]
BAGS = REPO / "tests" / "fixtures" / "bags"


class AccuracyDemoError(RuntimeError):
    pass


def _model_pcd(cam: dict, out: pathlib.Path) -> pathlib.Path:
    points, normals = sample_model(trimesh.load(BAGS / cam["mesh_file"]), cam["model_sampling"]["spacing_m"],
                                   cam["model_sampling"]["seed"])
    arr = np.empty(points.shape[0], dtype=[(n, "<f4") for n in ("x", "y", "z", "normal_x", "normal_y", "normal_z")])
    for i, n in enumerate("xyz"):
        arr[n], arr[f"normal_{n}"] = points[:, i], normals[:, i]
    path = out / "depth_sim_model.pcd"
    write_pcd(path, arr)
    return path


def _start(T: np.ndarray) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([1.0, -2.0, 2.0]) / 3.0).as_matrix() @ T[:3, :3]
    S[:3, 3] = T[:3, 3] + np.array([0.02, -0.02, 0.01])
    return S


def _replay(cam: dict, model: pathlib.Path) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped

    start = _start(np.array(cam["frames"][0]["T_scene_camera"]))
    argv = [sys.executable, "-m", "rbot_registration.nodes.icp_node", "--ros-args", "-r",
            "~/scan:=/camera/depth/points", "-p", f"model_path:={model}", "-p", "method:=point_to_plane",
            "-p", "initial_guess:=[" + ", ".join(f"{v:.12e}" for v in start.ravel()) + "]"]
    node = NodeProcess(argv, name="icp_node").start()
    try:
        node.wait_for_output(r"model prepared", 60)
        return play_and_collect(BAGS / "depth_sim", {"/icp_node/transform": TransformStamped,
                                                     "/diagnostics": DiagnosticArray}, rate=0.1, timeout=240,
                                settle=3.0)
    finally:
        node.stop(10.0)


def _frames(got, cam: dict) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """[(frame index, T_est, T_true, covariance)] of the frames the node published."""
    from rbot_msgs_py.geometry import transform_to_matrix

    tfs = {time_to_ns(m.header.stamp): transform_to_matrix(m.transform) for _, m in got["/icp_node/transform"]}
    covs = {}
    for _, arr in got["/diagnostics"]:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name.startswith("icp_node") and "covariance" in values:
                covs[time_to_ns(arr.header.stamp)] = np.array(
                    [float(v) for v in values["covariance"].strip("[]").split(",")]).reshape(6, 6)
    return [(k, tfs[f["stamp_ns"]], np.array(f["T_scene_camera"]), covs[f["stamp_ns"]])
            for k, f in enumerate(cam["frames"]) if f["stamp_ns"] in tfs and f["stamp_ns"] in covs]


def _cycles() -> dict[str, tuple[tuple[float, float], tuple[float, float]]]:
    """{"one way" | "both ways": (cycle, forward/backward)} of point-to-plane on the real sequence."""
    clouds = [structured_to_xyz(read_points(data_file(f"kinect_seq_{i}.pcd")))[0] for i in range(3)]
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05)
    targets = [prepare_target(c, estimate_normals(c, k=30), settings) for c in clouds]
    out = {}
    for label, both in (("one way", False), ("both ways", True)):
        s = replace(settings, bidirectional=both)

        def T(a: int, b: int) -> np.ndarray:
            return np.asarray(icp(targets[a] if both else clouds[a], targets[b], s).T_target_source)

        T10 = T(0, 1)
        out[label] = cycle_error(T10, T(1, 2), T(2, 0)), forward_backward_error(T10, T(1, 0))
    return out


def accuracy_section(out: pathlib.Path, img_dir: pathlib.Path) -> tuple[list[str], pathlib.Path]:
    """Run the section; returns the report's lines and the PNG written to ``img_dir``."""
    cam = json.loads((BAGS / "depth_sim.truth.json").read_text())["camera"]
    rows = _frames(_replay(cam, _model_pcd(cam, out)), cam)
    if len(rows) < len(cam["frames"]) // 2:
        raise AccuracyDemoError(f"icp_node registered {len(rows)} of {len(cam['frames'])} simulated frames")
    xi = np.array([pose_error(T, Tt) for _, T, Tt, _ in rows])
    sigma = np.array([np.sqrt(np.diag(c)) for *_, c in rows])
    inside3 = np.all(np.abs(xi) <= 3 * sigma, axis=1)
    d2 = np.array([mahalanobis2(x, c) for x, (*_, c) in zip(xi, rows)])
    rot_deg, trans_mm = np.degrees(np.linalg.norm(xi[:, :3], axis=1)), 1e3 * np.linalg.norm(xi[:, 3:], axis=1)
    cycles = _cycles()
    lines = [f"ICP against truth (icp_node on the simulated depth bag, {len(rows)}/{len(cam['frames'])} frames, "
             "start 3°/3 cm off, tracking, derived correspondence distance):",
             f"  error p50 {np.median(rot_deg):.4f}° / {np.median(trans_mm):.3f} mm, p95 "
             f"{np.percentile(rot_deg, 95):.4f}° / {np.percentile(trans_mm, 95):.3f} mm",
             f"  every component within 3σ of the reported covariance: {inside3.sum()}/{len(rows)} frames; "
             f"inside the 99 % ellipsoid: {np.mean(d2 <= chi2_bound(0.99)):.0%}",
             "real Kinect sequence (kinect_seq_0/1/2, full resolution, point-to-plane, 5 cm; the peers' figures: "
             "benchmarks/registration_accuracy.py):"]
    lines += [f"  {label}: cycle T0<-2·T2<-1·T1<-0 {cyc[0]:.4f}° / {cyc[1]:.3f} mm; forward/backward T1<-0·T0<-1 "
              f"{fb[0]:.2g}° / {fb[1]:.2g} mm" for label, (cyc, fb) in cycles.items()]
    return lines, _plot(img_dir, rows, rot_deg, trans_mm, sigma, cycles["both ways"])


def _plot(out: pathlib.Path, rows, rot_deg, trans_mm, sigma, cycle) -> pathlib.Path:
    import matplotlib.pyplot as plt

    k = np.array([r[0] for r in rows])
    # 3 x the RMS of the error's norm, √(trace) of the covariance's rotation / translation block
    band_rot = 3 * np.degrees(np.sqrt((sigma[:, :3] ** 2).sum(axis=1)))
    band_trans = 3e3 * np.sqrt((sigma[:, 3:] ** 2).sum(axis=1))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
    for ax, err, band, unit in ((ax1, rot_deg, band_rot, "rotation error [deg]"),
                                (ax2, trans_mm, band_trans, "translation error [mm]")):
        ax.fill_between(k, 0, band, color="tab:orange", alpha=0.25, label="3σ band (reported covariance)")
        ax.plot(k, err, "o-", color="tab:blue", label="|error| vs truth")
        ax.set(ylabel=unit)
        ax.legend(fontsize=8, loc="upper right")
    ax1.set_title("icp_node on the simulated depth frames (Kinect noise model)")
    ax2.set_xlabel("frame")
    (cyc, fb) = cycle
    fig.text(0.01, 0.005, f"real Kinect kinect_seq_0/1/2, both ways: cycle {cyc[0]:.4f}° / {cyc[1]:.3f} mm, "
             f"forward/backward {fb[0]:.2g}° / {fb[1]:.2g} mm", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "icp_truth.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
