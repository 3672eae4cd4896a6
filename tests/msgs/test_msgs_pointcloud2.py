"""PointCloud2 <-> numpy, checked against an independent struct.unpack_from decoder written here.

The reference decoder walks the bytes exactly as the PointCloud2 definition says (row r, column c starts at
``r * row_step + c * point_step``; a field at ``offset`` holds ``count`` values of its datatype in the message's
byte order) and shares no code with rbot_msgs_py.
"""
from __future__ import annotations

import array
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from rbot_msgs_py.pointcloud2 import (
    PointCloudError,
    array_to_cloud,
    cloud_to_array,
    cloud_to_xyz,
    create_cloud,
    create_cloud_xyz,
    fiducials_from_cloud,
    pack_rgb,
    unpack_rgb,
    unpack_rgba,
)

# datatype -> (struct code, size), from the PointField message definition (not from the module under test)
STRUCT = {1: ("b", 1), 2: ("B", 1), 3: ("h", 2), 4: ("H", 2), 5: ("i", 4), 6: ("I", 4), 7: ("f", 4), 8: ("d", 8)}


def reference_decode(msg: PointCloud2) -> dict[str, np.ndarray]:
    """name -> values shaped (height, width[, count]) (organized) or (width[, count]), by struct.unpack_from."""
    e = ">" if msg.is_bigendian else "<"
    data = bytes(msg.data)
    out = {}
    for f in msg.fields:
        code, size = STRUCT[f.datatype]
        rows = []
        for r in range(msg.height):
            row = []
            for c in range(msg.width):
                base = r * msg.row_step + c * msg.point_step + f.offset
                vals = struct.unpack_from(e + code * f.count, data, base)
                row.append(vals[0] if f.count == 1 else list(vals))
            rows.append(row)
        tail = (f.count,) if f.count > 1 else ()
        a = np.array(rows, dtype=np.float64 if code in "fd" else np.int64).reshape((msg.height, msg.width) + tail)
        if msg.height <= 1:
            a = a.reshape((msg.width * msg.height,) + tail)
        out[f.name] = a
    return out


def make_msg(fields, data: bytes, *, width, height, point_step, row_step, big) -> PointCloud2:
    msg = PointCloud2()
    msg.header = Header(frame_id="test")
    msg.height, msg.width = height, width
    msg.fields = fields
    msg.is_bigendian = big
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = array.array("B", data)
    return msg


@st.composite
def layouts(draw, *, with_xyz=False):
    """A random PointCloud2 layout: datatypes, counts, gaps between fields, point/row padding, byte order."""
    specs = []
    if with_xyz:
        xyz_type = draw(st.sampled_from([7, 7, 7, 8, 3, 5]))
        adjacent = draw(st.booleans())
        specs += [("x", xyz_type, 1), ("y", xyz_type if adjacent else draw(st.sampled_from([7, 8])), 1),
                  ("z", xyz_type, 1)]
    n_extra = draw(st.integers(0 if with_xyz else 1, 4))
    specs += [(f"f{i}", draw(st.integers(1, 8)), draw(st.integers(1, 3))) for i in range(n_extra)]
    if with_xyz:
        # x, y, z first (possibly adjacent), the others after them in a random order
        rest = draw(st.permutations(specs[3:]))
        specs = specs[:3] + list(rest)
    else:
        specs = draw(st.permutations(specs))
    fields, offset = [], 0
    for i, (name, dt, count) in enumerate(specs):
        if not (with_xyz and i in (1, 2) and draw(st.booleans())):
            offset += draw(st.integers(0, 3))  # padding gap (unaligned offsets allowed)
        fields.append(PointField(name=name, offset=offset, datatype=dt, count=count))
        offset += STRUCT[dt][1] * count
    point_step = offset + draw(st.integers(0, 5))
    width = draw(st.integers(0, 6))
    height = draw(st.integers(1, 4))
    row_step = width * point_step + draw(st.integers(0, 7))
    big = draw(st.booleans())
    extra = draw(st.integers(0, 3))
    data = draw(st.binary(min_size=row_step * height + extra, max_size=row_step * height + extra))
    listed = draw(st.permutations(fields))  # the field list need not be in offset order
    return make_msg(list(listed), data, width=width, height=height, point_step=point_step, row_step=row_step,
                    big=big)


