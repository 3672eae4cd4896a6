"""Samples and results on disk: CSV or YAML samples in, a YAML result (with its covariance) out and back.

Sample CSV: one row per sample, a header naming 14 columns, two poses as position (m) and quaternion (w, x, y, z):
``flange_x, flange_y, flange_z, flange_qw, flange_qx, flange_qy, flange_qz,
sensor_x, sensor_y, sensor_z, sensor_qw, sensor_qx, sensor_qy, sensor_qz``
(``flange`` = ``T_base_flange``, ``sensor`` = the sensor's reading ``T_sensor_target``).

Sample YAML: ``{setup: eye_to_hand, samples: [{T_base_flange: [16 row-major], T_sensor_target: [16]}, ...]}``;
a sample may also carry ``covariance: [36 row-major]``, its reading's (6, 6) covariance as its registration
reported it (``[ω; v]``, left perturbation, sensor frame, rad² and m²: :mod:`rbot_calibration.reading_noise`).
:func:`read_covariances` gives them when every sample has one; :func:`rbot_calibration.calibrate` then weights
each sample by its own (a CSV file carries none: the weights are estimated from the residuals).

Result YAML: the two transforms (matrix, translation, quaternion_wxyz), the frames they join, the covariance
(12 x 12 over ``[δx; δy]``, each ``[ω; v]``, rad and m), the noise scales and one reading's (6, 6) noise covariance
with the number of samples it came from (what :mod:`rbot_calibration.validate` needs), per-sample residuals and
the samples set aside.  :func:`load_result` reads it back to the matrices and the covariance.
"""
from __future__ import annotations

import csv
import pathlib

import numpy as np
import yaml

from rbot_geometry import rotations, se3

from .calibrate import CalibrationError, CalibrationResult

__all__ = ["read_samples", "read_covariances", "save_result", "load_result", "CSV_COLUMNS"]

CSV_COLUMNS = tuple(f"{p}_{c}" for p in ("flange", "sensor") for c in ("x", "y", "z", "qw", "qx", "qy", "qz"))


def _pose(row: list[float]) -> np.ndarray:
    return se3.from_rotation_translation(rotations.matrix_from_quaternion(row[3:7]), row[:3])


