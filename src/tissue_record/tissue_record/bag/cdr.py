"""Fast reading of the two bulky message types of a bag from their CDR bytes. No rclpy.

A main job's bags hold about 86,000 ``sensor_msgs/PointCloud2`` and ``nav_msgs/Path`` messages;
rosbags' generic deserialiser builds a dataclass per message, header and point field, which was
a third of ``tissue-report``'s time. ``parse`` reads the same fields with ``struct`` and gives
the point data as a ``memoryview`` of the serialised bytes (no copy), in objects whose
attributes have the names the message classes have, so ``tissue_contract.codecs`` decodes them as it
decodes an rclpy message or a rosbags one: one decoder, the same arrays.

Only little-endian CDR (encapsulation ``00 01``, what ROS 2 writes) is read here; ``parse``
returns None for anything else (another message type, big-endian CDR, a truncated message) and
the caller falls back to rosbags. tests/record/test_cdr.py checks every field against rosbags.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass


POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
PATH = "nav_msgs/msg/Path"

_LITTLE_ENDIAN_CDR = b"\x00\x01"
_BODY = 4
"""The encapsulation header's size: CDR alignment counts from the body after it."""
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iII")  # sec, nanosec, frame_id length
_U32X2 = struct.Struct("<II")
_U32X3 = struct.Struct("<III")
_POSE = struct.Struct("<7d")  # position x, y, z, orientation x, y, z, w


@dataclass(frozen=True, slots=True)
class Time:
    sec: int
    nanosec: int


@dataclass(frozen=True, slots=True)
class Header:
    stamp: Time
    frame_id: str


@dataclass(frozen=True, slots=True)
class PointField:
    name: str
    offset: int
    datatype: int
    count: int


@dataclass(frozen=True, slots=True)
class PointCloud2:
    header: Header
    height: int
    width: int
    fields: tuple[PointField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


@dataclass(frozen=True, slots=True)
class Point:
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class Quaternion:
    x: float
    y: float
    z: float
    w: float


@dataclass(frozen=True, slots=True)
class Pose:
    position: Point
    orientation: Quaternion


@dataclass(frozen=True, slots=True)
class PoseStamped:
    header: Header
    pose: Pose


@dataclass(frozen=True, slots=True)
class Path:
    header: Header
    poses: tuple[PoseStamped, ...]


class _Reader:
    """A cursor over one message's CDR body; positions count from the body's start."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes) -> None:
        self.buf, self.pos = buf, 0

    def align(self, size: int) -> None:
        self.pos = (self.pos + size - 1) & -size

    def u32(self) -> int:
        self.align(4)
        value = _U32.unpack_from(self.buf, _BODY + self.pos)[0]
        self.pos += 4
        return int(value)

    def u32x3(self) -> tuple[int, int, int]:
        self.align(4)
        values = _U32X3.unpack_from(self.buf, _BODY + self.pos)
        self.pos += 12
        return values

    def u8(self) -> int:
        value = self.buf[_BODY + self.pos]
        self.pos += 1
        return int(value)

    def string(self) -> str:
        size = self.u32()
        start = _BODY + self.pos
        if size == 0 or start + size > len(self.buf):
            raise ValueError("not a CDR string")
        self.pos += size
        return self.buf[start:start + size - 1].decode()  # without its terminating NUL

    def header(self) -> Header:
        self.align(4)
        sec, nanosec, size = _STAMP.unpack_from(self.buf, _BODY + self.pos)
        self.pos += 8
        if size == 0:
            raise ValueError("not a CDR string")
        return Header(Time(sec, nanosec), self.string())


_Layout = tuple[bytes, tuple[int, int, tuple["PointField", ...], bool, int, int]]
_LAYOUTS: list[_Layout] = []
"""The latest distinct cloud layouts (the bytes from height to row_step, and their values):
a topic's clouds share one, so its fields are parsed once, not per message."""
_MAX_LAYOUTS = 16


def _layout(r: _Reader) -> tuple[int, int, tuple[PointField, ...], bool, int, int]:
    """height, width, fields, is_bigendian, point_step, row_step (4-aligned start)."""
    start = _BODY + r.pos
    for region, values in _LAYOUTS:
        if r.buf.startswith(region, start):
            r.pos += len(region)
            return values
    height, width, count = r.u32x3()
    fields = []
    for _ in range(count):
        name = r.string()
        offset = r.u32()
        datatype = r.u8()
        fields.append(PointField(name, offset, datatype, r.u32()))
    bigendian = bool(r.u8())
    r.align(4)
    point_step, row_step = _U32X2.unpack_from(r.buf, _BODY + r.pos)
    r.pos += 8
    found = (height, width, tuple(fields), bigendian, point_step, row_step)
    _LAYOUTS.insert(0, (r.buf[start:_BODY + r.pos], found))
    del _LAYOUTS[_MAX_LAYOUTS:]
    return found


def _cloud(r: _Reader) -> PointCloud2:
    header = r.header()
    r.align(4)
    height, width, fields, bigendian, point_step, row_step = _layout(r)
    size = r.u32()
    start = _BODY + r.pos
    if start + size >= len(r.buf):  # the data and is_dense must follow
        raise ValueError("truncated point data")
    r.pos += size
    return PointCloud2(header, height, width, fields, bigendian, point_step, row_step,
                       memoryview(r.buf)[start:start + size], bool(r.u8()))


def _path(r: _Reader) -> Path:
    header = r.header()
    poses = []
    for _ in range(r.u32()):
        pose_header = r.header()
        r.align(8)
        x, y, z, qx, qy, qz, qw = _POSE.unpack_from(r.buf, _BODY + r.pos)
        r.pos += _POSE.size
        poses.append(PoseStamped(pose_header, Pose(Point(x, y, z), Quaternion(qx, qy, qz, qw))))
    return Path(header, tuple(poses))


_PARSERS = {POINT_CLOUD2: _cloud, PATH: _path}


def parse(raw: bytes | memoryview, msgtype: str) -> PointCloud2 | Path | None:
    """The message of type ``msgtype`` serialised in ``raw``; None where this module does not
    read it (the caller deserialises it another way)."""
    parser = _PARSERS.get(msgtype)
    buf = raw if isinstance(raw, bytes) else bytes(raw)
    if parser is None or not buf.startswith(_LITTLE_ENDIAN_CDR):
        return None
    try:
        return parser(_Reader(buf))
    except (ValueError, IndexError, struct.error, UnicodeDecodeError):
        return None
