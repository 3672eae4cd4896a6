"""Hand-eye calibration on both set-ups: rbot's refined result against OpenCV's closed forms and the truth.

    .venv/bin/python benchmarks/bench_calibration.py [--trials 40] [--samples 20] [--setups eye_to_hand eye_in_hand]

Each trial is a seeded set of rbot_calibration.simulate (a tracker seeing a marker on the flange, or a depth camera
on the flange seeing a target; ``wide``, ``narrow`` = poorly excited, ``spoiled`` = two stations with a bad robot
pose). OpenCV 5's calibrateHandEye (Tsai, Park, Horaud, Daniilidis) and calibrateRobotWorldHandEye (Shah, Li) get
the same samples with the spoiled stations removed; rbot gets them all and sets aside what it finds. Printed per
kind of set: the median error of X and Y against the truth (rotation °, translation mm) of OpenCV's best method
for that figure, of rbot's refinement and the ratio (rbot / best; at most 1 is the goal), then the outlier test:
good stations set aside on clean sets (and the rate the bound promises), spoiled stations caught, and the
chi-square coverage of the refined covariance.
"""
from __future__ import annotations

import argparse
import math
import os
import time

import cv2
import numpy as np
from scipy.stats import chi2

from rbot_calibration import calibrate
from rbot_calibration import closed_form as cf
from rbot_calibration.calibrate import FALSE_REJECTION
from rbot_calibration.simulate import KINDS, sample_set
from rbot_geometry import se3

CV = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
      "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS, "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
      "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
FIGURES = ("X rot °", "X mm", "Y rot °", "Y mm")


def _cv(T):
    return list(T[:, :3, :3]), [t.reshape(3, 1) for t in T[:, :3, 3]]


def opencv(method: str, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's (X, Y) of ``A X = Y B`` (B as calibrate uses it: the reading, inverted for eye-in-hand): its
    calibrateHandEye solves A X C = const with C = B⁻¹; its calibrateRobotWorldHandEye takes A and B as they are."""
    if method in ("shah", "li"):
        Rx, tx, Ry, ty = cv2.calibrateRobotWorldHandEye(*_cv(A), *_cv(B), method=CV[method])
        return se3.from_rotation_translation(Rx, tx.ravel()), se3.from_rotation_translation(Ry, ty.ravel())
    R, t = cv2.calibrateHandEye(*_cv(A), *_cv(se3.inverse(B)), method=CV[method])
    X = se3.from_rotation_translation(R, t.ravel())
    return X, cf.y_from_x(A, B, X)


def errors(X, Y, s) -> np.ndarray:
    """(4,) X rotation °, X translation mm, Y rotation °, Y translation mm against the truth."""
    out = []
    for T, T_true in ((X, s.X), (Y, s.Y)):
        d = se3.log(se3.inverse(T_true) @ T)
        out += [math.degrees(np.linalg.norm(d[:3])), 1e3 * np.linalg.norm(d[3:])]
    return np.array(out)


def run(setup: str, kind: str, trials: int, n: int) -> dict:
    cv_err = {m: [] for m in CV}
    ours, aside_good, caught, inside, t_ours = [], [], [], [], []
    for trial in range(trials):
        s = sample_set(setup, kind, seed=7000 + trial, n=n)
        keep = np.setdiff1d(np.arange(n), s.spoiled)
        B = s.readings if setup == "eye_to_hand" else se3.inverse(s.readings)
        for m in CV:
            cv_err[m].append(errors(*opencv(m, s.A[keep], B[keep]), s))
        t0 = time.perf_counter()
        res = calibrate(s.A, s.readings, setup=setup, method="park", leave_one_out=False)
        t_ours.append(time.perf_counter() - t0)
        ours.append(errors(res.X, res.Y, s))
        aside = {b.index for b in res.bad_samples}
        aside_good.append(len(aside - set(s.spoiled)))
        caught.append(len(aside & set(s.spoiled)))
        e = np.concatenate([se3.log(se3.inverse(res.X) @ s.X), se3.log(se3.inverse(res.Y) @ s.Y)])
        inside.append(float(e @ np.linalg.solve(res.covariance, e) <= chi2.ppf(0.99, 12)))
    med = {m: np.median(np.array(v), axis=0) for m, v in cv_err.items()}
    best = np.min(np.array(list(med.values())), axis=0)
    best_name = [min(med, key=lambda m: med[m][k]) for k in range(4)]
    return {"best": best, "best_name": best_name, "ours": np.median(np.array(ours), axis=0),
            "aside_good": np.array(aside_good), "caught": np.array(caught), "n_spoiled": len(s.spoiled),
            "inside": np.mean(inside), "ms": 1e3 * np.median(t_ours), "n": n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--setups", nargs="+", default=["eye_to_hand", "eye_in_hand"])
    args = ap.parse_args()
    print(f"hand-eye calibration: {args.trials} seeded sets of {args.samples} stations per kind; median error vs "
          f"truth; load {os.getloadavg()[0]:.1f}")
    print(f"{'set':22s} " + " ".join(f"{f:>22s}" for f in FIGURES) + f" {'good aside':>11s} {'caught':>7s} "
          f"{'99% cover':>9s} {'ms':>6s}")
    worst = 0.0
    for setup in args.setups:
        for kind in KINDS:
            r = run(setup, kind, args.trials, args.samples)
            ratio = r["ours"] / r["best"]
            worst = max(worst, ratio.max())
            cells = [f"{o:.4f}/{b:.4f}={q:.2f}" for o, b, q in zip(r["ours"], r["best"], ratio)]
            good = r["aside_good"].sum() / (args.trials * (args.samples - r["n_spoiled"]))
            caught = f"{r['caught'].sum()}/{args.trials * r['n_spoiled']}" if r["n_spoiled"] else "-"
            print(f"{setup + ' ' + kind:22s} " + " ".join(f"{c:>22s}" for c in cells) +
                  f" {100 * good:10.2f}% {caught:>7s} {r['inside']:9.2f} {r['ms']:6.1f}")
            print(f"{'':22s} " + " ".join(f"{'(best: ' + b + ')':>22s}" for b in r["best_name"]))
    print(f"cells: rbot refined / OpenCV's best = ratio; worst ratio {worst:.2f}. 'good aside': good stations set "
          f"aside; the bound promises at most {100 * FALSE_REJECTION / args.samples:.2f}% of them "
          f"({FALSE_REJECTION:.0%} of clean sets lose one)")


if __name__ == "__main__":
    main()