def _read_csv(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise CalibrationError(f"{path}: missing columns {missing}; expected {', '.join(CSV_COLUMNS)}")
        A, B = [], []
        for row in reader:
            try:
                vals = [float(row[c]) for c in CSV_COLUMNS]
            except (TypeError, ValueError):
                raise CalibrationError(f"{path}: line {reader.line_num}: not 14 numbers: {row}") from None
            A.append(_pose(vals[:7]))
            B.append(_pose(vals[7:]))
    return np.array(A).reshape(-1, 4, 4), np.array(B).reshape(-1, 4, 4)


def _read_yaml(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray, str | None]:
    doc = yaml.safe_load(path.read_text())
    if not isinstance(doc, dict) or not isinstance(doc.get("samples"), list):
        raise CalibrationError(f"{path}: expected a mapping with a 'samples' list")
    try:
        A = np.array([np.reshape(s["T_base_flange"], (4, 4)) for s in doc["samples"]], dtype=float)
        B = np.array([np.reshape(s["T_sensor_target"], (4, 4)) for s in doc["samples"]], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise CalibrationError(f"{path}: each sample needs T_base_flange and T_sensor_target, 16 numbers each "
                               f"({e})") from None
    return A.reshape(-1, 4, 4), B.reshape(-1, 4, 4), doc.get("setup")


def read_samples(path) -> tuple[np.ndarray, np.ndarray, str | None]:
    """(T_base_flange (N, 4, 4), T_sensor_target (N, 4, 4), setup or None) from a .csv or .yaml file."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: no such file")
    if p.suffix.lower() == ".csv":
        return (*_read_csv(p), None)
    if p.suffix.lower() in (".yaml", ".yml"):
        return _read_yaml(p)
    raise CalibrationError(f"{p}: samples must be .csv or .yaml, got {p.suffix!r}")


def read_covariances(path) -> np.ndarray | None:
    """(N, 6, 6) the samples' reading covariances from a YAML sample file (module docstring), or None when the
    file is a CSV or a sample lacks one."""
    p = pathlib.Path(path)
    if p.suffix.lower() not in (".yaml", ".yml"):
        return None
    samples = yaml.safe_load(p.read_text()).get("samples") or []
    if not samples or any("covariance" not in s for s in samples):
        return None
    try:
        C = np.array([np.reshape(s["covariance"], (6, 6)) for s in samples], dtype=float)
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{p}: a sample's covariance must be 36 numbers ({e})") from None
    return C


def _transform_doc(T: np.ndarray, parent: str, child: str) -> dict:
    return {"parent": parent, "child": child, "matrix": np.round(T, 12).tolist(),
            "translation": T[:3, 3].tolist(), "quaternion_wxyz": rotations.quaternion_from_matrix(T[:3, :3]).tolist()}


def save_result(path, res: CalibrationResult, frames: dict[str, str] | None = None, stamps_ns=None) -> None:
    """Write ``res`` as YAML.  ``frames``: names of base, flange, sensor, target (defaults per set-up);
    ``stamps_ns``: the samples' stamps (ns), written beside their residuals."""
    defaults = {"eye_to_hand": {"base": "base_link", "flange": "tool0", "sensor": "tracker", "target": "marker"},
                "eye_in_hand": {"base": "base_link", "flange": "tool0", "sensor": "camera", "target": "target"}}
    f = {**defaults[res.setup], **(frames or {})}
    x_child = f["target"] if res.setup == "eye_to_hand" else f["sensor"]
    y_child = f["sensor"] if res.setup == "eye_to_hand" else f["target"]
    doc = {
        "rbot_calibration": 1, "setup": res.setup, "method": res.method, "frames": f,
        res.names[0]: _transform_doc(res.X, f["flange"], x_child),
        res.names[1]: _transform_doc(res.Y, f["base"], y_child),
        "covariance_order": "[dX; dY], each [rot_x rot_y rot_z x y z], right perturbations, rad and m",
        "covariance": res.covariance.tolist(),
        "sigma_rot_rad": res.sigma_rot, "sigma_trans_m": res.sigma_trans,
        "weighting": res.weighting, "noise_scale": res.noise_scale,
        "noise_covariance": res.noise_covariance.tolist(), "samples_used": int(res.used.sum()),
        "loo_rot_deg": res.loo_rot_deg, "loo_trans_mm": res.loo_trans_mm,
        "residual_rot_deg": res.residual_rot_deg.tolist(), "residual_trans_mm": res.residual_trans_mm.tolist(),
        "bad_samples": [{"index": b.index, "reason": b.reason} for b in res.bad_samples],
    }
    if stamps_ns is not None:
        doc["sample_stamps_ns"] = [int(s) for s in stamps_ns]
    pathlib.Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))


def load_result(path) -> dict:
    """A saved result as ``{"setup", "frames", <name>: (4, 4) for both transforms, "covariance": (12, 12),
    "transforms": [(parent, child, (4, 4)), ...]}``; every transform is checked to be rigid."""
    doc = yaml.safe_load(pathlib.Path(path).read_text())
    if not isinstance(doc, dict) or doc.get("rbot_calibration") != 1:
        raise CalibrationError(f"{path}: not an rbot calibration result (no 'rbot_calibration: 1')")
    out = {"setup": doc["setup"], "frames": doc["frames"], "covariance": np.array(doc["covariance"]), "transforms": []}
    if "noise_covariance" in doc:  # results saved before validation existed lack it
        out["noise_covariance"] = np.array(doc["noise_covariance"])
        out["samples_used"] = int(doc["samples_used"])
        out["weighting"], out["noise_scale"] = doc.get("weighting", "estimated"), float(doc.get("noise_scale", 1.0))
    for name in ("T_flange_marker", "T_base_tracker", "T_flange_camera", "T_base_target"):
        if name in doc:
            T = se3.check_rigid(np.array(doc[name]["matrix"]), name=name)
            out[name] = T
            out["transforms"].append((doc[name]["parent"], doc[name]["child"], T))
    return out
