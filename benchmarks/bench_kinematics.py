"""Kinematics speed and memory, side by side with pinocchio (and modern_robotics) in one run.

    .venv/bin/python benchmarks/bench_kinematics.py [--repeat 25]

Cases (targets from issue 14 §3), each timed for rbot and its peer in the same process, same schedule:
  fk1    one FK call on the UR5e, all 8 frames                      target <= 5 us
  batch  FK of all frames over 10,000 UR5e configurations, per config target <= 0.5 us
  jac    one UR5e space Jacobian                                     target <= 5 us
  jac_b  one UR5e body Jacobian (pinocchio: getFrameJacobian LOCAL)   no target
  tree   one FK of every link of a URDF tree (example-robot-data)    target <= 2x pinocchio on a 30+-frame URDF
Peers: pinocchio built from the same URDF (forwardKinematics + updateFramePlacements for FK; computeJointJacobians
+ updateFramePlacements + getFrameJacobian(WORLD) for the Jacobian), modern_robotics (FKinSpace, tip only;
JacobianSpace).  Pinocchio has no batch API in Python, so its batch figure is a Python loop (as a user would
write it).  rbot runs its compiled loops (numba) when numba is installed; the line "compiled" says which.
Each case is ``--repeat`` short timeit runs (about 1 ms each on either side; 0.1 s for the batch), ours and
pinocchio's alternating so both see the same load; the median and (in brackets) the best run are printed, and
ratio = rbot / pinocchio (< 1: rbot is faster) of each.
Peak RSS (ru_maxrss) is measured in two fresh processes, one per side, each importing its library (rbot_kinematics
with numba, or pinocchio), building the same models and running every case once.  The machine is shared: the
load average is printed, and on a loaded machine the best runs are the better estimate of the cost.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import timeit

import numpy as np

UR5E_URDF = "ur5e.urdf"  # rbot_kinematics/data
# (label, URDF under example-robot-data's robots/, link frames): the tree cases; the first two are the 30+-frame ones.
TREES = [
    ("talos (humanoid)", "talos_data/robots/talos_reduced.urdf"),
    ("romeo (humanoid)", "romeo_description/urdf/romeo.urdf"),
    ("anymal (quadruped)", "anymal_b_simple_description/robots/anymal.urdf"),
    ("solo12 (quadruped)", "solo_description/robots/solo12.urdf"),
    ("panda + hand", "panda_description/urdf/panda.urdf"),
]
BIG_TREE_FRAMES = 30


def erd_robots_dir() -> pathlib.Path:
    """example-robot-data's ``share/example-robot-data/robots`` directory, from the installed distribution."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).endswith("ur_description/urdf/ur5_robot.urdf"):
            return pathlib.Path(dist.locate_file(f)).parents[2]
    raise FileNotFoundError("example-robot-data is installed but its robot URDFs were not found")


def median_us(fn, number: int, repeat: int) -> tuple[float, float]:
    """(median, best) time per call in µs over ``repeat`` runs of ``number`` calls."""
    runs = [r / number * 1e6 for r in timeit.Timer(fn).repeat(repeat=repeat, number=number)]
    return statistics.median(runs), min(runs)


def _calls_for(fn, budget_s: float) -> int:
    """How many calls of ``fn`` take about ``budget_s`` (runs that short are seldom preempted by other load)."""
    per_call = min(timeit.repeat(fn, number=3, repeat=5)) / 3
    return max(1, int(budget_s / max(per_call, 1e-9)))


def paired_us(ours, peer, repeat: int, budget_s: float = 1e-3) -> tuple[float, float, float, float]:
    """(median, best) per call of ``ours`` and of ``peer`` in µs, their runs alternating so both see one load.

    Each run lasts about ``budget_s`` on either side, so that a slower side is not also preempted more often.
    """
    na, nb = _calls_for(ours, budget_s), _calls_for(peer, budget_s)
    a, b = [], []
    for _ in range(repeat):
        a.append(timeit.timeit(ours, number=na) / na * 1e6)
        b.append(timeit.timeit(peer, number=nb) / nb * 1e6)
    return statistics.median(a), min(a), statistics.median(b), min(b)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


