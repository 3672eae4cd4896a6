"""How cost grows with the work: measured curves, fitted growth, and a PNG per part in docs/img/.

    .venv/bin/python benchmarks/bench_scaling.py [--parts fk] [--repeat 25] [--no-plot]

Each part is a function ``part(repeat) -> list[Curve]`` registered in ``PARTS``; ``main`` runs the chosen parts,
prints every point, each curve's fitted growth and where a peer overtakes us, and writes the part's PNG.
The ICP (time and peak memory), paired-registration and bag-throughput parts are in scaling_parts.py (its
docstring says what each measures); add a part by writing one such function and adding it to ``PARTS``.

fk: FK time per call against the number of joints (6 to 60), for serial chains and for trees, for us
(``poe.fk_all`` on the chain, ``tree.fk_tree`` on the tree, every frame) and pinocchio (forwardKinematics +
updateFramePlacements), on generated URDFs: a chain of n revolute joints, and a tree of n revolute joints in limbs
of six hanging off one base link (a quadruped has four such limbs).  Growth is fitted two ways: the exponent b of
``t ~ n^b`` (log-log least squares) and the line ``t = t0 + c n`` (fixed cost per call, cost per joint).
Plot: docs/img/scaling_fk.png.  Times are the best of ``--repeat`` runs (see :func:`time_us`); the machine is
shared, so the load average is printed with the figures.
"""
from __future__ import annotations

import argparse
import os
import pathlib
from functools import partial

import numpy as np
from scaling_curves import Curve, time_us

REPO = pathlib.Path(__file__).resolve().parents[1]
IMG = REPO / "docs" / "img"
FK_SIZES = (6, 12, 18, 24, 30, 42, 60)


# ---------------------------------------------------------------------------------------------- fk
def _joint_xml(name: str, parent: str, child: str, rng: np.random.Generator) -> str:
    xyz = " ".join(f"{v:.4f}" for v in rng.uniform(-0.2, 0.2, 3))
    rpy = " ".join(f"{v:.4f}" for v in rng.uniform(-np.pi, np.pi, 3))
    axis = " ".join(f"{v:.4f}" for v in rng.normal(size=3))
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>')


def generated_urdf(n: int, shape: str, seed: int = 0) -> str:
    """A URDF with n revolute joints: ``"chain"`` (one serial chain) or ``"tree"`` (limbs of six off the base)."""
    rng = np.random.default_rng(seed)
    links, joints = ["base"], []
    limb = n if shape == "chain" else 6
    for i in range(n):
        parent = "base" if i % limb == 0 else f"l{i - 1}"
        links.append(f"l{i}")
        joints.append(_joint_xml(f"j{i}", parent, f"l{i}", rng))
    body = "".join(f'<link name="{ln}"/>' for ln in links) + "".join(joints)
    return f'<robot name="{shape}{n}">{body}</robot>'


def fk_scaling(repeat: int = 7, sizes: tuple[int, ...] = FK_SIZES) -> list[Curve]:
    """FK time per call against joint count: rbot (chain: poe.fk_all, tree: tree.fk_tree) and pinocchio."""
    import pinocchio as pin

    from rbot_kinematics import poe, tree
    from rbot_kinematics.urdf import model_from_urdf_string

    curves = {(who, shape): Curve(f"{who} {shape}", [], [], xunit="joint", ours=who == "rbot", group=shape)
              for shape in ("chain", "tree") for who in ("rbot", "pinocchio")}
    for n in sizes:
        for shape in ("chain", "tree"):
            xml = generated_urdf(n, shape)
            q = np.random.default_rng(n).uniform(-np.pi, np.pi, n)
            pm = pin.buildModelFromXML(xml)
            pd = pm.createData()
            if shape == "chain":
                ours = partial(poe.fk_all, model_from_urdf_string(xml), q)
            else:
                ours = partial(tree.fk_tree, tree.tree_from_urdf(xml), q)
            ours()  # compile / warm up

            def peer(pm=pm, pd=pd, q=q):
                pin.forwardKinematics(pm, pd, q)
                pin.updateFramePlacements(pm, pd)

            for who, fn in (("rbot", ours), ("pinocchio", peer)):
                c = curves[(who, shape)]
                c.x.append(n)
                c.y.append(time_us(fn, repeat))
    return list(curves.values())


