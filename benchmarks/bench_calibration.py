"""Hand-eye calibration on both set-ups: rbot's refined result against OpenCV's closed forms and the truth.

    .venv/bin/python benchmarks/bench_calibration.py [--trials 200] [--samples 20] [--setups eye_to_hand eye_in_hand]
        [--weights reported|estimated]

Each trial is a seeded set of rbot_calibration.simulate (a tracker seeing a marker on the flange, or a depth camera
on the flange seeing a target; ``wide``, ``narrow`` = poorly excited, ``spoiled`` = two stations with a bad robot
pose). Each reading carries the covariance its registration reports (the sensor's point noise through the rigid
fit: rbot_calibration.reading_noise), and rbot weights by it (``--weights estimated``: as for samples without one, a
CSV file's, one covariance estimated from the residuals). OpenCV 5's calibrateHandEye (Tsai, Park, Horaud,
Daniilidis) and calibrateRobotWorldHandEye (Shah, Li) get
the same samples with the spoiled stations removed; rbot gets them all and sets aside what it finds. Printed per
kind of set: the median error of X and Y against the truth (rotation °, translation mm) of OpenCV's best method
for that figure, of rbot's refinement and the ratio (rbot / best; at most 1 is the goal), then the outlier test:
good stations set aside on clean sets (and the rate the bound promises), spoiled stations caught beside the number
the spoils' size against the noise lets the bound catch (:func:`catchable`), and the chi-square coverage of the
refined covariance.
"""
from __future__ import annotations

import argparse
import math
import os
import time

import cv2
import numpy as np
from scipy.stats import chi2, f, ncx2

from rbot_calibration import calibrate, refine
from rbot_calibration import closed_form as cf
from rbot_calibration.calibrate import FALSE_REJECTION, FRAME, _reading_noise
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


def catchable(s) -> list[float]:
    """The chance that the outlier test sets aside each of ``s``'s spoiled stations, from each spoil's size
    against the noise. Spoiling the robot pose by ``ξ`` moves the station's residual by ``δ = Ad(X⁻¹) ξ`` (in the
    marker's frame; ``Ad(B) δ`` in the target's); judged against the fit of the good stations, its ``d²`` is then
    noncentral chi-square(6, λ) with ``λ = δᵀ (Σ + J H⁻¹ Jᵀ)⁻¹ δ`` (``Σ`` its reading's covariance, ``J`` its
    Jacobian, ``H`` the good stations' normal matrix), and it is beyond the bound with probability
    ``P(χ²₆(λ) > bound)``."""
    frame = FRAME[s.setup]
    B = s.readings if s.setup == "eye_to_hand" else se3.inverse(s.readings)
    noise = _reading_noise(s.readings, s.covariances)
    J = refine._jacobian(s.A, B, s.X, s.Y, np.ones(6), frame).reshape(len(B), 6, 12)
    good = np.setdiff1d(np.arange(len(B)), s.spoiled)
    H = np.einsum("nki,nkl,nlj->ij", J[good], np.linalg.inv(noise[good]), J[good])
    bound = 6.0 * f.ppf(1.0 - FALSE_REJECTION / len(B), 6, 6 * (len(B) - 1) - 12)
    out = []
    for k in s.spoiled:
        d = se3.adjoint(se3.inverse(s.X)) @ s.spoils[k]
        d = d if frame == "child" else se3.adjoint(B[k]) @ d
        lam = d @ np.linalg.solve(noise[k] + J[k] @ np.linalg.solve(H, J[k].T), d)
        out.append(float(ncx2.sf(bound, 6, lam)))
    return out


def run(setup: str, kind: str, trials: int, n: int, weights: str = "reported") -> dict:
    cv_err = {m: [] for m in CV}
    ours, aside_good, caught, inside, t_ours, can = [], [], [], [], [], 0.0
    for trial in range(trials):
        s = sample_set(setup, kind, seed=7000 + trial, n=n)
        keep = np.setdiff1d(np.arange(n), s.spoiled)
        B = s.readings if setup == "eye_to_hand" else se3.inverse(s.readings)
        for m in CV:
            cv_err[m].append(errors(*opencv(m, s.A[keep], B[keep]), s))
        t0 = time.perf_counter()
        res = calibrate(s.A, s.readings, setup=setup, method="park", leave_one_out=False,
                        covariance=s.covariances if weights == "reported" else None)
        t_ours.append(time.perf_counter() - t0)
        can += sum(catchable(s))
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
            "inside": np.mean(inside), "ms": 1e3 * np.median(t_ours), "n": n, "catchable": can}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--setups", nargs="+", default=["eye_to_hand", "eye_in_hand"])
    ap.add_argument("--weights", choices=("reported", "estimated"), default="reported",
                    help="weight by each reading's reported covariance, or by one estimated from the residuals")
    args = ap.parse_args()
    print(f"hand-eye calibration: {args.trials} seeded sets of {args.samples} stations per kind; median error vs "
          f"truth; {args.weights} weights; load {os.getloadavg()[0]:.1f}")
    print(f"{'set':22s} " + " ".join(f"{f:>22s}" for f in FIGURES) + f" {'good aside':>11s} {'caught':>7s} "
          f"{'catchable':>9s} {'99% cover':>9s} {'ms':>6s}")
    worst = 0.0
    for setup in args.setups:
        for kind in KINDS:
            r = run(setup, kind, args.trials, args.samples, args.weights)
            ratio = r["ours"] / r["best"]
            worst = max(worst, ratio.max())
            cells = [f"{o:.4f}/{b:.4f}={q:.2f}" for o, b, q in zip(r["ours"], r["best"], ratio)]
            good = r["aside_good"].sum() / (args.trials * (args.samples - r["n_spoiled"]))
            caught = f"{r['caught'].sum()}/{args.trials * r['n_spoiled']}" if r["n_spoiled"] else "-"
            can = f"{r['catchable']:.1f}" if r["n_spoiled"] else "-"
            print(f"{setup + ' ' + kind:22s} " + " ".join(f"{c:>22s}" for c in cells) +
                  f" {100 * good:10.2f}% {caught:>7s} {can:>9s} {r['inside']:9.2f} {r['ms']:6.1f}")
            print(f"{'':22s} " + " ".join(f"{'(best: ' + b + ')':>22s}" for b in r["best_name"]))
    print(f"cells: rbot refined / OpenCV's best = ratio; worst ratio {worst:.2f}. 'good aside': good stations set "
          f"aside; the bound promises at most {100 * FALSE_REJECTION / args.samples:.2f}% of them "
          f"({FALSE_REJECTION:.0%} of clean sets lose one); 'catchable': spoiled stations the bound can be expected "
          "to catch given each spoil's size against the noise (noncentral chi-square)")


if __name__ == "__main__":
    main()