def assert_matches_reference(arr: np.ndarray, msg: PointCloud2) -> None:
    ref = reference_decode(msg)
    expected_shape = (msg.height, msg.width) if msg.height > 1 else (msg.width * msg.height,)
    assert arr.shape == expected_shape
    assert set(arr.dtype.names) == set(ref)
    for name, want in ref.items():
        got = arr[name]
        assert got.dtype.isnative
        np.testing.assert_array_equal(got.astype(want.dtype), want, err_msg=name)


NAN_CAST = pytest.mark.filterwarnings("ignore:invalid value encountered in cast")  # random bits hold sNaNs


@NAN_CAST
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts())
def test_cloud_to_array_matches_struct_decoder(msg):
    before = bytes(msg.data)
    arr = cloud_to_array(msg)
    assert_matches_reference(arr, msg)
    assert bytes(msg.data) == before  # never mutated (also for the byteswapped case)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts(with_xyz=True), st.booleans())
def test_cloud_to_xyz_matches_struct_decoder(msg, remove):
    before = bytes(msg.data)
    ref = reference_decode(msg)
    xyz_all = np.stack([ref[n].reshape(-1).astype(np.float64) for n in "xyz"], axis=1)
    finite = np.array([all(math.isfinite(v) for v in row) for row in xyz_all.tolist()], dtype=bool)
    xyz, mask = cloud_to_xyz(msg, remove_nonfinite=remove)
    assert mask.shape == (msg.width * msg.height,) and mask.dtype == bool
    np.testing.assert_array_equal(mask, finite)
    assert xyz.dtype == np.float64
    np.testing.assert_array_equal(xyz, xyz_all[finite] if remove else xyz_all)
    assert bytes(msg.data) == before


