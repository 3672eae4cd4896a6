"""The demo's calibration section: the calibration bag replayed through fk_node and handeye_node.

fk_node turns the bag's UR5e joint states into ``T_base_tool0``; handeye_node pairs them with the tracker's
marker fiducials whenever the arm is still, solves ``T_base_tracker`` and ``T_flange_marker``, and says which
samples it set aside.  The report compares the result with rbot-sim-calibration's truth and with its own 3σ
bounds, and every closed form on the same samples; ``calibration.png`` shows the residual of every sample and
the error of each estimated component against its 3σ bound.
"""
from __future__ import annotations

import json
import math
import pathlib
import sys
import time

import numpy as np
import yaml

from rbot_calibration import calibrate
from rbot_calibration.bag_samples import samples_from_bag
from rbot_geometry import se3
from rbot_testing.playback import bag_cli
from rbot_testing.processes import NodeProcess
from rbot_testing.services import call_trigger

REPO = pathlib.Path(__file__).resolve().parents[1]
BAG = REPO / "tests" / "fixtures" / "bags" / "calibration"
COMPONENTS = [f"{u} {c}" for u in ("X", "Y") for c in ("rot x", "rot y", "rot z", "x", "y", "z")]


class CalibrationDemoError(RuntimeError):
    pass


def _trigger(service: str) -> str:
    resp = call_trigger(service)
    if resp is None or not resp.success:
        raise CalibrationDemoError(f"{service}: {resp.message if resp else 'no answer'}")
    return resp.message


def _run_nodes(result: pathlib.Path) -> str:
    ros = ["--ros-args"]
    fk = NodeProcess([sys.executable, "-m", "rbot_kinematics.nodes.fk_node", *ros, "-p", "model_path:=ur5e"],
                     name="fk_node").start()
    he = NodeProcess([sys.executable, "-m", "rbot_calibration.nodes.handeye_node", *ros,
                      "-p", "sensor_source:=fiducials", "-p", f"result_path:={result}",
                      "-r", "~/robot_pose:=/fk_node/ee_pose", "-r", "~/sensor_fiducials:=/tracker/marker_fiducials",
                      "-r", "~/sensor_model:=/tracker/marker_model"], name="handeye_node").start()
    try:
        fk.wait_for_output(r"\bready\b", 60)
        he.wait_for_output("handeye_node ready", 60)
        time.sleep(2.0)  # discovery between the two nodes
        play = NodeProcess(bag_cli("play", BAG, "--wait-for-subscribers", "1", "--topics", "/joint_states",
                                   "/tracker/marker_fiducials", "/tracker/marker_model"), name="rbot-bag play").start()
        if play.wait(timeout=120) != 0:
            raise CalibrationDemoError(f"rbot-bag play failed:\n{play.describe()}")
        time.sleep(1.0)
        message = _trigger("/handeye_node/compute")
        _trigger("/handeye_node/save")
        return message
    finally:
        he.stop(10.0)
        fk.stop(10.0)


def _err(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    d = se3.log(se3.inverse(T_true) @ T_est)
    return math.degrees(np.linalg.norm(d[:3])), 1e3 * np.linalg.norm(d[3:])


def calibration_section(out: pathlib.Path, img_dir: pathlib.Path) -> tuple[list[str], pathlib.Path]:
    """Run the section; returns the report's lines and the PNG written to ``img_dir``."""
    truth = json.loads((BAG.parent / "calibration.truth.json").read_text())
    X_true, Y_true = np.array(truth["T_flange_marker"]), np.array(truth["T_base_tracker"])
    result = out / "calibration.yaml"
    message = _run_nodes(result)
    doc = yaml.safe_load(result.read_text())
    X, Y = np.array(doc["T_flange_marker"]["matrix"]), np.array(doc["T_base_tracker"]["matrix"])
    e = np.concatenate([se3.log(se3.inverse(X) @ X_true), se3.log(se3.inverse(Y) @ Y_true)])
    std = np.sqrt(np.diag(np.array(doc["covariance"])))
    lines = [f"calibration (handeye_node on the calibration bag): {message}",
             "  T_flange_marker error %.4f° / %.3f mm, T_base_tracker error %.4f° / %.3f mm" % (*_err(X, X_true),
                                                                                              *_err(Y, Y_true)),
             f"  every component within 3σ: {bool(np.all(np.abs(e) <= 3 * std))} (largest |error|/σ "
             f"{np.max(np.abs(e) / std):.2f}); set aside: {[b['index'] for b in doc['bad_samples']]} "
             f"(the simulator spoiled stations {truth['bad_stations']})",
             f"  leave-one-out consistency {doc['loo_rot_deg']:.4f}° / {doc['loo_trans_mm']:.3f} mm"]
    A, B = samples_from_bag(BAG, "/joint_states", "/tracker/marker_fiducials")
    lines.append("  closed forms on the same samples, then refined (T_base_tracker error):")
    for method in ("tsai", "park", "horaud", "daniilidis", "shah", "li"):
        res = calibrate(A, B, method=method, leave_one_out=False)
        lines.append(f"    {method:10s} closed form %.4f° / %.3f mm, refined %.4f° / %.3f mm"
                     % (*_err(res.Y_closed_form, Y_true), *_err(res.Y, Y_true)))
    return lines, _plot(img_dir, doc, e, std)


def _plot(out: pathlib.Path, doc: dict, e: np.ndarray, std: np.ndarray) -> pathlib.Path:
    import matplotlib.pyplot as plt

    bad = {b["index"] for b in doc["bad_samples"]}
    rot, trans = np.array(doc["residual_rot_deg"]), np.array(doc["residual_trans_mm"])
    colors = ["tab:red" if i in bad else "tab:blue" for i in range(len(rot))]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    axes[0].bar(np.arange(len(trans)), trans, color=colors)
    axes[0].set_xlabel("sample (red: set aside)")
    axes[0].set_ylabel("residual (mm)")
    axes[0].set_title("handeye_node: residual per sample")
    scale = np.array([180 / math.pi] * 3 + [1e3] * 3 + [180 / math.pi] * 3 + [1e3] * 3)
    x = np.arange(12)
    axes[1].bar(x, np.abs(e) * scale, color="tab:green", label="|error| vs truth")
    axes[1].plot(x, 3 * std * scale, "k_", markersize=18, mew=2, label="3σ (reported)")
    axes[1].set_xticks(x, COMPONENTS, rotation=60, fontsize=7)
    axes[1].set_ylabel("° (rot) or mm")
    axes[1].set_title("error of each component vs its 3σ bound")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    path = out / "calibration.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
