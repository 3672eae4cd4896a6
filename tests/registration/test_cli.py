"""rbot-register as a user runs it: a subprocess on files, checked against known transforms and Open3D."""
from __future__ import annotations

import json
import os
import pathlib
import pty
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

EXE = pathlib.Path(sys.executable).with_name("rbot-register")  # the installed console script


def run(*args):
    return subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, timeout=120)


def write_csv(path, xyz, header="x,y,z"):
    np.savetxt(path, np.atleast_2d(xyz), delimiter=",", header=header, comments="", fmt="%.17g")
    return path


@pytest.fixture()
def known(tmp_path):
    rng = np.random.default_rng(42)
    measured = rng.uniform(-0.1, 0.1, size=(7, 3))
    R = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    t = np.array([0.5, -0.25, 1.0])
    model = 1.25 * measured @ R.T + t
    return {
        "dir": tmp_path,
        "R": R,
        "t": t,
        "model": write_csv(tmp_path / "model.csv", model),
        "model_rigid": write_csv(tmp_path / "model_rigid.csv", measured @ R.T + t),
        "measured": write_csv(tmp_path / "measured.csv", measured),
        "measured_xyz": measured,
    }


def _one_error_line(proc):
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rbot-register: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_entry_point_installed():
    assert EXE.is_file(), f"console script missing at {EXE}"


@pytest.mark.parametrize("method", ["kabsch", "horn"])
def test_paired_recovers_known_transform(known, method):
    proc = run("paired", "--model", known["model_rigid"], "--measured", known["measured"], "--method", method, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    T = np.asarray(out["T_model_measured"])
    np.testing.assert_allclose(T[:3, :3], known["R"], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], known["t"], atol=1e-12)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    assert out["method"] == method and out["fre"] < 1e-12 and out["s"] == 1.0
    plain = run("paired", "--model", known["model_rigid"], "--measured", known["measured"], "--method", method)
    assert plain.returncode == 0 and "T_model_measured" in plain.stdout and plain.stderr == ""