def _simple_cloud(n=7, big=False, height=1):
    xyz = np.arange(3 * n, dtype=np.float32).reshape(n, 3) / 7.0
    e = ">" if big else "<"
    step = 16
    data = b"".join(struct.pack(e + "fffI", *row, 0xAB) for row in xyz.tolist())
    fields = [PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")]
    fields.append(PointField(name="tag", offset=12, datatype=6, count=1))
    return make_msg(fields, data, width=n // height, height=height, point_step=step, row_step=step * n // height,
                    big=big), xyz


def test_native_order_is_a_read_only_view_of_the_message():
    msg, _ = _simple_cloud(big=False)
    arr = cloud_to_array(msg)
    assert np.shares_memory(arr, np.frombuffer(msg.data, dtype=np.uint8))
    assert not arr.flags.writeable
    with pytest.raises(ValueError):
        arr["x"][0] = 42.0


def test_foreign_byte_order_is_copied_and_message_untouched():
    msg, xyz = _simple_cloud(big=True)
    before = bytes(msg.data)
    arr = cloud_to_array(msg)
    assert not np.shares_memory(arr, np.frombuffer(msg.data, dtype=np.uint8))
    np.testing.assert_array_equal(np.stack([arr[c] for c in "xyz"], 1), xyz)
    assert arr["tag"].tolist() == [0xAB] * len(xyz)
    xyz64, _ = cloud_to_xyz(msg)
    np.testing.assert_array_equal(xyz64, xyz.astype(np.float64))
    assert bytes(msg.data) == before


def test_row_padding_organized_view_is_zero_copy():
    # 2 rows x 3 points, 5 bytes of padding at the end of each row
    xyz = np.arange(18, dtype=np.float32).reshape(6, 3)
    rows = []
    for r in range(2):
        rows.append(b"".join(struct.pack("<fff", *xyz[3 * r + c]) for c in range(3)) + b"\x00" * 5)
    fields = [PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")]
    msg = make_msg(fields, b"".join(rows), width=3, height=2, point_step=12, row_step=41, big=False)
    arr = cloud_to_array(msg)
    assert arr.shape == (2, 3)
    assert np.shares_memory(arr, np.frombuffer(msg.data, dtype=np.uint8))
    got, mask = cloud_to_xyz(msg)
    np.testing.assert_array_equal(got, xyz.astype(np.float64))
    assert mask.all()


def test_bytes_data_is_also_read_zero_copy():
    msg, xyz = _simple_cloud()
    raw = bytes(msg.data)
    msg._data = raw  # as a message built with field checks off could hold it
    arr = cloud_to_array(msg)
    assert np.shares_memory(arr, np.frombuffer(raw, dtype=np.uint8))
    np.testing.assert_array_equal(arr["y"], xyz[:, 1])


# ---- malformed messages -------------------------------------------------------------------------------------

def test_data_shorter_than_row_step_times_height():
    msg, _ = _simple_cloud(n=8, height=2)  # row_step 64, height 2 -> needs 128 bytes
    msg.data = msg.data[:127]
    with pytest.raises(PointCloudError, match=r"127 bytes.*row_step 64 x height 2 = 128"):
        cloud_to_array(msg)


def test_point_step_smaller_than_fields():
    msg, _ = _simple_cloud()
    msg.point_step = 14
    msg.row_step = 14 * msg.width
    with pytest.raises(PointCloudError, match=r"point_step 14 is smaller than its fields: 'tag'.*ends at byte 16"):
        cloud_to_array(msg)


@pytest.mark.parametrize("datatype", [0, 9, 255])
def test_unknown_datatype(datatype):
    msg, _ = _simple_cloud()
    msg.fields[3].datatype = datatype
    with pytest.raises(PointCloudError, match=rf"'tag' has unknown datatype {datatype}"):
        cloud_to_array(msg)


def test_row_step_shorter_than_points():
    msg, _ = _simple_cloud()
    msg.row_step = 16 * msg.width - 1
    with pytest.raises(PointCloudError, match=r"row_step 111 is shorter than width 7 x point_step 16 = 112"):
        cloud_to_array(msg)


def test_zero_count_and_duplicate_names():
    msg, _ = _simple_cloud()
    msg.fields[3].count = 0
    with pytest.raises(PointCloudError, match="count 0"):
        cloud_to_array(msg)
    msg, _ = _simple_cloud()
    msg.fields[3].name = "x"
    with pytest.raises(PointCloudError, match="appears twice"):
        cloud_to_array(msg)


@pytest.mark.parametrize("drop", ["x", "y", "z"])
def test_missing_xyz(drop):
    msg, _ = _simple_cloud()
    msg.fields = [f for f in msg.fields if f.name != drop]
    with pytest.raises(PointCloudError, match=rf"no field\(s\) \['{drop}'\]"):
        cloud_to_xyz(msg)


def test_empty_cloud():
    msg = make_msg([PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")], b"",
                   width=0, height=1, point_step=12, row_step=0, big=False)
    xyz, mask = cloud_to_xyz(msg)
    assert xyz.shape == (0, 3) and mask.shape == (0,)


# ---- writing ------------------------------------------------------------------------------------------------

@st.composite
def structured_arrays(draw):
    types = ["i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"]
    n_fields = draw(st.integers(1, 5))
    names, formats, offsets, off = [], [], [], 0
    for i in range(n_fields):
        t = np.dtype(draw(st.sampled_from(types)))
        count = draw(st.integers(1, 3))
        off += draw(st.integers(0, 3))
        names.append(f"v{i}")
        formats.append(t if count == 1 else (t, (count,)))
        offsets.append(off)
        off += t.itemsize * count
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off + draw(st.integers(0, 4))})
    shape = draw(st.sampled_from([(0,), (1,), (5,), (2, 3), (4, 1), (3, 4)]))
    raw = draw(st.binary(min_size=dt.itemsize * int(np.prod(shape)), max_size=dt.itemsize * int(np.prod(shape))))
    return np.frombuffer(raw, dtype=dt).reshape(shape).copy()


@NAN_CAST
@settings(max_examples=200, deadline=None)
@given(structured_arrays())
def test_array_to_cloud_round_trip_via_struct_decoder(arr):
    before = arr.tobytes()
    msg = array_to_cloud(arr, "frame", 123)
    assert arr.tobytes() == before
    assert (msg.height, msg.width) == ((arr.shape[0], arr.shape[1]) if arr.ndim == 2 else (1, arr.shape[0]))
    assert msg.point_step == arr.dtype.itemsize and msg.row_step == msg.point_step * msg.width
    assert len(msg.data) == msg.row_step * msg.height
    ref = reference_decode(msg)
    for name in arr.dtype.names:
        np.testing.assert_array_equal(ref[name], arr[name].astype(ref[name].dtype))
    back = cloud_to_array(msg)
    assert back.dtype == arr.dtype and back.shape == arr.shape
    for name in arr.dtype.names:  # bit-exact per field (padding bytes are zeroed on the way out)
        assert np.ascontiguousarray(back[name]).tobytes() == np.ascontiguousarray(arr[name]).tobytes()


def test_create_cloud_xyz_rgb_intensity_bytes():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(9, 3))
    rgb = rng.integers(0, 256, size=(9, 3))
    inten = rng.uniform(0, 100, size=9)
    msg = create_cloud_xyz(xyz, "cam", 5_000_000_001, rgb=rgb, intensity=inten, organized_shape=(3, 3))
    assert (msg.height, msg.width, msg.point_step) == (3, 3, 20)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("rgb", 12, 7, 1), ("intensity", 16, 7, 1)]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (5, 1, "cam")
    data = bytes(msg.data)
    for i in range(9):
        x, y, z, bits, it = struct.unpack_from("<fffIf", data, 20 * i)
        np.testing.assert_array_equal([x, y, z], xyz[i].astype(np.float32))
        r, g, b = (int(v) for v in rgb[i])
        assert bits == (255 << 24) | (r << 16) | (g << 8) | b  # PCL packing, alpha 255
        assert it == np.float32(inten[i])
    arr = cloud_to_array(msg)
    np.testing.assert_array_equal(unpack_rgb(arr), rgb)
    np.testing.assert_array_equal(unpack_rgb(arr["rgb"]), rgb)
    assert msg.is_dense


