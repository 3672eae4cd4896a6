"""Hand-eye calibration: accuracy against the truth and agreement with OpenCV, per method, and time per solve.

    .venv/bin/python benchmarks/bench_calibration.py [--trials 50] [--samples 20]

Each trial simulates an eye-to-hand cell (rbot_sim.calibration_scenario's UR5e stations, its 4-fiducial marker
with FLE 0.25 mm per axis, the tracker's pose of the marker from rbot_registration's paired core, 20 µrad joint
noise; no spoiled stations), then solves it with every closed form (ours and OpenCV's on the same samples) and
with our refinement.  Printed per method: median and p95 error of ``T_base_tracker`` against the truth (degrees,
mm), the largest difference from OpenCV's answer, the chi-square coverage of the refined covariance (fraction of
trials whose 12-d error is inside the 99 % ellipsoid), and the median time per solve beside OpenCV's.
"""
from __future__ import annotations

import argparse
import math
import resource
import time

import cv2
import numpy as np
from scipy.stats import chi2

from rbot_calibration import calibrate
from rbot_calibration import closed_form as cf
from rbot_geometry import se3
from rbot_registration.paired import register_paired
from rbot_sim.calibration_scenario import make_scenario

CV_HAND_EYE = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK,
               "horaud": cv2.CALIB_HAND_EYE_HORAUD, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
CV_ROBOT_WORLD = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def _samples(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    sc = make_scenario(seed=seed, stations=n, bad=0)
    rng = np.random.default_rng(seed)
    A, B = [], []
    for k, q in enumerate(sc.stations):
        pts = sc.fiducials_in_tracker(q, k, True, rng)
        A.append(sc.T_base_flange(sc.reported_joints(q, k, True, rng)))
        B.append(se3.inverse(register_paired(sc.marker_fiducials, pts).T_model_measured))
    return np.array(A), np.array(B), sc.T_flange_marker, sc.T_base_tracker


def _err(T, T_true) -> tuple[float, float]:
    d = se3.log(se3.inverse(T_true) @ T)
    return math.degrees(np.linalg.norm(d[:3])), 1e3 * np.linalg.norm(d[3:])


def _cv(T):
    return list(T[:, :3, :3]), [t.reshape(3, 1) for t in T[:, :3, 3]]


def _opencv(method: str, A, B) -> tuple[np.ndarray, float]:
    """OpenCV's (X or Y as ours, seconds): our A X = Y B is its eye-in-hand A X C = const with C = B⁻¹, and its
    robot-world A X = Z B as it is."""
    t0 = time.perf_counter()
    if method in CV_HAND_EYE:
        R, t = cv2.calibrateHandEye(*_cv(A), *_cv(se3.inverse(B)), method=CV_HAND_EYE[method])
        X = se3.from_rotation_translation(R, t.ravel())
        dt = time.perf_counter() - t0
        return cf.y_from_x(A, B, X), dt
    _, _, R, t = cv2.calibrateRobotWorldHandEye(*_cv(A), *_cv(B), method=CV_ROBOT_WORLD[method])
    return se3.from_rotation_translation(R, t.ravel()), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--samples", type=int, default=20)
    args = ap.parse_args()
    methods = list(CV_HAND_EYE) + list(CV_ROBOT_WORLD)
    rows = {m: {"ours": [], "cv": [], "diff": [], "refined": [], "t_ours": [], "t_cv": [], "inside": []}
            for m in methods}
    bound = chi2.ppf(0.99, 12)
    for trial in range(args.trials):
        A, B, X_true, Y_true = _samples(1000 + trial, args.samples)
        for m in methods:
            t0 = time.perf_counter()
            res = calibrate(A, B, method=m, reject_outliers=False, leave_one_out=False)
            rows[m]["t_ours"].append(time.perf_counter() - t0)
            Y_cv, dt = _opencv(m, A, B)
            rows[m]["t_cv"].append(dt)
            rows[m]["ours"].append(_err(res.Y_closed_form, Y_true))
            rows[m]["cv"].append(_err(Y_cv, Y_true))
            rows[m]["diff"].append(_err(res.Y_closed_form, Y_cv))
            rows[m]["refined"].append(_err(res.Y, Y_true))
            e = np.concatenate([se3.log(se3.inverse(res.X) @ X_true), se3.log(se3.inverse(res.Y) @ Y_true)])
            rows[m]["inside"].append(float(e @ np.linalg.solve(res.covariance, e) <= bound))
    print(f"hand-eye calibration, {args.trials} trials of {args.samples} samples; T_base_tracker error vs truth "
          "(median / p95: degrees, mm)")
    print(f"{'method':11s} {'ours closed form':>26s} {'OpenCV':>26s} {'max |ours-OpenCV|':>22s} "
          f"{'ours refined':>26s} {'3σ cover':>9s} {'solve ms ours/cv':>17s}")
    for m in methods:
        r = {k: np.array(v) for k, v in rows[m].items()}

        def stat(a):
            return f"{np.median(a[:, 0]):.4f}/{np.percentile(a[:, 0], 95):.4f}° {np.median(a[:, 1]):.3f}/" \
                   f"{np.percentile(a[:, 1], 95):.3f}mm"
        diff = f"{r['diff'][:, 0].max():.1e}° {r['diff'][:, 1].max():.1e}mm"
        print(f"{m:11s} {stat(r['ours']):>26s} {stat(r['cv']):>26s} {diff:>22s} {stat(r['refined']):>26s} "
              f"{r['inside'].mean():9.2f} {1e3 * np.median(r['t_ours']):7.2f}/{1e3 * np.median(r['t_cv']):.2f}")
    print("(ours refined: our Gauss-Newton on SE(3) over all samples, started from that closed form; "
          "'solve ms ours' includes the refinement and the covariance)")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss:.0f} MiB (one process: ours and OpenCV)")


if __name__ == "__main__":
    main()