def _part(name: str):
    """A part defined in scaling_parts.py, imported when it runs (both take Curve from scaling_curves.py)."""
    def run(repeat: int) -> list[Curve]:
        import scaling_parts

        return getattr(scaling_parts, name)(repeat)
    return run


PARTS = {
    "fk": (fk_scaling, "scaling_fk.png", "FK per call against joints (every frame)", "joints"),
    "icp": (_part("icp_time"), "scaling_icp.png", "point-to-plane ICP (tree, normals, 10 iterations)", "points"),
    "icp_memory": (_part("icp_memory"), "scaling_icp_memory.png", "peak RSS of that ICP's process", "points"),
    "paired": (_part("paired_scaling"), "scaling_paired.png", "one Kabsch problem against fiducials", "fiducials"),
    "bag": (_part("bag_scaling"), "scaling_bag.png", "reading every message of a bag (raw)", "bag size [MB]"),
}


# ---------------------------------------------------------------------------------------------- report
def report(curves: list[Curve]) -> None:
    """Each point, each curve's growth, and where in each group a peer overtakes us."""
    for c in curves:
        t0, slope = c.line()
        pts = "  ".join(f"{x:g}: {y:.3g}" for x, y in zip(c.x, c.y))
        print(f"  {c.name:<18} [{c.unit}]  {pts}")
        print(f"  {'':<18} growth ~ n^{c.exponent():.2f}; line {t0:.3g} {c.unit} + {slope:.3g} {c.unit}/{c.xunit}")
    for group in sorted({c.group for c in curves}):
        ours = [c for c in curves if c.group == group and c.ours]
        peers = [c for c in curves if c.group == group and not c.ours]
        for a in ours:
            for b in peers:
                ratio = [(yb / ya) if a.higher_is_better else (ya / yb) for ya, yb in zip(a.y, b.y)]
                better = [f"{x:g}" for x, r in zip(a.x, ratio) if r < 1.0]
                word = "faster" if a.unit in ("s", "us", "µs", "ms") else "better"  # memory and throughput: better
                if not better:
                    where = f"{b.name} {word} at every size"
                elif len(better) == len(a.x):
                    where = f"rbot {word} at every size"
                else:
                    where = f"rbot {word} at {', '.join(better)} only"
                ratios = ", ".join(f"{x:g}: {r:.2f}" for x, r in zip(a.x, ratio))
                kind = "cost ratio (< 1: rbot better)"
                print(f"  {group}: {a.name} / {b.name} {kind} = {ratios}  ({where}; {_crossing(a, b)})")


def _crossing(a: Curve, b: Curve) -> str:
    """Where the fitted lines of a and b cross (extrapolated), if the one with the higher fixed cost grows slower."""
    (ta, ca), (tb, cb) = a.line(), b.line()
    if (ta - tb) * (cb - ca) <= 0 or ca == cb:
        return "fitted lines do not cross at positive sizes"
    return f"fitted lines cross near {(ta - tb) / (cb - ca):.0f} (extrapolated)"


def plot(curves: list[Curve], path: pathlib.Path, title: str, xlabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for c in curves:
        t0, slope = c.line()
        ax.loglog(c.x, c.y, "o-" if c.ours else "s--",
                  label=f"{c.name}: {t0:.3g} + {slope:.3g}·n {c.unit} (~n^{c.exponent():.2f})")
    ax.set_xticks(curves[0].x)
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{'throughput' if curves[0].higher_is_better else 'cost'} [{curves[0].unit}]")
    ax.set_title(f"{title}; load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", nargs="+", choices=list(PARTS), default=list(PARTS))
    ap.add_argument("--repeat", type=int, default=25)
    ap.add_argument("--no-plot", action="store_true", help="print the figures only")
    args = ap.parse_args()
    for name in args.parts:
        fn, png, title, xlabel = PARTS[name]
        print(f"== {name}: {title}; load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        curves = fn(args.repeat)
        report(curves)
        if not args.no_plot:
            plot(curves, IMG / png, title, xlabel)
            print(f"  plot: {(IMG / png).relative_to(REPO)}")


if __name__ == "__main__":
    main()
