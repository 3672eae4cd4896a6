"""``rbot-fk``: forward kinematics of a serial arm from the command line.

    rbot-fk --model ur5e|PATH.urdf|PATH.yaml --joints J1 ... Jn [--degrees] [--base F] [--tip F]
            [--point x y z] [--json]

Prints every frame's pose in the base frame (``T_base_frame``: xyz in metres, quaternion (w, x, y, z)), the
space and body Jacobians at the tip (rows ``ωx ωy ωz vx vy vz``), and with ``--point`` that base-frame point
expressed in the tip frame (``p_tip = T_base_tip⁻¹ p_base``).  ``--json`` prints one JSON object instead.
Bad input prints one line ``rbot-fk: error: ...`` to stderr and exits with status 2.

Example (RBOT101 homework 11):  rbot-fk --model ur5e --degrees --joints -90 60 30 45 90 125 --point -2 3 1
"""
from __future__ import annotations

import argparse
import json
import sys

from .errors import KinematicsError

PROG = "rbot-fk"


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse prints usage + error; we want one line
        sys.stderr.write(f"{PROG}: error: {message} (see {PROG} --help)\n")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 2)[2])
    p.add_argument("--model", default="ur5e", help="'ur5e' (default), a .urdf or a .yaml model file")
    p.add_argument("--joints", nargs="+", type=float, required=True, metavar="J",
                   help="joint values, base to tip (rad or m; degrees with --degrees)")
    p.add_argument("--degrees", action="store_true", help="revolute joint values are in degrees")
    p.add_argument("--base", default=None, help="base frame of the chain (default: the model's)")
    p.add_argument("--tip", default=None, help="tip frame of the chain (default: the model's)")
    p.add_argument("--point", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="a point in the base frame to express in the tip frame (metres)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def compute(args: argparse.Namespace) -> dict:
    """The frames, Jacobians and point of one command line. numpy and the model loader are imported here, after
    the command line is parsed, so that ``--help`` and a usage error pay for neither."""
    import numpy as np

    from rbot_geometry import rotations, se3

    from . import poe
    from .loader import load_model

    model = load_model(args.model, base=args.base, tip=args.tip)
    q = np.asarray(args.joints, dtype=float)
    if q.shape != (model.n_joints,):
        raise KinematicsError(f"--joints: model {model.name!r} ({model.base_frame} -> {model.tip_frame}) has "
                              f"{model.n_joints} joints {list(model.joint_names)}, got {q.size} values")
    if not np.all(np.isfinite(q)):
        raise KinematicsError("--joints: values must be finite")
    if args.degrees:
        q = np.where(np.array(model.joint_types) == "revolute", np.deg2rad(q), q)
    T = poe.fk_all(model, q)
    out = {
        "model": model.name,
        "base_frame": model.base_frame,
        "tip_frame": model.tip_frame,
        "joint_names": list(model.joint_names),
        "joint_types": list(model.joint_types),
        "q": q.tolist(),
        "frames": [
            {"name": name, "T": Ti.tolist(), "xyz": Ti[:3, 3].tolist(),
             "quat_wxyz": rotations.quaternion_from_matrix(Ti[:3, :3]).tolist()}
            for name, Ti in zip(model.frame_names, T)
        ],
        "jacobian_space": poe.jacobian_space(model, q).tolist(),
        "jacobian_body": poe.jacobian_body(model, q).tolist(),
        "twist_order": "[wx, wy, wz, vx, vy, vz]",
    }
    if args.point is not None:
        p_tip = se3.act(se3.inverse(T[-1]), np.asarray(args.point, dtype=float))
        out["point_base"] = list(args.point)
        out["point_in_tip"] = p_tip.tolist()
    return out


def _num(v: float) -> float:
    return 0.0 if abs(v) < 5e-7 else v  # no "-0.000000" in the table


def _format_text(r: dict) -> str:
    lines = [f"model {r['model']}: {r['base_frame']} -> {r['tip_frame']}, {len(r['q'])} joints"]
    width = max(len(n) for n in r["joint_names"] + [f["name"] for f in r["frames"]])
    for name, kind, val in zip(r["joint_names"], r["joint_types"], r["q"]):
        unit = "rad" if kind == "revolute" else "m"
        lines.append(f"  {name:<{width}}  {val: .6f} {unit}")
    lines.append(f"frame poses in {r['base_frame']} (T_{r['base_frame']}_frame): xyz [m] | quaternion (w, x, y, z)")
    for f in r["frames"]:
        x, qw = f["xyz"], f["quat_wxyz"]
        xyz = " ".join(f"{_num(v): .6f}" for v in x)
        quat = " ".join(f"{_num(v): .6f}" for v in qw)
        lines.append(f"  {f['name']:<{width}}  {xyz} | {quat}")
    for key, title in (("jacobian_space", f"space Jacobian J_s (in {r['base_frame']})"),
                       ("jacobian_body", f"body Jacobian J_b (in {r['tip_frame']})")):
        lines.append(f"{title}, rows wx wy wz vx vy vz:")
        for row in r[key]:
            lines.append("  " + " ".join(f"{_num(v): .6f}" for v in row))
    if "point_in_tip" in r:
        pb, pt = r["point_base"], r["point_in_tip"]
        lines.append(f"point ({pb[0]:g}, {pb[1]:g}, {pb[2]:g}) in {r['base_frame']} is "
                     f"({pt[0]:.6f}, {pt[1]:.6f}, {pt[2]:.6f}) in {r['tip_frame']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = compute(args)
    except (ValueError, OSError) as exc:  # KinematicsError and friends are ValueErrors
        msg = " ".join(str(exc).split())
        sys.stderr.write(f"{PROG}: error: {msg}\n")
        return 2
    print(json.dumps(result) if args.json else _format_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