# ---------------------------------------------------------------------------------------------- the two sides
class Rbot:
    """The rbot_kinematics side of every case."""

    def __init__(self, ur5e_xml: str, trees: list[str]):
        from rbot_kinematics import _kernels, poe, tree
        from rbot_kinematics.urdf import model_from_urdf_string

        self.poe, self.tree = poe, tree
        self.compiled = _kernels.chain_fk is not None and _kernels.tree_fk is not None
        self.model = model_from_urdf_string(ur5e_xml, "base_link", "tool0")
        self.trees = [tree.tree_from_urdf(xml) for xml in trees]

    def cases(self, q, Q, tree_qs):
        poe, tree, m = self.poe, self.tree, self.model
        out = {"fk1": lambda: poe.fk_all(m, q), "batch": lambda: poe.fk_all(m, Q),
               "jac": lambda: poe.jacobian_space(m, q), "jac_b": lambda: poe.jacobian_body(m, q)}
        for i, (t, qt) in enumerate(zip(self.trees, tree_qs)):
            out[f"tree{i}"] = (lambda t=t, qt=qt: tree.fk_tree(t, qt))
        return out


class Pinocchio:
    """The pinocchio side of every case (models built from the same URDF text)."""

    def __init__(self, ur5e_xml: str, trees: list[str]):
        import pinocchio as pin

        self.pin = pin
        self.m = pin.buildModelFromXML(ur5e_xml)
        self.d = self.m.createData()
        self.tip = self.m.getFrameId("tool0")
        self.trees = [(tm, tm.createData()) for tm in (pin.buildModelFromXML(xml) for xml in trees)]
        self.neutral = [pin.neutral(tm) for tm, _ in self.trees]

    def cases(self, q, Q, tree_qs):
        pin, m, d, tip = self.pin, self.m, self.d, self.tip

        def fk(mm=m, dd=d, qq=q):
            pin.forwardKinematics(mm, dd, qq)
            pin.updateFramePlacements(mm, dd)

        def batch():
            for qq in Q:
                pin.forwardKinematics(m, d, qq)
                pin.updateFramePlacements(m, d)

        def jac():
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            return pin.getFrameJacobian(m, d, tip, pin.ReferenceFrame.WORLD)

        def jac_b():
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            return pin.getFrameJacobian(m, d, tip, pin.ReferenceFrame.LOCAL)

        out = {"fk1": fk, "batch": batch, "jac": jac, "jac_b": jac_b}
        for i, ((tm, td), qn) in enumerate(zip(self.trees, self.neutral)):
            out[f"tree{i}"] = (lambda tm=tm, td=td, qn=qn: fk(tm, td, qn))
        return out


def _inputs(n_tree_vars: list[int]):
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, 6)
    Q = rng.uniform(-np.pi, np.pi, (10_000, 6))
    return q, Q, [np.zeros(n) for n in n_tree_vars]  # pinocchio's neutral configuration is all zeros here


def _texts() -> tuple[str, list[str]]:
    """The URDF texts, found without importing rbot_kinematics (the pinocchio process must not pay for it)."""
    spec = importlib.util.find_spec("rbot_kinematics")
    ur5e = pathlib.Path(next(iter(spec.submodule_search_locations))) / "data" / UR5E_URDF
    robots = erd_robots_dir()
    return ur5e.read_text(), [(robots / path).read_text() for _, path in TREES]


# ---------------------------------------------------------------------------------------------- checks
def _check_agreement(ours: Rbot, peer: Pinocchio, q) -> None:
    """The sides agree before they are timed (pinocchio's Jacobian is [v; ω]; ours [ω; v])."""
    pin = peer.pin
    pin.forwardKinematics(peer.m, peer.d, q)
    pin.updateFramePlacements(peer.m, peer.d)
    assert np.allclose(ours.poe.fk_all(ours.model, q)[-1], peer.d.oMf[peer.tip].homogeneous, atol=1e-12)
    J = peer.cases(q, q[None], [])["jac"]()
    assert np.allclose(ours.poe.jacobian_space(ours.model, q), np.vstack([J[3:], J[:3]]), atol=1e-12)
    Jb = peer.cases(q, q[None], [])["jac_b"]()
    assert np.allclose(ours.poe.jacobian_body(ours.model, q), np.vstack([Jb[3:], Jb[:3]]), atol=1e-12)
    for t, (tm, td) in zip(ours.trees, peer.trees):
        qn = pin.neutral(tm)
        assert np.allclose(qn, 0.0), "a tree with continuous joints needs (cos, sin) in pinocchio"
        pin.framesForwardKinematics(tm, td, qn)
        ref = np.array([td.oMf[tm.getFrameId(f, pin.FrameType.BODY)].homogeneous for f in t.frames])
        assert np.allclose(ours.tree.fk_tree(t, np.zeros(len(t.variables))), ref, atol=1e-9)


