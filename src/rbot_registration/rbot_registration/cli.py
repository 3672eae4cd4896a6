"""``rbot-register``: paired-point and ICP registration from files.

::

    rbot-register paired --model M.csv --measured Q.csv [--method kabsch|horn] [--scale] [--weights W.csv]
                         [--targets T.csv --fle F] [--json]
    rbot-register icp --source S.pcd --target T.pcd|T.ply|T.stl|T.obj
                      [--method point_to_point|point_to_plane|gicp]
                      [--max-correspondence-distance D] [--max-iterations N] [--tolerance TAU] [--voxel V]
                      [--init 4x4.json] [--json]

Point files (CSV with an ``x,y,z`` header, PCD, PLY) are read by :mod:`rbot_msgs_py.files`. ``paired`` maps
the measured points onto the model (``T_model_measured``); ``icp`` maps the source into the target frame
(``T_target_source``). ``--json`` prints every field of the result, 4x4 matrices as nested lists; non-finite
numbers are written as ``null`` (NaN) or the strings ``"inf"`` / ``"-inf"``.

Imports are paid by the subcommand that needs them (numpy, the ICP core, the file readers), so ``--help``
starts no more than argparse.

Bad input prints one line, ``rbot-register: error: ...``, to stderr and exits with status 1 (status 2 for
bad command-line usage, as argparse does). ICP shows a progress bar when stderr is a terminal.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import pathlib
import sys
from typing import TYPE_CHECKING, Any, Sequence

from .errors import RegistrationError

if TYPE_CHECKING:
    import numpy as np

PROG = "rbot-register"


class CliInputError(ValueError):
    """A file given on the command line does not hold what the subcommand needs."""


# --------------------------------------------------------------------------------------------------- JSON
def to_jsonable(obj: Any) -> Any:
    """Dataclasses, named tuples, numpy arrays and scalars -> plain JSON values (recursively)."""
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple) and hasattr(obj, "_asdict"):
        return {k: to_jsonable(v) for k, v in obj._asdict().items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    return str(obj)


def _dumps(obj: Any, level: int = 0) -> str:
    """JSON with two-space indentation, but lists of numbers (matrix rows) on one line."""
    pad, inner = "  " * level, "  " * (level + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dumps(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and obj and not all(isinstance(v, (int, float, str, bool)) or v is None for v in obj):
        return "[\n" + ",\n".join(inner + _dumps(v, level + 1) for v in obj) + "\n" + pad + "]"
    return json.dumps(obj, allow_nan=False)


def _print_json(obj: Any) -> None:
    sys.stdout.write(_dumps(to_jsonable(obj)) + "\n")


# --------------------------------------------------------------------------------------------------- reading
def _read_xyz(path: str, what: str, keep_nonfinite: bool) -> np.ndarray:
    from rbot_msgs_py.files import read_points, structured_to_xyz

    arr = read_points(path)
    xyz, _ = structured_to_xyz(arr, remove_nonfinite=not keep_nonfinite)
    if xyz.shape[0] == 0:
        raise CliInputError(f"{what} file {path} holds no points")
    return xyz


def _read_weights(path: str) -> np.ndarray:
    """One weight per row: a single-column CSV, optionally with a header row (e.g. ``weight``)."""
    import numpy as np

    p = pathlib.Path(path)
    if not p.is_file():
        raise CliInputError(f"weights file {path} does not exist")
    rows = [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if rows:
        try:
            float(rows[0].split(",")[0])
        except ValueError:
            header = [h.strip() for h in rows[0].split(",")]
            rows = rows[1:]
            if len(header) != 1:
                raise CliInputError(f"weights file {path} must have one column, header has {header}") from None
    values = []
    for i, ln in enumerate(rows):
        cells = ln.split(",")
        if len(cells) != 1:
            raise CliInputError(f"weights file {path} row {i + 1} has {len(cells)} columns, expected 1")
        try:
            values.append(float(cells[0]))
        except ValueError:
            raise CliInputError(f"weights file {path} row {i + 1}: {cells[0]!r} is not a number") from None
    if not values:
        raise CliInputError(f"weights file {path} holds no weights")
    return np.asarray(values, dtype=np.float64)


def _read_init(path: str) -> np.ndarray:
    """A 4x4 transform from JSON: a nested list, or an object with key ``T_target_source`` or ``T``."""
    import numpy as np

    p = pathlib.Path(path)
    with open(p, encoding="utf-8") as fp:
        data = json.load(fp)
    if isinstance(data, dict):
        for key in ("T_target_source", "T", "init"):
            if key in data:
                data = data[key]
                break
        else:
            raise CliInputError(f"init file {path}: expected a 4x4 list or a key T_target_source / T")
    try:
        T = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise CliInputError(f"init file {path} does not hold a numeric 4x4 matrix") from None
    if T.shape != (4, 4):
        raise CliInputError(f"init file {path} holds shape {T.shape}, expected (4, 4)")
    if not np.isfinite(T).all():
        raise CliInputError(f"init file {path} holds NaN or infinity")
    return T


# --------------------------------------------------------------------------------------------------- paired
def _cmd_paired(args: argparse.Namespace) -> int:
    import numpy as np

    from .paired import register_paired

    model = _read_xyz(args.model, "model", keep_nonfinite=True)
    measured = _read_xyz(args.measured, "measured", keep_nonfinite=True)
    weights = _read_weights(args.weights) if args.weights else None
    targets = _read_xyz(args.targets, "targets", keep_nonfinite=True) if args.targets else None
    if targets is not None and args.fle is None:
        raise CliInputError("--targets needs --fle (the assumed RMS fiducial localisation error)")
    res = register_paired(model, measured, method=args.method, with_scale=args.scale, weights=weights,
                          targets=targets, fle=args.fle)
    if args.json:
        _print_json(res.to_dict())
        return 0
    np.set_printoptions(precision=6, suppress=True)
    print(f"method: {res.method}{' (with scale)' if res.with_scale else ''}, {res.n_points} point pairs")
    print("T_model_measured =")
    print(np.array2string(res.T_model_measured, precision=9, suppress_small=True))
    if res.with_scale:
        print(f"scale s = {res.s:.9g}")
    print(f"FRE (RMS) = {res.fre:.6g}; max residual = {res.residuals.max():.6g}; condition = {res.condition:.4g}")
    if res.fre_expected is not None:
        print(f"expected FRE for FLE {res.fle:g}: {res.fre_expected:.6g}")
    if res.tre_expected is not None:
        for i, (p, e) in enumerate(zip(res.targets, res.tre_expected)):
            print(f"target {i} {np.array2string(p, precision=6)}: expected TRE {e:.6g}")
    return 0


# --------------------------------------------------------------------------------------------------- icp
class _Progress:
    """tqdm bar on a terminal; silent otherwise."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            try:  # a terminal that reports a 0 x 0 size (a bare pty) would make tqdm print nothing
                size = os.get_terminal_size(sys.stderr.fileno())
                cols, rows = size.columns or 80, size.lines or 24
            except (OSError, ValueError):
                cols, rows = 80, 24
            self.bar = tqdm(total=total, file=sys.stderr, desc="icp", unit="it", leave=False, ncols=cols,
                            nrows=rows)

    def __call__(self, iteration: int, record) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(mse=f"{record.mse:.3g}", fitness=f"{record.fitness:.3f}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _cmd_icp(args: argparse.Namespace) -> int:
    import numpy as np

    from .icp import IcpSettings, icp
    from .models import load_target

    settings = IcpSettings(method=args.method, max_correspondence_distance=args.max_correspondence_distance,
                           max_iterations=args.max_iterations, tolerance=args.tolerance, voxel_size=args.voxel,
                           noise_model=args.noise_model, bidirectional=args.bidirectional)
    init = _read_init(args.init) if args.init else np.eye(4)
    source = _read_xyz(args.source, "source", keep_nonfinite=False)
    target = load_target(args.target, settings)  # mesh or cloud (+ normals, estimated for point-to-plane)
    progress = _Progress(args.max_iterations, enabled=sys.stderr.isatty() and not args.json)
    try:
        res = icp(source, target, settings, init=init, progress=progress)
    finally:
        progress.close()
    if args.json:
        _print_json(res)
        return 0
    print(f"method: {settings.method}; converged: {res.converged} ({res.stop_reason}) after {res.iterations} "
          "iterations")
    print("T_target_source =")
    print(np.array2string(np.asarray(res.T_target_source), precision=9, suppress_small=True))
    counted = f"{res.num_inliers} matches both ways" if settings.bidirectional else \
        f"{res.num_inliers}/{res.num_source_points}"
    print(f"fitness = {res.fitness:.4f} ({counted}); "
          f"inlier RMSE = {res.inlier_rmse:.6g}; max correspondence distance = {res.max_correspondence_distance:.6g}"
          f"{' (derived)' if args.max_correspondence_distance is None else ''}")
    report = res.degeneracy
    free = f"; unconstrained: {', '.join(report.unconstrained)}" if report.unconstrained else ""
    print(f"Hessian: {report.classification} (condition {report.condition_number:.3g}){free}")
    return 0


# --------------------------------------------------------------------------------------------------- main
def _positive_float(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _nonneg_float(text: str) -> float:
    v = float(text)
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Paired-point and ICP registration (RBOT101 ch. 3).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("paired", help="register measured points onto model points (Kabsch or Horn)")
    p.add_argument("--model", required=True,
                   help="model points (CSV x,y,z / PCD / PLY), row i pairs with measured row i")
    p.add_argument("--measured", required=True, help="measured points, same count and order as --model")
    p.add_argument("--method", choices=("kabsch", "horn"), default="kabsch")
    p.add_argument("--scale", action="store_true", help="also estimate a scale (similarity transform)")
    p.add_argument("--weights", help="CSV with one non-negative weight per point pair")
    p.add_argument("--targets", help="target points in the model frame for the expected TRE (needs --fle)")
    p.add_argument("--fle", type=_nonneg_float, help="assumed RMS fiducial localisation error (same unit as points)")
    p.add_argument("--json", action="store_true", help="print every result field as JSON")
    p.set_defaults(func=_cmd_paired)

    i = sub.add_parser("icp", help="register a source cloud onto a target cloud or mesh by ICP")
    i.add_argument("--source", required=True, help="source points (PCD / PLY / CSV)")
    i.add_argument("--target", required=True, help="target points (PCD / PLY / CSV) or mesh (STL / OBJ / PLY)")
    i.add_argument("--method", choices=("point_to_point", "point_to_plane", "gicp"), default="point_to_point",
                   help="gicp: plane-to-plane (Segal et al. 2009), point-cloud targets only")
    i.add_argument("--max-correspondence-distance", type=_positive_float, default=None, metavar="D",
                   help="ignore matches farther than D ('inf': no limit; default: derived from the data, 20 median "
                        "point spacings of the target, rbot_registration.spacing)")
    i.add_argument("--max-iterations", type=int, default=50, metavar="N")
    i.add_argument("--tolerance", type=_nonneg_float, default=1e-12, metavar="TAU",
                   help="stop when the mean-square error changes by less than TAU (RBOT101's tau)")
    i.add_argument("--voxel", type=_nonneg_float, default=0.0, metavar="V", help="voxel-downsample the source (0: off)")
    i.add_argument("--noise-model", default="none", metavar="MODEL",
                   help="point_to_plane only: 'kinect_v1' weighs each residual by 1/sigma^2 of a Kinect v1 depth "
                        "sensor's noise along the normal (maximum likelihood; the source in the sensor's optical "
                        "frame, z forward; rbot_registration.sensor_noise); default 'none', all alike")
    i.add_argument("--bidirectional", action="store_true",
                   help="point_to_plane only: match both ways (each target point to the source too, on the "
                        "source's normals), so that swapping --source and --target gives the inverse; for two "
                        "overlapping scans, not a whole model (rbot_registration.both_ways)")
    i.add_argument("--init", metavar="4x4.json", help="initial T_target_source as JSON")
    i.add_argument("--json", action="store_true", help="print every result field as JSON")
    i.set_defaults(func=_cmd_icp)
    return parser


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return msg or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from rbot_msgs_py.files import PointFieldError, PointFileError

        handled: tuple[type[BaseException], ...] = (RegistrationError, PointFileError, PointFieldError, CliInputError,
                                                     OSError, json.JSONDecodeError)
    except ImportError:  # files module missing: still report our own errors cleanly
        handled = (RegistrationError, CliInputError, OSError, json.JSONDecodeError)
    try:
        return int(args.func(args))
    except handled as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def console_main() -> int:
    """``rbot-register`` as a process (its console script): one command, then exit. The cyclic garbage collector
    stays off meanwhile, and every object is frozen before the exit (``gc.freeze``), so that the interpreter's
    final collections skip them: its collections would walk the ~10^5 objects of numba's compiler state again and
    again, only to free memory that the exit returns anyway (arrays are freed by reference counting, so the peak
    RSS does not change; bench_process prints it).

    OpenBLAS gets one thread (``OPENBLAS_NUM_THREADS=1`` unless the caller set it), before numpy and scipy load it:
    no command here needs threaded BLAS (the compiled passes own the cores), and each OpenBLAS copy's worker spins
    at load and after every call, taking a core from the kd-tree and normal passes."""
    if "numpy" not in sys.modules:  # read by OpenBLAS when it loads, never after
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    gc.disable()
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(console_main())
