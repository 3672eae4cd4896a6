"""rbot-fk as a subprocess: JSON matches the library, text output, one-line errors with non-zero exit."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rbot_geometry import se3
from rbot_kinematics import poe
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import RobotModel, data_path

HW11 = ["--degrees", "--joints", "-90", "60", "30", "45", "90", "125", "--point", "-2", "3", "1"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rbot_kinematics.cli", *args], capture_output=True, text=True,
                          timeout=60)


def test_json_matches_library_homework_11():
    r = run("--model", "ur5e", *HW11, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    model = load_model("ur5e")
    q = np.deg2rad([-90, 60, 30, 45, 90, 125])
    T = poe.fk_all(model, q)
    assert [f["name"] for f in out["frames"]] == list(model.frame_names)
    np.testing.assert_allclose(np.array([f["T"] for f in out["frames"]]), T, atol=1e-12)
    np.testing.assert_allclose(out["jacobian_space"], poe.jacobian_space(model, q), atol=1e-12)
    np.testing.assert_allclose(out["jacobian_body"], poe.jacobian_body(model, q), atol=1e-12)
    p_tip = np.array(out["point_in_tip"])
    # the point, mapped back from the tip frame with T_base_tip, is the base-frame point we gave
    np.testing.assert_allclose(se3.act(T[-1], p_tip), [-2, 3, 1], atol=1e-12)
    for f in out["frames"]:
        assert f["quat_wxyz"][0] >= 0


def test_text_output_and_urdf_with_base_tip(erd_urdf_dir):
    path = erd_urdf_dir / "ur5_robot.urdf"
    r = run("--model", str(path), "--base", "base_link", "--tip", "tool0", "--joints", "0.1", "0.2", "0.3", "0.4",
            "0.5", "0.6")
    assert r.returncode == 0, r.stderr
    assert "frame poses in base_link" in r.stdout and "space Jacobian" in r.stdout and "tool0" in r.stdout
    r = run("--model", str(data_path("ur5e.yaml")), "--joints", *["0"] * 6, "--json")
    model = RobotModel.from_yaml(data_path("ur5e.yaml"))
    np.testing.assert_allclose(json.loads(r.stdout)["frames"][-1]["T"], model.M, atol=1e-15)


@pytest.mark.parametrize("args, message", [
    (["--joints", "1", "2"], "has 6 joints"),
    (["--joints", "1", "x", "3"], "invalid float value"),
    (["--model", "nowhere.urdf", "--joints", "1"], "cannot read URDF"),
    (["--model", "ur9", "--joints", "1"], "expected 'ur5e'"),
    (["--tip", "hand", "--joints", *["0"] * 6], "frame 'hand' is not in model"),
    (["--joints", *["0"] * 6, "--point", "1", "2"], "expected 3 arguments"),
    ([], "required: --joints"),
])
def test_bad_input_one_line_error_nonzero_exit(args, message):
    r = run(*args)
    assert r.returncode != 0
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("rbot-fk: error:") and message in lines[0]


def test_branching_urdf_without_tip_is_one_line_error(erd_urdf_dir):
    r = run("--model", str(erd_urdf_dir / "ur10_robot.urdf"), "--joints", *["0"] * 6)
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1 and "give tip_frame" in r.stderr
