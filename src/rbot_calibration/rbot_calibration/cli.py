"""``rbot-handeye``: solve a hand-eye calibration from sample files or a bag, print its accuracy, plot residuals.

    rbot-handeye samples.csv [--setup eye_to_hand] [--method park] [--out result.yaml] [--plot residuals.png]
    rbot-handeye BAG [--robot-topic /joint_states] [--sensor-topic /tracker/marker_fiducials] [--still-time 0.5] ...
    rbot-handeye --validate more_samples.csv cell.yaml

``--validate`` checks a saved calibration (``cell.yaml``, from ``--out``) on new stations: the prediction error of
each (degrees, millimetres) beside what the calibration's covariance predicts, and whether it still holds
(rbot_calibration.validate).

Exit status 0 with the result (with ``--validate``: the calibration holds), 1 with one ``error: ...`` line on bad
input or samples that cannot determine the calibration, 3 when ``--validate`` finds that it no longer holds.
``--json`` prints the result as JSON instead of the text report.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

METHODS = ("tsai", "park", "horaud", "daniilidis", "shah", "li")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rbot-handeye", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("samples", type=pathlib.Path, help=".csv / .yaml samples (see rbot_calibration.io) or a bag")
    ap.add_argument("--setup", choices=("eye_to_hand", "eye_in_hand"), help="default: the file's, else eye_to_hand")
    ap.add_argument("--method", choices=METHODS, default="park", help="closed form that starts the refinement")
    ap.add_argument("--no-reject", action="store_true", help="keep every sample (no outlier test)")
    ap.add_argument("--out", type=pathlib.Path, help="write the result as YAML (with its covariance)")
    ap.add_argument("--plot", type=pathlib.Path, help="write a PNG of the residual of every sample")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--validate", type=pathlib.Path, metavar="SAMPLES",
                    help="new stations (.csv / .yaml) to check the calibration file given as the positional on")
    bag = ap.add_argument_group("bag input")
    bag.add_argument("--robot-topic", default="/joint_states",
                     help="PoseStamped T_base_flange, or JointState (FK of the bag's /robot_description or --model)")
    bag.add_argument("--model", help="chain model for a JointState topic: .urdf, rbot .yaml or ur5e")
    bag.add_argument("--sensor-topic", default="/tracker/marker_fiducials",
                     help="PoseStamped T_sensor_target, or fiducial PoseArray (registered to --model-topic)")
    bag.add_argument("--model-topic", default="/tracker/marker_model", help="marker fiducials in the marker frame")
    bag.add_argument("--max-fre", type=float, default=0.001, help="leave out fiducial readings above this FRE, m")
    bag.add_argument("--fiducial-sigma", type=float, default=0.0, metavar="M",
                     help="the tracker's noise per fiducial and axis, m: each reading then carries its covariance and "
                          "the refinement weights by it (YAML samples with covariance: entries always do); 0: one "
                          "covariance estimated from the residuals")
    bag.add_argument("--still-time", type=float, default=0.5, help="s the robot must be still before a sample")
    bag.add_argument("--min-motion-deg", type=float, default=5.0, help="rotation since the last sample, degrees")
    return ap


def _report(res) -> str:
    lines = [f"setup {res.setup}, method {res.method} + refinement, {int(res.used.sum())} of {len(res.used)} "
             f"samples used, noise σ {math.degrees(res.sigma_rot):.4f}° / {1e3 * res.sigma_trans:.3f} mm, weights "
             + (f"the readings' covariances x {res.noise_scale:.3g}" if res.weighting == "reported"
                else "estimated from the residuals")]
    std = res.std
    for k, (name, T) in enumerate(res.as_dict().items()):
        s = std[6 * k: 6 * k + 6]
        lines.append(f"{name}: translation {T[:3, 3].round(6).tolist()} m, ±{1e3 * s[3:].max():.3f} mm (1σ), "
                     f"rotation ±{math.degrees(s[:3].max()):.4f}° (1σ)")
        lines.append("  " + "\n  ".join(" ".join(f"{v: .9f}" for v in row) for row in T))
    lines.append(f"leave-one-out consistency: {res.loo_rot_deg:.4f}° / {res.loo_trans_mm:.3f} mm (RMS change)")
    for b in res.bad_samples:
        lines.append("set aside: " + b.reason)
    return "\n".join(lines)


def _plot(path: pathlib.Path, res) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    idx = np.arange(len(res.used))
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, vals, sigma, unit in ((axes[0], res.residual_rot_deg, math.degrees(res.sigma_rot), "°"),
                                  (axes[1], res.residual_trans_mm, 1e3 * res.sigma_trans, "mm")):
        ax.bar(idx[res.used], vals[res.used], color="tab:blue", label="used")
        ax.bar(idx[~res.used], vals[~res.used], color="tab:red", label="set aside")
        ax.axhline(3.37 * sigma, color="k", ls="--", lw=1, label="99 % of good samples (3-D)")
        ax.set_ylabel(f"residual ({unit})")
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("sample")
    axes[0].set_title(f"rbot-handeye: residual per sample ({res.setup}, {res.method})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _load(args):
    """(T_base_flange, T_sensor_target, the file's setup or None, the readings' covariances or None)."""
    from .io import read_covariances, read_samples

    if args.samples.is_dir() or args.samples.suffix in (".mcap", ".db3"):
        from .bag_samples import samples_from_bag

        if args.fiducial_sigma < 0:
            raise ValueError(f"--fiducial-sigma must be >= 0 m, got {args.fiducial_sigma}")
        A, B, C = samples_from_bag(args.samples, args.robot_topic, args.sensor_topic, model=args.model,
                                   model_topic=args.model_topic, max_fre=args.max_fre, still_time=args.still_time,
                                   min_motion_deg=args.min_motion_deg, fiducial_sigma=args.fiducial_sigma,
                                   with_covariance=True)
        return A, B, None, C
    return (*read_samples(args.samples), read_covariances(args.samples))


def _validate(args) -> int:
    from .calibrate import CalibrationError
    from .io import load_result, read_covariances, read_samples
    from .validate import validate

    try:
        A, B, _setup = read_samples(args.validate)
        v = validate(load_result(args.samples), A, B, covariance=read_covariances(args.validate))
    except (CalibrationError, ValueError, OSError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"holds": v.holds, "out": list(v.out), "rot_deg": v.rot_deg.tolist(),
                          "trans_mm": v.trans_mm.tolist(), "expected_rot_deg": v.expected_rot_deg.tolist(),
                          "expected_trans_mm": v.expected_trans_mm.tolist(), "sigmas": v.sigmas.tolist(),
                          "bound_sigmas": v.bound_sigmas}))
    else:
        print(v.report())
    return 0 if v.holds else 3


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.validate:
        return _validate(args)
    from .calibrate import CalibrationError, calibrate
    from .io import save_result

    try:
        A, B, file_setup, C = _load(args)
        res = calibrate(A, B, setup=args.setup or file_setup or "eye_to_hand", method=args.method, covariance=C,
                        reject_outliers=not args.no_reject)
    except (CalibrationError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.out:
        save_result(args.out, res)
    if args.plot:
        _plot(args.plot, res)
    if args.json:
        print(json.dumps({"setup": res.setup, "method": res.method, "weighting": res.weighting,
                          "noise_scale": res.noise_scale,
                          **{k: v.tolist() for k, v in res.as_dict().items()}, "std": res.std.tolist(),
                          "bad_samples": [b.index for b in res.bad_samples], "loo_rot_deg": res.loo_rot_deg,
                          "loo_trans_mm": res.loo_trans_mm}))
    else:
        print(_report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
