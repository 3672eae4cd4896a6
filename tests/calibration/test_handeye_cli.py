"""rbot-handeye from CSV and YAML samples, the saved result read back, and the still-robot sampler."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rbot_calibration import io
from rbot_calibration.samples import StillSampler
from rbot_geometry import rotations, se3

from .test_handeye import X_TRUE, Y_TRUE, _err, _samples


def _write_csv(path, A, B):
    rows = [",".join(io.CSV_COLUMNS)]
    for a, b in zip(A, B):
        vals = [*a[:3, 3], *rotations.quaternion_from_matrix(a[:3, :3]), *b[:3, 3],
                *rotations.quaternion_from_matrix(b[:3, :3])]
        rows.append(",".join(f"{v:.17g}" for v in vals))
    path.write_text("\n".join(rows) + "\n")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "rbot_calibration.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def test_cli_solves_csv_writes_result_and_plot(tmp_path):
    A, B = _samples(11, n=20)
    _write_csv(tmp_path / "s.csv", A, B)
    out, png = tmp_path / "cal.yaml", tmp_path / "res.png"
    r = _cli(tmp_path / "s.csv", "--out", out, "--plot", png, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert _err(np.array(doc["T_flange_marker"]), X_TRUE)[1] < 1.0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    loaded = io.load_result(out)
    assert _err(loaded["T_base_tracker"], Y_TRUE)[1] < 1.5
    assert loaded["covariance"].shape == (12, 12)
    assert [(p, c) for p, c, _ in loaded["transforms"]] == [("tool0", "marker"), ("base_link", "tracker")]


def test_cli_yaml_samples_and_text_report(tmp_path):
    A, B = _samples(12, n=12)
    B[4] = B[4] @ se3.exp(np.array([0.05, 0, 0, 0.01, 0, 0]))
    doc = {"setup": "eye_to_hand",
           "samples": [{"T_base_flange": a.ravel().tolist(), "T_sensor_target": b.ravel().tolist()}
                       for a, b in zip(A, B)]}
    import yaml

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    r = _cli(tmp_path / "s.yaml", "--method", "daniilidis")
    assert r.returncode == 0, r.stderr
    assert "T_base_tracker" in r.stdout and "set aside: sample 4:" in r.stdout
    assert "11 of 12 samples used" in r.stdout


@pytest.mark.parametrize("content,message", [
    ("flange_x,flange_y\n1,2\n", "missing columns"),
    (",".join(io.CSV_COLUMNS) + "\n" + ",".join(["1"] * 13) + ",x\n", "line 2"),
])
def test_cli_bad_csv_is_one_error_line(tmp_path, content, message):
    (tmp_path / "bad.csv").write_text(content)
    r = _cli(tmp_path / "bad.csv")
    assert r.returncode == 1 and r.stderr.startswith("error: ") and message in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_refuses_two_samples_naming_what_is_missing(tmp_path):
    A, B = _samples(13, n=2)
    _write_csv(tmp_path / "s.csv", A, B)
    r = _cli(tmp_path / "s.csv")
    assert r.returncode == 1 and "at least 3 samples" in r.stderr


def test_cli_help_starts_nothing():
    r = _cli("--help")
    assert r.returncode == 0 and "rbot-handeye" in r.stdout


def _dwell_sequence(n_stations: int, rng):
    """A robot visiting stations (1 s still, 0.5 s moving), robot poses at 100 Hz, sensor readings at 60 Hz."""
    stations = [se3.exp(np.concatenate([rng.normal(0, 0.5, 3), rng.uniform(-0.3, 0.3, 3)]))
                for _ in range(n_stations)]
    robot, sensor = [], []
    t = 0.0
    for k, T in enumerate(stations):
        for s in np.arange(0, 1.0, 0.01):  # still
            robot.append((t + s, T))
        for s in np.arange(0, 1.0, 1 / 60):
            sensor.append((t + s, se3.inverse(Y_TRUE) @ T @ X_TRUE))
        if k + 1 < n_stations:  # moving: poses along the way, readings that must not be used
            for s in np.arange(1.0, 1.5, 0.01):
                robot.append((t + s, T @ se3.exp(np.r_[0.2 * (s - 1.0), 0, 0, 0, 0, 0.3 * (s - 1.0)])))
        t += 1.5
    return stations, robot, sensor


def test_still_sampler_takes_one_sample_per_station():
    rng = np.random.default_rng(14)
    stations, robot, sensor = _dwell_sequence(6, rng)
    sampler = StillSampler(still_time_s=0.5)
    events = [(t, 0, T) for t, T in robot] + [(t, 1, T) for t, T in sensor]
    for t, is_sensor, T in sorted(events, key=lambda e: (e[0], e[1])):
        (sampler.add_sensor if is_sensor else sampler.add_robot)(int(t * 1e9), T)
    A, B = sampler.arrays()
    assert len(A) == 6
    for a, station in zip(A, stations):
        assert np.allclose(a, station)
    np.testing.assert_allclose(B, se3.inverse(Y_TRUE) @ A @ X_TRUE, atol=1e-12)
    assert all(0.5 <= (s.stamp_ns / 1e9) % 1.5 < 1.0 for s in sampler.samples)


def test_still_sampler_needs_motion_between_samples():
    sampler = StillSampler(still_time_s=0.2, min_motion_deg=5.0, min_motion_m=0.05)
    T = np.eye(4)
    for k in range(200):  # 2 s at one pose, then a 1 cm, 1° move: too small for a second sample
        sampler.add_robot(k * 10_000_000, T if k < 100 else T @ se3.exp(np.r_[0.017, 0, 0, 0.01, 0, 0]))
        sampler.add_sensor(k * 10_000_000 + 1, np.eye(4))
    assert len(sampler.samples) == 1


def test_still_sampler_does_not_depend_on_arrival_order():
    """An executor may deliver a burst of sensor readings before the robot poses of the same 0.3 s."""
    rng = np.random.default_rng(15)
    stations, robot, sensor = _dwell_sequence(5, rng)
    sampler = StillSampler(still_time_s=0.5)
    window = lambda t: int(t / 0.3)  # noqa: E731
    events = [(window(t), 0, t, T) for t, T in sensor] + [(window(t), 1, t, T) for t, T in robot]
    for _w, is_robot, t, T in sorted(events, key=lambda e: (e[0], e[1], e[2])):
        (sampler.add_robot if is_robot else sampler.add_sensor)(int(t * 1e9), T)
    A, _ = sampler.arrays()
    assert len(A) == 5
    for a, station in zip(A, stations):
        assert np.allclose(a, station)


def test_cli_solves_the_calibration_bag_within_its_bounds(tmp_path):
    """The recorded scenario (joint states through FK, fiducials through the paired core) against its truth."""
    import pathlib

    fixtures = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
    truth = json.loads((fixtures / "calibration.truth.json").read_text())
    r = _cli(fixtures / "calibration", "--out", tmp_path / "cal.yaml")
    assert r.returncode == 0, r.stderr
    doc = io.load_result(tmp_path / "cal.yaml")
    e = np.concatenate([se3.log(se3.inverse(doc["T_flange_marker"]) @ np.array(truth["T_flange_marker"])),
                        se3.log(se3.inverse(doc["T_base_tracker"]) @ np.array(truth["T_base_tracker"]))])
    assert np.all(np.abs(e) <= 3.0 * np.sqrt(np.diag(doc["covariance"]))), e
    # The bag's bad stations are 0.5° / 1 mm off, 3-4 σ of its stations' noise: below the bound that keeps clean
    # sets' false rejections at FALSE_REJECTION (test_handeye_seeds), so they may stay; no good one is set aside.
    assert r.stdout.count("set aside: sample") <= len(truth["bad_stations"])


def test_cli_with_the_trackers_noise_weights_by_each_reading_and_sets_the_bad_stations_aside(tmp_path):
    """``--fiducial-sigma`` (the bag's truth: its fiducials' noise): each reading carries its covariance, the
    report says so, the result is inside 3σ of the truth, and exactly the bag's bad stations are set aside."""
    import pathlib

    fixtures = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
    truth = json.loads((fixtures / "calibration.truth.json").read_text())
    r = _cli(fixtures / "calibration", "--fiducial-sigma", str(truth["fle_m"]), "--out", tmp_path / "cal.yaml")
    assert r.returncode == 0, r.stderr
    assert "weights the readings' covariances" in r.stdout, r.stdout
    doc = io.load_result(tmp_path / "cal.yaml")
    e = np.concatenate([se3.log(se3.inverse(doc["T_flange_marker"]) @ np.array(truth["T_flange_marker"])),
                        se3.log(se3.inverse(doc["T_base_tracker"]) @ np.array(truth["T_base_tracker"]))])
    assert np.all(np.abs(e) <= 3.0 * np.sqrt(np.diag(doc["covariance"]))), e
    assert r.stdout.count("set aside: sample") == len(truth["bad_stations"]), r.stdout
    bad = _cli(fixtures / "calibration", "--fiducial-sigma", "-1")
    assert bad.returncode == 1 and "--fiducial-sigma must be >= 0" in bad.stderr, bad.stderr
