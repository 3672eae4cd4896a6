"""Point files <-> structured arrays: the real scans (checked against Open3D's reader and the data README),
and write -> read round trips (hypothesis) for PCD (three encodings), PLY and CSV."""
from __future__ import annotations

import pathlib
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rbot_msgs_py.files import (
    PointFieldError,
    PointFileError,
    read_csv_points,
    read_pcd,
    read_ply,
    read_points,
    structured_to_xyz,
    write_csv_points,
    write_pcd,
    write_ply,
)

# counts from data/pcl/README.md
README_COUNTS = {"bun0.pcd": 397, "bun4.pcd": 361, "milk.pcd": 13704, "cturtle.pcd": 167198,
                 "kinect_seq_0.pcd": 307200, "kinect_seq_1.pcd": 307200, "kinect_seq_2.pcd": 307200}


@pytest.mark.parametrize("name", sorted(README_COUNTS))
def test_real_scans_load_with_readme_counts(data_dir, name):
    arr = read_points(data_dir / name)
    assert arr.size == README_COUNTS[name]
    assert {"x", "y", "z"} <= set(arr.dtype.names)
    if name.startswith("kinect"):
        assert arr.shape == (480, 640)  # organized, like an organized PointCloud2
        assert arr.dtype.names == ("x", "y", "z", "rgba")
    else:
        assert arr.shape == (README_COUNTS[name],)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["kinect_seq_0.pcd", "bun4.pcd", "cturtle.pcd"])
def test_xyz_equals_open3d_reader(data_dir, name):
    """Open3D's own PCD parser (remove_nan_points=False keeps the invalid Kinect pixels) is the reference."""
    import open3d as o3d

    ref_pcd = o3d.io.read_point_cloud(str(data_dir / name), remove_nan_points=False, remove_infinite_points=False)
    # Open3D parses ascii text straight to float64; the file says SIZE 4, i.e. float32 values
    ref = np.asarray(ref_pcd.points).astype(np.float32).astype(np.float64)
    arr = read_pcd(data_dir / name)
    xyz_all, mask = structured_to_xyz(arr, remove_nonfinite=False)
    assert xyz_all.shape == ref.shape == (README_COUNTS[name], 3)
    np.testing.assert_array_equal(xyz_all, ref)  # NaN positions must agree too
    ref_finite = np.isfinite(ref).all(axis=1)
    np.testing.assert_array_equal(mask, ref_finite)
    xyz, _ = structured_to_xyz(arr)
    assert xyz.shape == (int(ref_finite.sum()), 3)
    np.testing.assert_array_equal(xyz, ref[ref_finite])
    if name.startswith("kinect"):
        frac_nan = 1.0 - mask.mean()
        assert 0.05 < frac_nan < 0.2  # README: about 12% of each frame is NaN
        # Open3D decodes the packed rgba into colours in [0, 1]; compare with our field's bytes
        from rbot_msgs_py.pointcloud2 import unpack_rgb

        np.testing.assert_allclose(unpack_rgb(arr) / 255.0, np.asarray(ref_pcd.colors), atol=1e-6)


def test_bun0_first_row_matches_the_ascii_text(data_dir):
    lines = (data_dir / "bun0.pcd").read_text().splitlines()
    first = lines[lines.index("DATA ascii") + 1].split()
    arr = read_pcd(data_dir / "bun0.pcd")
    np.testing.assert_array_equal([arr[0][n] for n in arr.dtype.names], np.array(first, dtype=np.float32))


# ---- round trips --------------------------------------------------------------------------------------------

_TYPES = ["i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"]


