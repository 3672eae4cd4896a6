"""The data lookup (rbot_msgs_py.data): the repository's copy of the scans matches its SHA256SUMS and README,
``$RBOT_DATA_DIR`` overrides it, and a missing file fails with a message that says where it looked."""
from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys

import pytest

from rbot_msgs_py import data


def _sums(folder):
    lines = (folder / "SHA256SUMS").read_text().splitlines()
    return {name: digest for digest, name in (line.split() for line in lines if line.strip())}


def test_repository_copy_is_found_and_matches_its_checksums(repo_root, monkeypatch):
    monkeypatch.delenv(data.ENV_VAR, raising=False)
    folder = data.data_dir()
    assert folder == repo_root / "data" / "pcl"
    sums = _sums(folder)
    assert len(sums) == 7
    for name, digest in sums.items():
        assert hashlib.sha256(data.data_file(name).read_bytes()).hexdigest() == digest, name


def test_readme_lists_every_file_with_its_checksum(repo_root):
    readme = (repo_root / "data" / "pcl" / "README.md").read_text()
    assert "BSD" in readme and "Willow Garage" in readme and "Open Perception" in readme
    for name, digest in _sums(repo_root / "data" / "pcl").items():
        row = next((line for line in readme.splitlines() if line.startswith(f"| `{name}`")), "")
        assert digest in row, f"data/pcl/README.md has no row with {name}'s SHA-256"
        assert re.search(r"\| `test/\S+\.pcd` \|", row), f"{name}'s row names no PCL source file"


def test_env_var_overrides_the_repository(tmp_path, monkeypatch):
    (tmp_path / "bun0.pcd").write_text("not the repository's file")
    monkeypatch.setenv(data.ENV_VAR, str(tmp_path))
    assert data.data_dir() == tmp_path
    assert data.data_file("bun0.pcd") == tmp_path / "bun0.pcd"


def test_missing_file_names_the_file_the_place_and_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(data.ENV_VAR, str(tmp_path))
    with pytest.raises(data.DataFileNotFoundError) as err:
        data.data_file("kinect_seq_0.pcd")
    msg = str(err.value)
    assert "kinect_seq_0.pcd" in msg and str(tmp_path) in msg and "RBOT_DATA_DIR" in msg
    assert isinstance(err.value, FileNotFoundError)
    monkeypatch.delenv(data.ENV_VAR)
    with pytest.raises(data.DataFileNotFoundError, match=r"no_such_scan\.pcd.*data/pcl.*RBOT_DATA_DIR"):
        data.data_file("no_such_scan.pcd")


def test_env_var_naming_no_folder_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv(data.ENV_VAR, str(tmp_path / "absent"))
    with pytest.raises(data.DataFileNotFoundError, match="absent"):
        data.data_dir()


def test_outside_a_clone_the_error_says_so(tmp_path):
    """A copy of the module away from any repository (as a non-editable install would be) finds no data."""
    (tmp_path / "data_copy.py").write_text(data.__loader__.get_source(data.__name__))
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import data_copy\n"
            "assert data_copy.repo_root() is None\n"
            "try:\n    data_copy.data_file('bun0.pcd')\nexcept FileNotFoundError as e:\n    print(e)\n")
    env = {k: v for k, v in os.environ.items() if k != data.ENV_VAR}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env,
                         timeout=60, check=True).stdout
    assert "RBOT_DATA_DIR (not set)" in out and "no clone above" in out


def test_repo_relative(repo_root):
    urdf = repo_root / "src" / "rbot_kinematics" / "rbot_kinematics" / "data" / "ur5e.urdf"
    assert data.repo_relative(urdf) == "src/rbot_kinematics/rbot_kinematics/data/ur5e.urdf"
    assert data.repo_relative("/somewhere/else/scan.pcd") == "scan.pcd"