def _rss_child(side: str) -> None:
    """Child process: build one side's models, run each case once, print its peak RSS (MB) as JSON."""
    ur5e, trees = _texts()
    impl = Rbot(ur5e, trees) if side == "rbot" else Pinocchio(ur5e, trees)
    n_vars = [len(t.variables) for t in impl.trees] if side == "rbot" else [tm.nq for tm, _ in impl.trees]
    for fn in impl.cases(*_inputs(n_vars)).values():
        fn()
    print(json.dumps({"side": side, "peak_rss_mb": peak_rss_mb()}))


def _rss_of(side: str) -> float:
    out = subprocess.run([sys.executable, __file__, "--rss-of", side], capture_output=True, text=True, timeout=300,
                         check=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mb"])


# ---------------------------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=25)
    ap.add_argument("--rss-of", choices=["rbot", "pinocchio"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rss_of:
        _rss_child(args.rss_of)
        return
    # Peak RSS first: Linux carries a parent's RSS at fork into the child's ru_maxrss, so the children are started
    # while this process holds nothing but numpy.
    rss_r, rss_p = _rss_of("rbot"), _rss_of("pinocchio")
    import modern_robotics as mr

    rep = args.repeat
    ur5e, trees = _texts()
    ours, peer = Rbot(ur5e, trees), Pinocchio(ur5e, trees)
    q, Q, tree_qs = _inputs([len(t.variables) for t in ours.trees])
    _check_agreement(ours, peer, q)
    mine, theirs = ours.cases(q, Q, tree_qs), peer.cases(q, Q, tree_qs)
    for fn in mine.values():  # compile / warm up before timing
        fn()
    S, M = np.array(ours.model.screw_axes), np.array(ours.model.M)
    rows = [
        ("fk1   UR5e FK, all 8 frames [us]", "fk1", 5.0,
         [("modern_robotics FKinSpace (tip only)", median_us(lambda: mr.FKinSpace(M, S, q), 100, rep)[0])]),
        ("batch UR5e FK x 10,000, per config [us]", "batch", 0.5, []),
        ("jac   UR5e space Jacobian [us]", "jac", 5.0,
         [("modern_robotics JacobianSpace", median_us(lambda: mr.JacobianSpace(S, q), 100, rep)[0])]),
        ("jac_b UR5e body Jacobian [us]", "jac_b", None, []),
    ]
    for i, (label, _) in enumerate(TREES):
        t = ours.trees[i]
        big = t.n_frames >= BIG_TREE_FRAMES
        rows.append((f"tree  {label}, {t.n_frames} links [us]", f"tree{i}", "2x" if big else None, []))

    print(f"rbot_kinematics benchmark, {rep} alternating runs per case; load average (1 min) "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; compiled loops: "
          f"{'numba' if ours.compiled else 'no (numpy)'}")
    print("times per call in us: median [best run]; ratio = rbot / pinocchio of the medians [of the best runs]")
    for title, key, target, extra in rows:
        scale = len(Q) if key == "batch" else 1
        t, best, tp, bestp = (v / scale for v in paired_us(mine[key], theirs[key], rep, 1e-3 * scale ** 0.5))
        ratio, ratio_best = t / tp, best / bestp
        if target is None:
            verdict = "(no target: under 30 frames)" if key.startswith("tree") else "(no target)"
        elif target == "2x":
            verdict = "target <= 2x pinocchio: " + ("ok" if ratio <= 2.0 else
                                                     "OVER" + (" (best runs ok)" if ratio_best <= 2.0 else ""))
        else:
            verdict = f"target <= {target:g} us: " + ("ok" if t <= target else
                                                       "OVER" + (" (best run ok)" if best <= target else ""))
        print(f"{title:<42} rbot {t:7.3f} [{best:6.3f}]  pinocchio {tp:7.3f} [{bestp:6.3f}]  "
              f"ratio {ratio:5.2f} [{ratio_best:5.2f}]  {verdict}")
        for name, te in extra:
            print(f"    {name:<38} {te:8.3f}  ratio rbot/peer {t / te:6.3f}")
    print(f"peak RSS (fresh process, all cases once): rbot {rss_r:.0f} MB, pinocchio {rss_p:.0f} MB, "
          f"ratio {rss_r / rss_p:.2f}; this process {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