def test_unpack_rgba_from_uint32_and_float32_fields():
    rgba = np.array([[1, 2, 3, 4], [255, 0, 128, 255], [10, 20, 30, 0]])
    bits = [(a << 24) | (r << 16) | (g << 8) | b for r, g, b, a in rgba.tolist()]
    as_u32 = np.array(bits, dtype=np.uint32)
    as_f32 = np.frombuffer(struct.pack("<3I", *bits), dtype="<f4")
    big_u32 = as_u32.astype(">u4")
    for field in (as_u32, as_f32, big_u32):
        np.testing.assert_array_equal(unpack_rgba(field), rgba)
        np.testing.assert_array_equal(unpack_rgb(field), rgba[:, :3])
    np.testing.assert_array_equal(pack_rgb(rgba).view(np.uint32), as_u32)


def test_create_cloud_with_fields_and_columns():
    fields = [PointField(name="x", offset=0, datatype=8, count=1), PointField(name="y", offset=8, datatype=8, count=1),
              PointField(name="z", offset=16, datatype=8, count=1), PointField(name="ring", offset=26, datatype=4,
                                                                                count=2)]
    pts = np.array([[1.5, 2.5, np.nan, 7, 8], [0.0, -1.0, 3.0, 65535, 0]])
    msg = create_cloud(Header(frame_id="lidar"), fields, pts, point_step=32)
    assert msg.point_step == 32 and msg.width == 2 and not msg.is_dense and msg.header.frame_id == "lidar"
    data = bytes(msg.data)
    assert struct.unpack_from("<ddd2H", data, 0)[:2] == (1.5, 2.5)
    assert struct.unpack_from("<2H", data, 32 + 26) == (65535, 0)
    xyz, mask = cloud_to_xyz(msg)
    assert mask.tolist() == [False, True]
    np.testing.assert_array_equal(xyz, [[0.0, -1.0, 3.0]])


def test_create_cloud_rejects_bad_input():
    with pytest.raises(PointCloudError, match=r"xyz must be \(N, 3\)"):
        create_cloud_xyz(np.zeros((4, 2)))
    with pytest.raises(PointCloudError, match="organized_shape"):
        create_cloud_xyz(np.zeros((4, 3)), organized_shape=(3, 2))
    with pytest.raises(PointCloudError, match="0..255"):
        create_cloud_xyz(np.zeros((2, 3)), rgb=[[0, 0, 256], [0, 0, 0]])
    with pytest.raises(PointCloudError, match=r"points must be \(N, 3\)"):
        create_cloud("f", [PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")],
                     np.zeros((4, 4)))


def test_cloud_ids_from_an_id_field_or_the_index() -> None:
    arr = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("id", "u2")])
    arr["x"] = [1, 2, 3]
    arr["id"] = [7, 2, 5]
    xyz, ids, has = fiducials_from_cloud(array_to_cloud(arr))
    assert has and ids.tolist() == [7, 2, 5] and xyz[:, 0].tolist() == [1, 2, 3]
    xyz, ids, has = fiducials_from_cloud(create_cloud_xyz(np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1.0]])))
    assert not has and ids.tolist() == [0, 2]
    arr["id"] = [0, 0, 0]
    arr = arr.astype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("id", "f4")])
    arr["id"] = [0.5, 1, 2]
    with pytest.raises(PointCloudError, match="non-negative integers"):
        fiducials_from_cloud(array_to_cloud(arr))


