"""A sensor_msgs/PointCloud2 read straight from its serialized bytes, what a raw subscription (``raw=True``) takes.

A 640x480 depth frame is 3.7 MB. Taken as a message, rclpy deserializes it into the C struct and then copies it
twice more into a Python ``array.array`` (``rosidl_generator_py``'s ``frombytes``), on the executor's thread, for
every frame, including those a newer frame overtakes before anyone reads them. Taken raw, it is one ``bytes``
object; :func:`cloud_from_cdr` reads the header, sizes and fields (a few hundred bytes) and leaves the points where
they are: :attr:`CloudView.data` is a view of the bytes, which :func:`rbot_msgs_py.pointcloud2.cloud_to_array`
reads without copying, as it reads a message's ``data``.

The layout is OMG CDR (XCDR1) as rmw_fastrtps writes it: a 4-byte encapsulation header (``00 01`` little endian,
``00 00`` big endian), then the fields in order, each aligned to its size from the end of that header. Bytes with
another encapsulation (XCDR2, which a DDS vendor may choose) are deserialized by rclpy instead, so they are read
too, only more slowly.

Truncated or inconsistent bytes raise :class:`PointCloudError` naming the field and the byte offset; the sizes and
layout the points need are then checked by ``cloud_to_array`` as for any message.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from rbot_msgs_py.pointcloud2_read import PointCloudError

__all__ = ["CloudView", "cloud_from_cdr"]

_ORDER = {b"\x00\x00": ">", b"\x00\x01": "<"}  # CDR_BE, CDR_LE encapsulation identifiers
_HEADER = 4  # encapsulation bytes; alignment counts from their end


@dataclass(frozen=True)
class CloudView:
    """The fields of a PointCloud2 as ``cloud_to_array`` and ``cloud_to_xyz`` read them; ``data`` is a read-only
    view of the serialized bytes (keep them alive as long as the view)."""

    header: Header
    height: int
    width: int
    fields: tuple[PointField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


class _Reader:
    """Sequential reads of CDR primitives, each aligned to its size, with the offset in every error."""

    def __init__(self, buf: memoryview, order: str) -> None:
        self.buf, self.order, self.pos = buf, order, _HEADER

    def _take(self, n: int, what: str) -> int:
        start = self.pos
        if n < 0 or start + n > self.buf.nbytes:
            raise PointCloudError(f"serialized PointCloud2 is truncated: {what} needs {n} bytes at byte {start}, "
                                  f"{self.buf.nbytes} bytes in all")
        self.pos += n
        return start

    def uint(self, size: int, what: str) -> int:
        self.pos += -(self.pos - _HEADER) % size
        fmt = self.order + {1: "B", 4: "I"}[size]
        return struct.unpack_from(fmt, self.buf, self._take(size, what))[0]

    def int32(self, what: str) -> int:
        self.pos += -(self.pos - _HEADER) % 4
        return struct.unpack_from(self.order + "i", self.buf, self._take(4, what))[0]

    def string(self, what: str) -> str:
        n = self.uint(4, f"{what}'s length")
        start = self._take(n, what)
        raw = self.buf[start:start + n]
        if n == 0 or raw[n - 1] != 0:
            raise PointCloudError(f"serialized PointCloud2: {what} at byte {start} is not a NUL-terminated string")
        try:
            return bytes(raw[:n - 1]).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PointCloudError(f"serialized PointCloud2: {what} at byte {start} is not UTF-8: {exc}") from None

    def octets(self, what: str) -> memoryview:
        n = self.uint(4, f"{what}'s length")
        start = self._take(n, what)
        return self.buf[start:start + n]


def cloud_from_cdr(serialized: bytes) -> CloudView | PointCloud2:
    """The cloud in ``serialized`` (a raw subscription's bytes): a :class:`CloudView` of XCDR1 bytes, or rclpy's
    deserialized PointCloud2 for another encapsulation. Raises PointCloudError for bytes that are not one."""
    buf = memoryview(serialized).cast("B")
    order = _ORDER.get(bytes(buf[:2]))
    if order is None:
        return _deserialized(serialized)
    r = _Reader(buf, order)
    stamp = Time(sec=r.int32("header.stamp.sec"), nanosec=r.uint(4, "header.stamp.nanosec"))
    header = Header(stamp=stamp, frame_id=r.string("header.frame_id"))
    height, width = r.uint(4, "height"), r.uint(4, "width")
    fields = []
    for i in range(r.uint(4, "the number of fields")):
        if i >= 1024:  # a corrupt count would otherwise loop over gigabytes of nothing
            raise PointCloudError(f"serialized PointCloud2 claims more than 1024 fields (at byte {r.pos})")
        name = r.string(f"fields[{i}].name")
        offset, datatype = r.uint(4, f"fields[{i}].offset"), r.uint(1, f"fields[{i}].datatype")
        fields.append(PointField(name=name, offset=offset, datatype=datatype, count=r.uint(4, f"fields[{i}].count")))
    big = r.uint(1, "is_bigendian")
    point_step, row_step = r.uint(4, "point_step"), r.uint(4, "row_step")
    data = r.octets("data")
    return CloudView(header, height, width, tuple(fields), big != 0, point_step, row_step, data.toreadonly(),
                     r.uint(1, "is_dense") != 0)


def _deserialized(serialized: bytes) -> PointCloud2:
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(bytes(serialized), PointCloud2)
    except Exception as exc:  # noqa: BLE001 - rclpy raises a bare RuntimeError-like _rclpy error for bad bytes
        head = bytes(serialized[:4]).hex(" ")
        raise PointCloudError(f"serialized PointCloud2 (encapsulation {head}) could not be deserialized: "
                              f"{exc}") from None
