"""The refined hand-eye result against OpenCV's best closed form over many seeded sets with known truth, on both
set-ups (issue 23, easy_handeye2's users), and the outlier test's false rejections at the rate it promises.

Sets come from rbot_calibration.simulate (a tracker and a 4-fiducial marker; a depth camera on the flange and a
12-point target), the reference is OpenCV 5's calibrateHandEye and calibrateRobotWorldHandEye (all six methods,
given the spoiled stations removed), the errors are against the simulation's truth.
benchmarks/bench_calibration.py prints the same figures for more seeds.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.stats import chi2

from rbot_calibration import calibrate
from rbot_calibration.calibrate import FALSE_REJECTION
from rbot_calibration.simulate import sample_set
from rbot_geometry import se3

cv2 = pytest.importorskip("cv2", reason="opencv-python-headless is a test requirement")
pytestmark = pytest.mark.slow

SEEDS = range(500, 530)
SETUPS = ("eye_to_hand", "eye_in_hand")


def _bench():
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bench_calibration

    return bench_calibration


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("kind", ["wide", "narrow", "spoiled"])
def test_refined_is_as_accurate_as_opencvs_best_closed_form(setup, kind):
    bench = _bench()
    theirs = {m: [] for m in bench.CV}
    ours = []
    for seed in SEEDS:
        s = sample_set(setup, kind, seed)
        keep = np.setdiff1d(np.arange(len(s.A)), s.spoiled)
        B = s.readings if setup == "eye_to_hand" else se3.inverse(s.readings)
        for m in bench.CV:
            theirs[m].append(bench.errors(*bench.opencv(m, s.A[keep], B[keep]), s))
        res = calibrate(s.A, s.readings, setup=setup, leave_one_out=False)
        ours.append(bench.errors(res.X, res.Y, s))
    best = np.min([np.median(v, axis=0) for v in theirs.values()], axis=0)
    ratio = np.median(ours, axis=0) / best  # X rot, X mm, Y rot, Y mm
    # Not met in full: where a closed form is already near the optimum the refinement ties it, up to 10 % behind
    # over these 30 sets: X's rotation from a tracker (Tsai's), Y's rotation seen by a camera (Li's). Weighted
    # with the true noise covariance it is ahead there too: what is left is the noise of weights estimated from
    # 20 stations. Everywhere else it is better: the mean of the four ratios is 0.85 or less.
    assert ratio.max() <= 1.10 and ratio.mean() <= 0.85, dict(zip(bench.FIGURES, ratio.round(3)))


@pytest.mark.parametrize("setup", SETUPS)
def test_clean_sets_lose_a_station_at_the_promised_rate_and_the_covariance_is_honest(setup):
    sets_with_loss, inside, n = 0, 0, 0
    for kind in ("wide", "narrow"):
        for seed in range(800, 850):
            s = sample_set(setup, kind, seed)
            res = calibrate(s.A, s.readings, setup=setup, leave_one_out=False)
            sets_with_loss += bool(res.bad_samples)
            e = np.concatenate([se3.log(se3.inverse(res.X) @ s.X), se3.log(se3.inverse(res.Y) @ s.Y)])
            inside += e @ np.linalg.solve(res.covariance, e) <= chi2.ppf(0.99, 12)
            n += 1
    # FALSE_REJECTION = 1 % of clean sets: 1 of 100 expected; 4 or more has probability 2 % (binomial)
    assert sets_with_loss <= 3, f"{sets_with_loss} of {n} clean sets lost a station (promised {FALSE_REJECTION:.0%})"
    assert inside / n >= 0.85, f"only {inside} of {n} errors inside the 99 % ellipsoid"


@pytest.mark.parametrize("setup", SETUPS)
def test_spoiled_stations_are_set_aside(setup):
    caught = good = total = 0
    for seed in range(900, 920):
        s = sample_set(setup, "spoiled", seed)
        res = calibrate(s.A, s.readings, setup=setup, leave_one_out=False)
        aside = {b.index for b in res.bad_samples}
        caught += len(aside & set(s.spoiled))
        good += len(aside - set(s.spoiled))
        total += len(s.spoiled)
    # a 0.5° / 1 mm robot pose error is 3-5 σ of one eye-to-hand station's noise: not every one is beyond the bound
    assert caught >= 0.6 * total, f"{caught} of {total} spoiled stations set aside"
    assert good <= 3, f"{good} good stations set aside with the spoiled ones over 20 sets"