def test_paired_scale_weights_targets(known):
    d = known["dir"]
    weights = d / "w.csv"
    weights.write_text("weight\n" + "\n".join(["1", "2", "1", "0.5", "1", "1", "3"]) + "\n")
    centre = np.loadtxt(known["model"], delimiter=",", skiprows=1).mean(axis=0)
    targets = write_csv(d / "targets.csv", [centre, centre + [0.5, 0.5, 0.5]])
    proc = run("paired", "--model", known["model"], "--measured", known["measured"], "--scale", "--weights", weights,
               "--targets", targets, "--fle", "0.001", "--method", "horn", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["s"] == pytest.approx(1.25, rel=1e-12)
    np.testing.assert_allclose(np.asarray(out["R"]), known["R"], atol=1e-12)
    np.testing.assert_allclose(np.asarray(out["T_model_measured"])[:3, :3], 1.25 * known["R"], atol=1e-12)
    assert len(out["tre_expected"]) == 2 and out["fre_expected"] == pytest.approx(np.sqrt(5 / 7) * 1e-3)
    assert out["tre_expected"][1] > out["tre_expected"][0]  # farther from the fiducials, larger expected error


def test_paired_bad_inputs_give_one_line_and_nonzero_exit(known):
    d = known["dir"]
    m, q = known["model"], known["measured"]
    xyz = known["measured_xyz"]
    nan_rows = xyz.copy()
    nan_rows[3, 1] = np.nan
    cases = {
        "missing file": ("--model", m, "--measured", d / "nope.csv"),
        "count mismatch": ("--model", m, "--measured", write_csv(d / "short.csv", xyz[:5])),
        "too few": ("--model", write_csv(d / "m2.csv", xyz[:2]), "--measured", write_csv(d / "q2.csv", xyz[:2])),
        "nan": ("--model", m, "--measured", write_csv(d / "nan.csv", nan_rows)),
        "collinear": ("--model", m, "--measured", write_csv(d / "line.csv", np.outer(np.arange(7.0), [1, 2, 3]))),
        "no header": ("--model", m, "--measured", write_csv(d / "nohdr.csv", xyz, header="a,b,c")),
        "negative weight": ("--model", m, "--measured", q, "--weights", write_csv(d / "wneg.csv", -np.ones((7, 1)),
                                                                                   header="w")),
        "weights count": ("--model", m, "--measured", q, "--weights", write_csv(d / "w3.csv", np.ones((3, 1)),
                                                                                 header="w")),
        "targets without fle": ("--model", m, "--measured", q, "--targets", m),
    }
    messages = {}
    for name, args in cases.items():
        messages[name] = _one_error_line(run("paired", *args))
    assert "nope.csv" in messages["missing file"]
    assert "(7, 3) vs (5, 3)" in messages["count mismatch"]
    assert "collinear" in messages["collinear"]
    assert "fle" in messages["targets without fle"]
    usage = run("paired", "--model", m)  # argparse: usage error, status 2
    assert usage.returncode == 2 and "Traceback" not in usage.stderr


# ------------------------------------------------------------------------------------------------ icp
def _bunny(data_dir):
    return data_dir / "bun0.pcd", data_dir / "bun4.pcd"


@pytest.mark.slow
def test_icp_bunny_json_matches_in_process_and_open3d(data_dir, tmp_path):
    o3d = pytest.importorskip("open3d")
    src, tgt = _bunny(data_dir)
    proc = run("icp", "--source", src, "--target", tgt, "--max-correspondence-distance", "0.05",
               "--max-iterations", "100", "--tolerance", "1e-14", "--json")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # not a terminal: no progress bar
    out = json.loads(proc.stdout)
    T = np.asarray(out["T_target_source"])
    assert T.shape == (4, 4) and out["converged"] and 0 < out["fitness"] <= 1
    assert isinstance(out["history"], list) and len(out["history"]) == out["iterations"]
    # Open3D point-to-point ICP with the same distance gate
    s = o3d.io.read_point_cloud(str(src))
    t = o3d.io.read_point_cloud(str(tgt))
    ref = o3d.pipelines.registration.registration_icp(
        s, t, 0.05, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-12, relative_rmse=1e-12,
                                                          max_iteration=200))
    Tref = np.asarray(ref.transformation)
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3] @ Tref[:3, :3].T).as_rotvec()))
    assert angle < 0.5 and np.linalg.norm(T[:3, 3] - Tref[:3, 3]) < 5e-3
    # the README's figure: roughly 28 degrees about y
    rv = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    assert 20 < np.degrees(np.linalg.norm(rv)) < 35 and abs(rv[1]) / np.linalg.norm(rv) > 0.9

    # --init with the answer: starts converged
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"T_target_source": out["T_target_source"]}))
    again = json.loads(run("icp", "--source", src, "--target", tgt, "--max-correspondence-distance", "0.05",
                           "--init", init, "--json").stdout)
    assert again["iterations"] <= 3
    np.testing.assert_allclose(np.asarray(again["T_target_source"]), T, atol=1e-5)


