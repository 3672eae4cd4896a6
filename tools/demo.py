#!/usr/bin/env python3
"""`make demo`: the bundled bags replayed through the composed suite (rbot-bringup), checked against the truth.

    python tools/demo.py [--out out/demo] [--img-dir DIR] [--data-dir DIR]

What it does, all over real DDS on this host (own ROS_DOMAIN_ID, localhost discovery):
  1. starts `rbot-bringup` (fk_node, paired_registration_node, icp_node in one process) with a params file
     written to OUT/demo_params.yaml; its nodes listen on the conventional names the bags were recorded on;
  2. replays tests/fixtures/bags/tracker, depth and arm with `rbot-bag play`, collecting the nodes' outputs (the
     arm bag's latched robot_description first, and its JointStates once fk_node has built the robot from it);
  3. prints a short report against the ground truth rbot-sim wrote beside each bag: the tracker<->model
     transform, FRE and expected TRE; ICP fitness, RMSE and error per frame; the arm's tool0 pose;
  4. replays tests/fixtures/bags/calibration through fk_node and handeye_node and reports the hand-eye
     calibration against its truth and its own 3σ bounds (tools/demo_calibration.py);
  5. replays tests/fixtures/bags/depth_sim (simulated depth with truth) into an icp_node and reports its error
     against truth with the reported covariance's 3σ, and the real Kinect sequence's cycle consistency
     (tools/demo_accuracy.py);
  6. writes PNGs to OUT (default out/demo, git-ignored): fiducial_residuals.png, icp_error.png, tool0_path.png,
     calibration.png, icp_truth.png.
     `--img-dir docs/img` writes them where the README shows them.
Exits 0 when every stage produced its outputs; non-zero with the reason otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
BAGS = REPO / "tests" / "fixtures" / "bags"
# Clear of the test sessions' 1..100, and of Linux's ephemeral ports (32768-60999), which Fast DDS's ports for
# domains 102..214 fall in: ROS 2's "About Domain ID" gives 0..101 and 215..232 as the safe ranges on Linux.
os.environ.setdefault("ROS_DOMAIN_ID", str(215 + os.getpid() % 18))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from demo_accuracy import AccuracyDemoError, accuracy_section  # noqa: E402  (tools/, beside this file)
from demo_calibration import CalibrationDemoError, calibration_section  # noqa: E402  (tools/, beside this file)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from rbot_kinematics.poe import fk_all  # noqa: E402
from rbot_kinematics.urdf import model_from_urdf_string  # noqa: E402
from rbot_msgs_py.data import DataFileNotFoundError, data_file  # noqa: E402
from rbot_msgs_py.geometry import pose_to_matrix, transform_to_matrix  # noqa: E402
from rbot_msgs_py.time import time_to_ns  # noqa: E402
from rbot_testing.playback import play_and_collect  # noqa: E402
from rbot_testing.processes import NodeProcess  # noqa: E402

PARAMS = """\
# Written by tools/demo.py: the demo's rbot-bringup parameters (standard ROS 2 params file).
fk_node:
  ros__parameters:
    model_path: ""            # the URDF arrives on the arm bag's latched /robot_description
    base_frame: base_link
    tip_frame: tool0
    publish_frequency: 0.0
paired_registration_node:
  ros__parameters:
    method: kabsch
    max_fre: 0.001
    fle: {fle}
    target_points: [0.0, 0.0, 0.15]
icp_node:
  ros__parameters:
    model_path: {model}
    method: point_to_plane
    max_correspondence_distance: 0.05
    max_iterations: 30
    tracking: true
"""
# How long a node may take to get ready. Not a timing target: on a cold numba cache (a kernel's source newer than
# its cache, or no cache) the first model compiles its loops, which takes seconds on a quiet machine and can take
# minutes on a loaded one; the demo waits for the node to say it is ready rather than guessing.
READY_S = 300.0


def _status(items, node: str):
    """{stamp: {key: value}} of the node's diagnostics (the last status per stamp)."""
    out = {}
    for _, arr in items:
        for s in arr.status:
            if s.name.startswith(node + ":"):
                out[time_to_ns(arr.header.stamp)] = {
                    "level": s.level[0] if isinstance(s.level, bytes) else s.level,
                    "message": s.message, **{kv.key: kv.value for kv in s.values}}
    return out


def _rot_deg(R: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))


class DemoError(RuntimeError):
    pass