@st.composite
def point_arrays(draw, *, counts=True, organized=True, types=tuple(_TYPES)):
    n_extra = draw(st.integers(0, 3))
    names = ["x", "y", "z"] + [f"a{i}" for i in range(n_extra)]
    xyz_t = draw(st.sampled_from(["f4", "f8"]))
    formats = [xyz_t] * 3
    for _ in range(n_extra):
        t = draw(st.sampled_from(types))
        c = draw(st.integers(1, 3)) if counts else 1
        formats.append(t if c == 1 else (t, (c,)))
    dt = np.dtype({"names": names, "formats": formats})
    shapes = [(0,), (1,), (2,), (7,)] + ([(2, 3), (3, 1)] if organized else [])
    shape = draw(st.sampled_from(shapes))
    n = int(np.prod(shape))
    arr = np.zeros(n, dtype=dt)
    for name in names:
        ft = dt.fields[name][0]
        base, sub = ft.base, ft.shape
        size = n * int(np.prod(sub)) if sub else n
        if base.kind == "f":
            elems = st.floats(width=32 if base.itemsize == 4 else 64, allow_nan=True, allow_infinity=True)
        else:
            info = np.iinfo(base)
            elems = st.integers(int(info.min), int(info.max))
        vals = np.array(draw(st.lists(elems, min_size=size, max_size=size)), dtype=base)
        arr[name] = vals.reshape((n,) + sub)
    return arr.reshape(shape)


def _same(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype.names == b.dtype.names
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(point_arrays(), st.sampled_from(["ascii", "binary", "binary_compressed"]))
def test_pcd_round_trip(arr, encoding):
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "p.pcd"
        write_pcd(path, arr, encoding=encoding)
        back = read_pcd(path)
    assert back.shape == (arr.shape if arr.ndim == 2 and arr.shape[0] > 1 else (arr.size,))
    assert back.dtype == arr.dtype
    _same(back.reshape(arr.shape), arr)


@SETTINGS
@given(point_arrays(counts=False, organized=False), st.booleans())
def test_ply_round_trip(arr, binary):
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "p.ply"
        write_ply(path, arr, binary=binary)
        back = read_points(path)
    assert back.dtype == arr.dtype
    _same(back, arr)


@SETTINGS
@given(point_arrays(counts=False, organized=False))
def test_csv_round_trip(arr):
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "p.csv"
        write_csv_points(path, arr)
        back = read_csv_points(path)
    assert back.dtype.names == arr.dtype.names
    assert all(back.dtype[n] == np.float64 for n in back.dtype.names)
    for name in arr.dtype.names:
        np.testing.assert_array_equal(back[name], arr[name].astype(np.float64))


def test_sub_array_fields_flatten_for_ply_and_csv(tmp_path):
    arr = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("normal", "f4", (3,))])
    arr["normal"] = np.arange(9).reshape(3, 3)
    write_ply(tmp_path / "n.ply", arr)
    assert read_ply(tmp_path / "n.ply").dtype.names == ("x", "y", "z", "normal_0", "normal_1", "normal_2")
    write_csv_points(tmp_path / "n.csv", arr)
    back = read_csv_points(tmp_path / "n.csv")
    np.testing.assert_array_equal(back["normal_2"], [2, 5, 8])


def test_errors(tmp_path):
    with pytest.raises(PointFileError, match="no such point file"):
        read_points(tmp_path / "missing.pcd")
    with pytest.raises(PointFileError, match="unknown point file type"):
        read_points(tmp_path / "x.xyz")
    (tmp_path / "bad.pcd").write_text("hello\n")
    with pytest.raises(PointFileError, match="not a PCD file"):
        read_pcd(tmp_path / "bad.pcd")
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    with pytest.raises(PointFileError, match=r"lacks column\(s\) \['z'\]"):
        read_csv_points(tmp_path / "bad.csv")
    (tmp_path / "ragged.csv").write_text("x,y,z\n1,2,3\n1,2\n")
    with pytest.raises(PointFileError):
        read_csv_points(tmp_path / "ragged.csv")
    with pytest.raises(PointFileError, match="structured"):
        write_pcd(tmp_path / "a.pcd", np.zeros((3, 3)))
    with pytest.raises(PointFileError, match="encoding"):
        write_pcd(tmp_path / "a.pcd", np.zeros(3, dtype=[("x", "f4")]), encoding="zip")
    with pytest.raises(PointFileError, match="PLY has no such"):
        write_ply(tmp_path / "a.ply", np.zeros(3, dtype=[("x", "i8")]))
    with pytest.raises(PointFieldError, match=r"no field\(s\) \['z'\]"):
        structured_to_xyz(np.zeros(3, dtype=[("x", "f4"), ("y", "f4")]))
    with pytest.raises(PointFieldError, match="structured"):
        structured_to_xyz(np.zeros((3, 3)))