# ---------------------------------------------------------------------------------------------------------------
# sensor_msgs_py's reading interface (read_points, read_points_numpy, read_points_list)
# ---------------------------------------------------------------------------------------------------------------
# sensor_msgs_py is not installable here (no wheel). The reference below is its documented behaviour (Jazzy,
# sensor_msgs_py 5.3: count-k fields read as name_0..name_{k-1}, unnamed fields as unnamed_field_<i>, skip_nans
# drops points with a NaN in any selected field, uvs are flat indices applied after skip_nans) built on the
# struct decoder above, which shares no code with rbot_msgs_py.

def reference_read_points(msg, field_names=None, skip_nans=False, uvs=None) -> list[tuple[str, list]]:
    """[(field name, values over points)] in the order read_points returns, from reference_decode."""
    named = [PointField(name=f.name or f"unnamed_field_{i}", offset=f.offset, datatype=f.datatype, count=f.count)
             for i, f in enumerate(msg.fields)]
    renamed = make_msg(named, bytes(msg.data), width=msg.width, height=msg.height, point_step=msg.point_step,
                       row_step=msg.row_step, big=msg.is_bigendian)
    ref = reference_decode(renamed)
    columns = []
    for f in named:
        v = ref[f.name].reshape(msg.width * msg.height, *(() if f.count == 1 else (f.count,)))
        columns += [(f.name, v.tolist())] if f.count == 1 else [(f"{f.name}_{a}", v[:, a].tolist())
                                                                 for a in range(f.count)]
    if field_names is not None:
        by_name = dict(columns)
        columns = [(n, by_name[n]) for n in field_names]
    rows = list(range(msg.width * msg.height))
    if skip_nans:
        rows = [r for r in rows if not any(isinstance(c[r], float) and math.isnan(c[r]) for _, c in columns)]
    if uvs is not None:
        rows = [rows[i] for i in uvs]
    return [(n, [c[r] for r in rows]) for n, c in columns]


def _assert_read_points_match(got: np.ndarray, want: list[tuple[str, list]]) -> None:
    assert list(got.dtype.names) == [n for n, _ in want]
    for name, values in want:
        np.testing.assert_array_equal(np.asarray(got[name]).reshape(-1).astype(np.float64),
                                      np.asarray(values, dtype=np.float64), err_msg=name)


@NAN_CAST
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts(), st.booleans(), st.data())
def test_read_points_matches_the_documented_sensor_msgs_py_result(msg, skip_nans, data):
    from rbot_msgs_py.pointcloud2 import read_points

    before = bytes(msg.data)
    names = [n for n, _ in reference_read_points(msg)]
    field_names = data.draw(st.one_of(st.none(), st.permutations(names).flatmap(
        lambda p: st.integers(1, len(p)).map(lambda k: p[:k]))))
    n_rows = len(reference_read_points(msg, field_names, skip_nans)[0][1])
    uvs = data.draw(st.one_of(st.none(), st.lists(st.integers(0, n_rows - 1), max_size=5) if n_rows else st.none()))
    got = read_points(msg, field_names=field_names, skip_nans=skip_nans, uvs=uvs)
    _assert_read_points_match(got, reference_read_points(msg, field_names, skip_nans, uvs))
    assert bytes(msg.data) == before  # sensor_msgs_py byteswaps big-endian messages in place; we never do