def tracker_report(got, truth: dict) -> dict:
    t = truth["tracker"]
    model = np.array(t["model_fiducials"])
    sigma = t["noise_sigma_per_axis_m"]
    frames = {f["stamp_ns"]: np.array(f["T_tracker_model"]) for f in t["frames"] if not f["dropped"]}
    tfs = got["/paired_registration_node/transform"]
    if not tfs:
        raise DemoError("paired_registration_node published no transform for the tracker bag")
    c = model.mean(axis=0)
    t_err, r_err = [], []
    for _, msg in tfs:
        E = transform_to_matrix(msg.transform) @ frames[time_to_ns(msg.header.stamp)]
        t_err.append(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))
        r_err.append(_rot_deg(E[:3, :3]))
    diags = _status(got["/diagnostics"], "paired_registration_node")
    residuals = np.array([[float(d[f"residual[{i}]"]) for i in range(model.shape[0])]
                          for d in diags.values() if "residual[0]" in d])
    fre = np.array([m.data for _, m in got["/paired_registration_node/fre"]])
    last = tfs[-1][1]
    T_est, T_true = transform_to_matrix(last.transform), np.linalg.inv(frames[time_to_ns(last.header.stamp)])
    d_last = diags.get(time_to_ns(last.header.stamp), {})
    n = model.shape[0]
    print("== Tracker -> paired_registration_node (Kabsch), %d fiducials, noise %.2f mm per axis" % (n, sigma * 1e3))
    print(f"   frames answered: {len(tfs)} of {len(frames)} published")
    print("   last frame T_model_tracker, estimated vs truth:")
    print("     translation [m]  est %s" % np.array2string(T_est[:3, 3], precision=5))
    print("                      true %s" % np.array2string(T_true[:3, 3], precision=5))
    for label, T in (("     rotation vector  est", T_est), ("                      true", T_true)):
        print(f"{label} %s" % np.array2string(Rotation.from_matrix(T[:3, :3]).as_rotvec(), precision=5))
    print("     (the translation is the tracker's origin seen from the model, ~1.5 m from the fiducials: a rotation")
    print("      error of a few tenths of a degree moves it by millimetres; the fiducials themselves are far closer)")
    print(f"   error at the fiducial centroid: RMS {math.sqrt(np.mean(np.square(t_err))) * 1e3:.3f} mm, "
          f"max {max(t_err) * 1e3:.3f} mm (sigma/sqrt(N) = {sigma / math.sqrt(n) * 1e3:.3f} mm)")
    print(f"   rotation error: RMS {math.sqrt(np.mean(np.square(r_err))):.4f} deg, max {max(r_err):.4f} deg")
    print(f"   FRE: mean {fre.mean() * 1e3:.3f} mm (expected sqrt(1-2/N)*FLE = "
          f"{math.sqrt(1 - 2 / n) * math.sqrt(3) * sigma * 1e3:.3f} mm)")
    if "tre_expected" in d_last:
        print(f"   expected TRE at the target (0, 0, 0.15) m in the model frame: "
              f"{float(d_last['tre_expected'].strip('[]')) * 1e3:.3f} mm  (FLE {math.sqrt(3) * sigma * 1e3:.3f} mm; "
              "a small FRE does not mean a small error far from the fiducials)")
    return {"residuals": residuals, "fle": math.sqrt(3) * sigma, "t_err": np.array(t_err), "r_err": np.array(r_err)}


def icp_report(got, truth: dict, model_scan: str) -> dict:
    frames = sorted((f["stamp_ns"], f["scan"], np.array(f["T_camera_scan"])) for f in truth["camera"]["frames"])
    tfs = {time_to_ns(m.header.stamp): m for _, m in got["/icp_node/transform"]}
    diags = _status(got["/diagnostics"], "icp_node")
    if not tfs:
        raise DemoError("icp_node published no transform for the depth bag")
    print(f"== Depth camera -> icp_node (point-to-plane against the real scan {model_scan})")
    print("   frame  scan               fitness  RMSE[mm]  iters  latency[ms]  error vs truth")
    rows, motion = [], {}
    for k, (s, scan, T_cs) in enumerate(frames):
        d = diags.get(s)
        if s not in tfs:
            print(f"   {k:5d}  {scan:17s}  " + ("(skipped: newest-scan-only)" if d is None else d["message"]))
            continue
        E = transform_to_matrix(tfs[s].transform) @ T_cs
        if scan == model_scan:
            err = f"{np.linalg.norm(E[:3, 3]) * 1e3:.4f} mm, {_rot_deg(E[:3, :3]):.5f} deg"
            rows.append((k, np.linalg.norm(E[:3, 3]) * 1e3, _rot_deg(E[:3, :3])))
        else:  # another capture: truth unknown up to the Kinect's own motion; show that motion's consistency
            ref = motion.setdefault(scan, E)
            D = np.linalg.inv(ref) @ E
            err = f"(other capture; Kinect motion consistent to {np.linalg.norm(D[:3, 3]) * 1e3:.4f} mm)"
        print(f"   {k:5d}  {scan:17s}  {float(d['fitness']):7.3f}  {float(d['inlier_rmse']) * 1e3:8.3f}  "
              f"{int(d['iterations']):5d}  {float(d['latency_ms']):11.1f}  {err}")
    if not rows:
        raise DemoError(f"no frame of {model_scan} was registered")
    return {"rows": rows, "all": [(k, float(diags[s]["fitness"]), float(diags[s]["inlier_rmse"]))
                                  for k, (s, _, _) in enumerate(frames) if s in tfs and s in diags]}