def test_icp_on_stl_mesh_target_recovers_offset(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    path = tmp_path / "box.stl"
    box.export(path)
    pts = trimesh.sample.sample_surface_even(box, 3000, seed=1)[0]
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_rotvec([0.02, -0.03, 0.05]).as_matrix()
    T_true[:3, 3] = [0.01, -0.005, 0.004]
    source = (pts - T_true[:3, 3]) @ T_true[:3, :3]  # T_true maps source onto the mesh
    src = write_csv(tmp_path / "source.csv", source)
    # point-to-point converges linearly (it stops on the default transform epsilon), point-to-plane quadratically
    for method, atol in (("point_to_point", 1e-4), ("point_to_plane", 1e-8)):
        proc = run("icp", "--source", src, "--target", path, "--method", method, "--max-iterations", "100", "--json")
        assert proc.returncode == 0, proc.stderr
        T = np.asarray(json.loads(proc.stdout)["T_target_source"])
        np.testing.assert_allclose(T, T_true, atol=atol, err_msg=method)


def test_icp_gicp_on_the_bunny_matches_small_gicp_and_a_mesh_target_is_refused(data_dir, tmp_path):
    """``--method gicp`` against small_gicp's GICP with the same gate and 20 neighbours; a mesh: one error line."""
    small_gicp = pytest.importorskip("small_gicp")
    src, tgt = _bunny(data_dir)
    proc = run("icp", "--source", src, "--target", tgt, "--method", "gicp", "--max-correspondence-distance", "0.05",
               "--max-iterations", "100", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["converged"] and 0 < out["fitness"] <= 1
    from rbot_registration.models import load_points

    # small_gicp's default neighbours (20) are ours with normal_k=20; the CLI keeps normal_k's default (30):
    # the same estimator up to the covariances' neighbourhoods
    s, t = (small_gicp.PointCloud(load_points(p)[0]) for p in (src, tgt))
    for cloud in (s, t):
        small_gicp.estimate_normals_covariances(cloud, num_neighbors=30)
    ref = small_gicp.align(t, s, small_gicp.KdTree(t), registration_type="GICP", max_correspondence_distance=0.05,
                           max_iterations=100, rotation_epsilon=1e-9, translation_epsilon=1e-9).T_target_source
    T = np.asarray(out["T_target_source"])
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3] @ ref[:3, :3].T).as_rotvec()))
    assert angle < 0.05 and np.linalg.norm(T[:3, 3] - ref[:3, 3]) < 5e-4, (angle, T[:3, 3] - ref[:3, 3])
    trimesh = pytest.importorskip("trimesh")
    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=[0.3, 0.2, 0.1]).export(mesh)
    assert "point cloud target" in _one_error_line(run("icp", "--source", src, "--target", mesh, "--method", "gicp"))


def test_icp_bidirectional_swapped_gives_the_inverse_and_point_to_point_is_refused(data_dir):
    """``--bidirectional`` (rbot_registration.both_ways): two real Kinect frames registered each way round give
    transforms whose product is the identity; with point-to-point, one error line."""
    src, tgt = data_dir / "kinect_seq_0.pcd", data_dir / "kinect_seq_1.pcd"
    args = ("--method", "point_to_plane", "--bidirectional", "--max-correspondence-distance", "0.05",
            "--tolerance", "0", "--json")
    out = [json.loads(run("icp", "--source", a, "--target", b, *args).stdout) for a, b in ((src, tgt), (tgt, src))]
    assert all(o["converged"] for o in out)
    product = np.asarray(out[0]["T_target_source"]) @ np.asarray(out[1]["T_target_source"])
    np.testing.assert_allclose(product, np.eye(4), atol=1e-6)
    assert "bidirectional" in _one_error_line(run("icp", "--source", src, "--target", tgt, "--bidirectional"))


def test_icp_bad_inputs(tmp_path, data_dir):
    src, tgt = _bunny(data_dir)
    bad_init = tmp_path / "init.json"
    bad_init.write_text("[[1, 0], [0, 1]]")
    not_json = tmp_path / "broken.json"
    not_json.write_text("{nope")
    unknown = tmp_path / "cloud.xyz"
    unknown.write_text("1 2 3\n")
    _one_error_line(run("icp", "--source", tmp_path / "missing.pcd", "--target", tgt))
    _one_error_line(run("icp", "--source", src, "--target", unknown))
    assert "(2, 2)" in _one_error_line(run("icp", "--source", src, "--target", tgt, "--init", bad_init))
    _one_error_line(run("icp", "--source", src, "--target", tgt, "--init", not_json))
    usage = run("icp", "--source", src, "--target", tgt, "--max-correspondence-distance", "-1")
    assert usage.returncode == 2


def test_icp_progress_bar_only_on_a_terminal(data_dir):
    src, tgt = _bunny(data_dir)
    master, slave = pty.openpty()
    proc = subprocess.Popen([str(EXE), "icp", "--source", str(src), "--target", str(tgt), "--max-iterations", "30",
                             "--tolerance", "0"], stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    chunks = []
    try:
        while True:
            try:
                data = os.read(master, 65536)  # EIO once the child has closed the terminal
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        out, _ = proc.communicate(timeout=120)
    finally:
        os.close(master)
    assert proc.returncode == 0
    err = b"".join(chunks).decode(errors="replace")
    assert "icp:" in err and "it" in err  # tqdm's bar, written to the terminal
    assert "T_target_source" in out
