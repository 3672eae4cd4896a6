"""Kinematics speed, side by side with pinocchio and modern_robotics in one process, on the UR5e.

    .venv/bin/python benchmarks/bench_kinematics.py [--repeat 15]

Cases (targets from issue 3):
  fk1    one FK call, all 8 frames of the UR5e                       target <= 30 us
  batch  FK of all frames over 10,000 configurations, per config     target <= 3 us
  jac    one space Jacobian                                          target <= 50 us
Peers: pinocchio (forwardKinematics + updateFramePlacements; computeJointJacobians + getFrameJacobian(WORLD))
built from the same ur5e.urdf, and modern_robotics (FKinSpace gives the tip only; JacobianSpace).  Pinocchio has
no batch API in Python, so its batch figure is a Python loop (as a user would write it); modern_robotics' batch is
timed on 1,000 configurations and reported per configuration.
Times are the median over ``--repeat`` timeit runs (the best run is shown in brackets).  The machine is shared: the 1-min load average is printed.
ratio = peer time / rbot time (> 1: rbot is faster).
"""
from __future__ import annotations

import argparse
import os
import statistics
import timeit

import modern_robotics as mr
import numpy as np
import pinocchio as pin

from rbot_kinematics import poe
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import data_path


BEST: dict[int, float] = {}


def median_us(fn, number: int, repeat: int) -> float:
    """Median time per call in µs over ``repeat`` runs of ``number`` calls; the best run goes to BEST[id(fn)]."""
    runs = timeit.Timer(fn).repeat(repeat=repeat, number=number)
    BEST[id(fn)] = min(runs) / number * 1e6
    return statistics.median(runs) / number * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    rep = args.repeat

    model = load_model("ur5e")
    pm = pin.buildModelFromXML(data_path("ur5e.urdf").read_text())
    pd = pm.createData()
    tip = pm.getFrameId("tool0")
    S, M = np.array(model.screw_axes), np.array(model.M)
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, 6)
    Q = rng.uniform(-np.pi, np.pi, (10_000, 6))

    # sanity: the three agree before we time them (pinocchio's Jacobian is [v; ω])
    pin.framesForwardKinematics(pm, pd, q)
    assert np.allclose(poe.fk_all(model, q)[-1], pd.oMf[tip].homogeneous, atol=1e-12)
    assert np.allclose(poe.fk_all(model, q)[-1], mr.FKinSpace(M, S, q), atol=1e-12)
    pin.computeJointJacobians(pm, pd, q)
    Jp = pin.getFrameJacobian(pm, pd, tip, pin.ReferenceFrame.WORLD)
    assert np.allclose(poe.jacobian_space(model, q), np.vstack([Jp[3:], Jp[:3]]), atol=1e-12)

    def pin_fk(qq=q):
        pin.forwardKinematics(pm, pd, qq)
        pin.updateFramePlacements(pm, pd)

    def pin_batch():
        for qq in Q:
            pin.forwardKinematics(pm, pd, qq)
            pin.updateFramePlacements(pm, pd)

    def pin_jac():
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        return pin.getFrameJacobian(pm, pd, tip, pin.ReferenceFrame.WORLD)

    Q1k = Q[:1000]

    def mr_batch():
        for qq in Q1k:
            mr.FKinSpace(M, S, qq)

    rows = []

    def fk1():
        return poe.fk_all(model, q)

    def fkN():
        return poe.fk_all(model, Q)

    def jac():
        return poe.jacobian_space(model, q)

    ours = median_us(fk1, 2000, rep)
    rows.append(("fk1   one FK, all frames [us]", 30.0, ours, BEST[id(fk1)],
                 [("pinocchio", median_us(pin_fk, 5000, rep)), ("modern_robotics (tip only)",
                                                                median_us(lambda: mr.FKinSpace(M, S, q), 300, rep))]))
    ours = median_us(fkN, 3, rep) / len(Q)
    rows.append(("batch FK x 10,000, per config [us]", 3.0, ours, BEST[id(fkN)] / len(Q),
                 [("pinocchio (Python loop)", median_us(pin_batch, 1, max(3, rep // 3)) / len(Q)),
                  ("modern_robotics (loop, tip only)", median_us(mr_batch, 1, max(3, rep // 3)) / len(Q1k))]))
    ours = median_us(jac, 2000, rep)
    rows.append(("jac   one space Jacobian [us]", 50.0, ours, BEST[id(jac)],
                 [("pinocchio", median_us(pin_jac, 5000, rep)),
                  ("modern_robotics", median_us(lambda: mr.JacobianSpace(S, q), 300, rep))]))
    ours_b = median_us(lambda: poe.jacobian_body(model, q), 2000, rep)

    print(f"rbot_kinematics benchmark, UR5e, median of {rep} runs; load average (1 min) {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores")
    print("times are medians (best run in brackets); ratios use the medians")
    for title, target, t, best, peers in rows:
        verdict = "ok" if t <= target else "OVER TARGET (median)" + (", best run ok" if best <= target else "")
        print(f"{title:<38} rbot {t:9.2f} [{best:7.2f}]   target <= {target:g}  {verdict}")
        for name, tp in peers:
            print(f"    {name:<34} {tp:9.2f}   ratio peer/rbot {tp / t:7.2f}")
    print(f"{'jac_b one body Jacobian [us]':<38} rbot {ours_b:9.2f}")


if __name__ == "__main__":
    main()