def arm_report(got, urdf: str, bag_states) -> dict:
    poses = got["/fk_node/ee_pose"]
    if not poses:
        raise DemoError("fk_node published no ee_pose for the arm bag")
    model = model_from_urdf_string(urdf)
    pos, worst = {}, 0.0
    expected = {}
    for stamp, names, p in bag_states:
        pos.update(zip(names, p))
        if all(n in pos for n in model.joint_names):
            expected[stamp] = np.array([pos[n] for n in model.joint_names])
    path = []
    for _, m in poses:
        T = pose_to_matrix(m.pose)
        worst = max(worst, float(np.abs(T - fk_all(model, expected[time_to_ns(m.header.stamp)])[-1]).max()))
        path.append(T[:3, 3])
    path = np.array(path)
    first, last = pose_to_matrix(poses[0][1].pose), pose_to_matrix(poses[-1][1].pose)
    print(f"== Arm -> fk_node (UR5e from the bag's robot_description), {len(poses)} poses for {len(bag_states)} "
          "JointStates")
    for name, T in (("first", first), ("last", last)):
        q = Rotation.from_matrix(T[:3, :3]).as_quat(canonical=True, scalar_first=True)
        print(f"   tool0 in base_link, {name}: xyz {np.array2string(T[:3, 3], precision=4)} m, "
              f"quaternion (w, x, y, z) {np.array2string(q, precision=4)}")
    print(f"   path length {np.linalg.norm(np.diff(path, axis=0), axis=1).sum():.3f} m; "
          f"max |ee_pose - core FK| over all poses {worst:.1e}")
    return {"path": path}


def _read_arm(bag: pathlib.Path):
    from rosbags.highlevel import AnyReader

    urdf, states = None, []
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/robot_description":
                urdf = msg.data
            else:
                states.append((time_to_ns(msg.header.stamp), list(msg.name), list(msg.position)))
    return urdf, states


