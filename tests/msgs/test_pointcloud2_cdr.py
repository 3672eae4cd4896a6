"""rbot_msgs_py.pointcloud2_cdr against two references: rclpy's own serializer (the bytes a raw subscription gets,
parsed here and compared field by field with the message they came from) and an encoder written here from the
CDR rules (each primitive aligned to its size from the end of the 4-byte encapsulation header), which gives the
big-endian encapsulation rclpy never writes on this host and is itself checked against rclpy's deserializer.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

from rbot_msgs_py.pointcloud2 import PointCloudError, cloud_to_array, create_cloud_xyz
from rbot_msgs_py.pointcloud2_cdr import CloudView, cloud_from_cdr


class _Encoder:
    """CDR (XCDR1) bytes, written from the spec: the test's own encoder, sharing nothing with the module."""

    def __init__(self, order: str) -> None:
        self.order = order
        self.out = bytearray(b"\x00\x00\x00\x00" if order == ">" else b"\x00\x01\x00\x00")

    def put(self, code: str, value) -> None:
        size = struct.calcsize(code)
        self.out += b"\x00" * (-(len(self.out) - 4) % size)
        self.out += struct.pack(self.order + code, value)

    def string(self, s: str) -> None:
        raw = s.encode() + b"\x00"
        self.put("I", len(raw))
        self.out += raw

    def cloud(self, m: PointCloud2) -> bytes:
        self.put("i", m.header.stamp.sec)
        self.put("I", m.header.stamp.nanosec)
        self.string(m.header.frame_id)
        self.put("I", m.height)
        self.put("I", m.width)
        self.put("I", len(m.fields))
        for f in m.fields:
            self.string(f.name)
            self.put("I", f.offset)
            self.put("B", f.datatype)
            self.put("I", f.count)
        self.put("B", int(m.is_bigendian))
        self.put("I", m.point_step)
        self.put("I", m.row_step)
        self.put("I", len(m.data))
        self.out += bytes(m.data)
        self.put("B", int(m.is_dense))
        return bytes(self.out)


def _same(view, msg: PointCloud2) -> None:
    assert (view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id) == (
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
    assert (view.height, view.width, view.is_bigendian, view.point_step, view.row_step, view.is_dense) == (
        msg.height, msg.width, msg.is_bigendian, msg.point_step, msg.row_step, msg.is_dense)
    assert [(f.name, f.offset, f.datatype, f.count) for f in view.fields] == [
        (f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert bytes(view.data) == bytes(msg.data)


names = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), min_size=1, max_size=9)


@st.composite
def clouds(draw) -> PointCloud2:
    m = PointCloud2()
    m.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
    m.header.stamp.nanosec = draw(st.integers(0, 2**32 - 1))
    m.header.frame_id = draw(st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
                                     max_size=12))
    m.height, m.width = draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 2**32 - 1))
    m.fields = [PointField(name=n, offset=draw(st.integers(0, 2**32 - 1)), datatype=draw(st.integers(0, 255)),
                           count=draw(st.integers(0, 2**32 - 1))) for n in draw(st.lists(names, max_size=5))]
    m.is_bigendian, m.is_dense = draw(st.booleans()), draw(st.booleans())
    m.point_step, m.row_step = draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 2**32 - 1))
    m.data = draw(st.binary(max_size=64))
    return m


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clouds())
def test_rclpys_bytes_read_back_as_the_message(msg):
    view = cloud_from_cdr(serialize_message(msg))
    assert isinstance(view, CloudView)
    _same(view, msg)


@settings(max_examples=100, deadline=None)
@given(clouds())
def test_the_tests_encoder_writes_what_rclpy_reads(msg):
    _same(deserialize_message(_Encoder("<").cloud(msg), PointCloud2), msg)


@settings(max_examples=200, deadline=None)
@given(clouds())
def test_big_endian_encapsulation(msg):
    _same(cloud_from_cdr(_Encoder(">").cloud(msg)), msg)


def test_a_depth_frame_is_read_in_place():
    xyz = np.random.default_rng(0).normal(size=(480 * 640, 3)).astype(np.float32)
    msg = create_cloud_xyz(xyz, "camera", 1_700_000_000_123_456_789, organized_shape=(480, 640))
    serialized = serialize_message(msg)
    view = cloud_from_cdr(serialized)
    arr = cloud_to_array(view)
    assert arr.shape == (480, 640) and not arr.flags.writeable
    assert np.array_equal(np.stack([arr[k] for k in "xyz"], -1).reshape(-1, 3), xyz)
    assert np.shares_memory(np.frombuffer(serialized, np.uint8), arr.view(np.uint8).ravel()[:1])


def test_every_truncation_names_the_field_and_offset():
    msg = create_cloud_xyz(np.ones((3, 3), np.float32), "cam", 5)
    serialized = serialize_message(msg)
    for cut in range(4, len(serialized)):
        with pytest.raises(PointCloudError, match=r"truncated: .+ at byte \d+"):
            cloud_from_cdr(serialized[:cut])


@pytest.mark.parametrize("where, value, match", [
    ("frame length", 2**31, r"header\.frame_id needs 2147483648 bytes"),
    # past the three real fields the reader meets the bytes after them, padding included, which Fast CDR leaves
    # unwritten (they differ from run to run): any error naming the field and byte where it stopped will do
    ("field count", 2**32 - 1, r"(more than 1024 fields|truncated|fields\[\d+\]\.\w+ at byte \d+)"),
    ("frame NUL", None, r"not a NUL-terminated string"),
])
def test_corrupt_sizes_are_named(where, value, match):
    msg = create_cloud_xyz(np.ones((2, 3), np.float32), "cam", 5)
    b = bytearray(serialize_message(msg))
    if where == "frame length":
        b[12:16] = struct.pack("<I", value)
    elif where == "field count":
        b[28:32] = struct.pack("<I", value)  # after "cam\0" (16..20), height, width
    else:
        b[19] = ord("x")  # the frame id's NUL
    with pytest.raises(PointCloudError, match=match):
        cloud_from_cdr(bytes(b))


def test_an_unknown_encapsulation_is_refused_not_misread():
    serialized = bytearray(serialize_message(create_cloud_xyz(np.ones((2, 3), np.float32), "cam", 5)))
    serialized[:2] = b"\x12\x34"
    with pytest.raises(PointCloudError, match="encapsulation 12 34"):
        cloud_from_cdr(bytes(serialized))