def test_structured_to_xyz_general_layout_and_inputs_untouched():
    # x, y, z of mixed types and not adjacent: the general (column-by-column) path
    arr = np.zeros(4, dtype=[("z", "f8"), ("pad", "u1"), ("x", "f4"), ("y", "i2")])
    arr["x"], arr["y"], arr["z"] = [1, np.nan, 3, 4], [5, 6, 7, 8], [9, 10, np.inf, 12]
    before = arr.tobytes()
    xyz, mask = structured_to_xyz(arr)
    assert arr.tobytes() == before
    np.testing.assert_array_equal(mask, [True, False, False, True])
    np.testing.assert_array_equal(xyz, [[1, 5, 9], [4, 8, 12]])


def test_headerless_csv_as_np_savetxt_writes_it(tmp_path):
    xyz = np.random.default_rng(3).normal(size=(6, 3))
    xyz[2, 1] = np.nan
    for name, kwargs in {"comma.csv": {"delimiter": ","}, "space.csv": {}, "commented.csv": {
            "delimiter": ",", "header": "x,y,z written by numpy"}}.items():
        np.savetxt(tmp_path / name, xyz, **kwargs)  # numpy writes it; %.18e reads back exactly
        back = read_points(tmp_path / name)
        assert back.dtype.names == ("x", "y", "z")
        np.testing.assert_array_equal(np.stack([back[c] for c in "xyz"], axis=1), xyz)
    np.savetxt(tmp_path / "four.csv", np.ones((2, 4)), delimiter=",")
    with pytest.raises(PointFileError, match="line 1: a CSV without a header row must have 3 columns"):
        read_csv_points(tmp_path / "four.csv")


def test_bad_csv_row_is_reported_by_its_line_in_the_file(tmp_path):
    # line 1 header, 2 a comment, 3 blank, 4 and 5 data, 6 the bad row (the 3rd data row)
    (tmp_path / "h.csv").write_text("x,y,z\n# tracker export\n\n1,2,3\n4,5,6\n7,oops,9\n")
    with pytest.raises(PointFileError, match=r"h\.csv: line 6: not a number in '7,oops,9'"):
        read_csv_points(tmp_path / "h.csv")
    (tmp_path / "n.csv").write_text("1,2,3\n4,5,6\n\n7,8\n")
    with pytest.raises(PointFileError, match=r"line 4: 2 columns, the file has 3"):
        read_csv_points(tmp_path / "n.csv")
    (tmp_path / "empty.csv").write_text("\n# nothing\n")
    with pytest.raises(PointFileError, match="no header and no rows"):
        read_csv_points(tmp_path / "empty.csv")


def test_the_registration_cli_reads_headerless_csv(tmp_path, capsys):
    import json

    from scipy.spatial.transform import Rotation

    from rbot_registration.cli import main

    model = np.random.default_rng(5).uniform(-0.1, 0.1, (6, 3))
    R = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    np.savetxt(tmp_path / "model.csv", model, delimiter=",")  # no header
    (tmp_path / "measured.csv").write_text("x,y,z\n" + "\n".join(",".join(f"{v:.17g}" for v in row)
                                                                 for row in (model - [0.1, 0, 0]) @ R))
    assert main(["paired", "--model", str(tmp_path / "model.csv"), "--measured", str(tmp_path / "measured.csv"),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert float(out["fre"]) < 1e-9, out