def plots(out: pathlib.Path, tracker: dict, icp: dict, arm: dict) -> list[pathlib.Path]:
    out.mkdir(parents=True, exist_ok=True)
    files = []
    r = tracker["residuals"] * 1e3
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(np.arange(r.shape[1]), r.mean(axis=0), yerr=r.std(axis=0), capsize=4, color="tab:blue", alpha=0.8)
    ax.axhline(tracker["fle"] * 1e3, color="tab:red", ls="--", label=f"FLE (RMS) {tracker['fle'] * 1e3:.2f} mm")
    ax.set(xlabel="fiducial (marker id)", ylabel="residual [mm]",
           title=f"Paired registration residual per fiducial ({r.shape[0]} frames)")
    ax.legend()
    fig.tight_layout()
    files.append(out / "fiducial_residuals.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    k, dt, dr = np.array(icp["rows"]).T
    floor = 1e-9  # exact registrations would vanish from a log axis
    ax1.semilogy(k, np.maximum(dt, floor), "o-", label="translation [mm]")
    ax1.semilogy(k, np.maximum(dr * 10, floor), "s-", label="rotation [0.1 deg]")
    ax1.axhline(1.0, color="tab:red", ls="--", label="bound: 1 mm / 0.1 deg")
    ax1.set(ylabel="error vs truth (log)", title="ICP on the Kinect frames of the model's own scan")
    ax1.legend(fontsize=8)
    ka, fit, rmse = np.array(icp["all"]).T
    ax2.plot(ka, fit, "o-", label="fitness")
    ax2.plot(ka, rmse * 1e3, "s-", label="inlier RMSE [mm]")
    ax2.set(xlabel="frame", ylabel="all frames")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    files.append(out / "icp_error.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    p = arm["path"]
    fig = plt.figure(figsize=(5.5, 4.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.5)
    ax.scatter(*p[0], color="tab:green", label="start")
    ax.scatter(*p[-1], color="tab:red", label="end")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="UR5e tool0 path in base_link (fk_node)")
    ax.legend()
    fig.tight_layout()
    files.append(out / "tool0_path.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files


def _play_arm(suite: NodeProcess):
    """The arm bag into fk_node, once fk_node has built the robot from the bag's latched robot_description.

    fk_node ignores JointStates until it has a model (as robot_state_publisher does), and building one compiles
    the kinematics loops when numba's cache is cold: on a loaded machine that outlasted the 4 s bag, and fk_node
    answered none of its JointStates. So the latched description goes first (a robot's description is up before its
    joints move) and the demo waits for fk_node's "chain ..." line; the whole bag then follows, its description
    the same text again, which fk_node keeps without rebuilding."""
    play_and_collect(BAGS / "arm", {}, topics=["/robot_description"], timeout=READY_S, settle=0.0)
    said = suite.wait_for_output(r"\[fk_node\]: (chain |rejected robot_description.*)", READY_S)
    if said.group(1) != "chain ":
        raise DemoError(f"fk_node {said.group(1)}")
    return play_and_collect(BAGS / "arm", {"/fk_node/ee_pose": PoseStamped}, timeout=60, settle=1.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=pathlib.Path, default=REPO / "out" / "demo")
    ap.add_argument("--img-dir", type=pathlib.Path, default=None, help="where the PNGs go (default: --out)")
    ap.add_argument("--data-dir", type=pathlib.Path, default=None,
                    help="folder of the real scans (default: $RBOT_DATA_DIR, else the repository's data/pcl)")
    args = ap.parse_args(argv)
    t_start = time.monotonic()
    args.out.mkdir(parents=True, exist_ok=True)
    truths = {b: json.loads((BAGS / f"{b}.truth.json").read_text()) for b in ("tracker", "depth", "arm")}
    model_scan = "kinect_seq_0.pcd"
    try:
        model_path = args.data_dir / model_scan if args.data_dir else data_file(model_scan)
    except DataFileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not model_path.is_file():
        print(f"error: {model_path} is not a file (--data-dir)", file=sys.stderr)
        return 2
    sigma = truths["tracker"]["tracker"]["noise_sigma_per_axis_m"]
    params = args.out / "demo_params.yaml"
    params.write_text(PARAMS.format(fle=math.sqrt(3) * sigma, model=model_path))
    # No remaps: rbot-bringup wires its nodes to the bags' (conventional) topic names itself.
    argv_bringup = [sys.executable, "-m", "rbot_bringup.bringup", str(params)]
    print(f"rbot demo: rbot-bringup {params.relative_to(REPO) if params.is_relative_to(REPO) else params} "
          f"(ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']})")
    suite = NodeProcess(argv_bringup, name="rbot-bringup").start()
    try:
        suite.wait_for_output(r"composed in one process", READY_S)
        suite.wait_for_output(r"model prepared", READY_S)
        got_tracker = play_and_collect(BAGS / "tracker", {
            "/paired_registration_node/transform": TransformStamped, "/paired_registration_node/fre": Float64,
            "/diagnostics": DiagnosticArray}, timeout=60, settle=1.0)
        # A quarter of real time, so that every scan is registered on a shared 2-core machine
        # (the 10 Hz figure is in benchmarks/bench_nodes.py).
        got_depth = play_and_collect(BAGS / "depth", {"/icp_node/transform": TransformStamped,
                                                       "/diagnostics": DiagnosticArray},
                                     rate=0.25, timeout=60, settle=2.0)
        got_arm = _play_arm(suite)
    except Exception as exc:
        print(f"error: {exc}\n{suite.describe()}", file=sys.stderr)
        return 1
    finally:
        code = suite.stop(10.0)
    if code not in (0, None):
        print(f"error: rbot-bringup exited with {code}\n{suite.describe()}", file=sys.stderr)
        return 1
    print()
    try:
        tr = tracker_report(got_tracker, truths["tracker"])
        print()
        ic = icp_report(got_depth, truths["depth"], model_scan)
        print()
        urdf, states = _read_arm(BAGS / "arm")
        ar = arm_report(got_arm, urdf, states)
    except DemoError as exc:
        print(f"error: {exc}\n{suite.describe()}", file=sys.stderr)
        return 1
    files = plots(args.img_dir or args.out, tr, ic, ar)
    print()
    for section, failure in ((calibration_section, CalibrationDemoError), (accuracy_section, AccuracyDemoError)):
        try:
            lines, png = section(args.out, args.img_dir or args.out)
        except failure as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print("\n".join(lines))
        files.append(png)
        print()
    print("plots: " + ", ".join(str(f.relative_to(REPO) if f.is_relative_to(REPO) else f) for f in files))
    print(f"demo finished in {time.monotonic() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