def _lidar_like(big: bool, row_pad: int = 0):
    """A 3 x 2 organized cloud: x, y, z FLOAT32, intensity FLOAT32, ring UINT16, a NaN point, packed by hand."""
    rows = [(1.0, 2.0, 3.0, 10.0, 1), (math.nan, math.nan, math.nan, 0.0, 2), (4.0, 5.0, 6.0, 11.0, 3),
            (7.0, 8.0, 9.0, 12.0, 4), (-1.0, -2.0, -3.0, 13.0, 5), (0.5, 0.25, 0.125, 14.0, 6)]
    e = ">" if big else "<"
    step, width, height = 20, 2, 3
    data = b""
    for r in range(height):
        data += b"".join(struct.pack(e + "ffffH2x", *rows[r * width + c]) for c in range(width)) + b"\xee" * row_pad
    fields = [PointField(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z",
                                                                                          "intensity"))]
    fields.append(PointField(name="ring", offset=16, datatype=PointField.UINT16, count=1))
    return make_msg(fields, data, width=width, height=height, point_step=step, row_step=step * width + row_pad,
                    big=big), rows


@pytest.mark.parametrize("big", [False, True])
@pytest.mark.parametrize("row_pad", [0, 6])
def test_read_points_numpy_list_and_organized_shape(big, row_pad):
    from rbot_msgs_py.pointcloud2 import read_points, read_points_list, read_points_numpy

    msg, rows = _lidar_like(big, row_pad)
    before = bytes(msg.data)
    xyz = read_points_numpy(msg, field_names=["x", "y", "z"], skip_nans=True)
    np.testing.assert_array_equal(xyz, np.array([r[:3] for r in rows if not math.isnan(r[0])], np.float32))
    grid = read_points(msg, reshape_organized_cloud=True)
    assert grid.shape == (3, 2)  # (height, width); sensor_msgs_py gives (width, height)
    assert grid[1, 0]["ring"] == 3 and grid[2, 1]["x"] == np.float32(0.5)  # row 1, column 0 is point 2
    assert read_points_numpy(msg, ["z", "x"], reshape_organized_cloud=True).shape == (3, 2, 2)
    points = read_points_list(msg, field_names=["ring", "intensity"], uvs=[5, 0])
    assert [type(p).__name__ for p in points] == ["Point", "Point"]
    assert [(p.ring, p.intensity) for p in points] == [(6, 14.0), (1, 10.0)]
    assert bytes(msg.data) == before
    if not big:
        assert not read_points(msg).flags.writeable or row_pad  # a view onto the message cannot write it


def test_read_points_errors_are_value_errors_not_asserts():
    from rbot_msgs_py.pointcloud2 import read_points, read_points_numpy

    msg, _ = _lidar_like(False)
    with pytest.raises(PointCloudError, match=r"\['nope'\] are not in the cloud"):
        read_points(msg, field_names=["x", "nope"])
    with pytest.raises(PointCloudError, match="one datatype"):
        read_points_numpy(msg)  # float32 and uint16 fields together
    with pytest.raises(PointCloudError, match="PointCloud2"):
        read_points(b"not a cloud")
    with pytest.raises(PointCloudError, match="reshape_organized_cloud"):
        read_points(msg, skip_nans=True, reshape_organized_cloud=True)


def test_skip_nans_does_not_trust_a_false_is_dense():
    from rbot_msgs_py.pointcloud2 import read_points

    msg, rows = _lidar_like(False)
    msg.is_dense = True  # a wrong claim: point 1 is NaN
    assert read_points(msg, skip_nans=True).shape == (5,)


@pytest.mark.parametrize("where", ["intensity", "normal", "x"])
def test_is_dense_false_when_any_float_field_holds_a_nan(where):
    fields = [PointField(name="x", offset=0, datatype=7, count=1), PointField(name="y", offset=4, datatype=7, count=1),
              PointField(name="z", offset=8, datatype=7, count=1),
              PointField(name="intensity", offset=12, datatype=7, count=1),
              PointField(name="normal", offset=16, datatype=8, count=3)]
    pts = np.ones((4, 7))
    column = {"x": 0, "intensity": 3, "normal": 5}[where]  # normal_1: a count-3 field's middle value
    assert create_cloud("f", fields, pts).is_dense
    pts[2, column] = np.nan
    assert not create_cloud("f", fields, pts).is_dense
    no_xyz = [PointField(name="normal", offset=0, datatype=8, count=3)]
    assert not create_cloud("f", no_xyz, np.array([[0.0, np.nan, 1.0]])).is_dense
