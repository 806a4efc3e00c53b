"""Fast CDR (little-endian, XCDR1 as ROS 2 writes it) decoders for the three high-rate contract
types: JointState, PointCloud2, PoseStamped. About 10x faster than the generic rosbags
deserializer for these messages; the reader falls back to rosbags for everything else and for
any payload these decoders refuse (big-endian, malformed). The objects they return carry the
same field names as the ROS messages (only the fields the series use)."""
from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np

from . import types as T

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_F8X3 = struct.Struct("<3d")
_F8X4 = struct.Struct("<4d")
_LE_HEADERS = (b"\x00\x01\x00\x00", b"\x00\x01\x00\x01", b"\x00\x01\x00\x02", b"\x00\x01\x00\x03")


class _Buf:
    __slots__ = ("b", "p")

    def __init__(self, data: bytes) -> None:
        if data[:4] not in _LE_HEADERS:
            raise ValueError(f"not little-endian CDR (encapsulation {data[:4].hex()})")
        self.b = memoryview(data)[4:]
        self.p = 0

    def align(self, n: int) -> None:
        self.p += (-self.p) % n

    def u32(self) -> int:
        self.align(4)
        v = _U32.unpack_from(self.b, self.p)[0]
        self.p += 4
        return v

    def u8(self) -> int:
        v = self.b[self.p]
        self.p += 1
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.p + n > len(self.b):
            raise ValueError("bad string length")
        s = bytes(self.b[self.p:self.p + n - 1]).decode()
        self.p += n
        return s

    def f64_array(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.zeros(0)
        self.align(8)
        end = self.p + 8 * n
        if end > len(self.b):
            raise ValueError("float64 sequence runs past the end")
        a = np.frombuffer(self.b[self.p:end], dtype="<f8")
        self.p = end
        return a

    def header(self) -> SimpleNamespace:
        self.align(4)
        sec, nsec = _STAMP.unpack_from(self.b, self.p)
        self.p += 8
        return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec), frame_id=self.string())


_names_cache: list[tuple[bytes, list[str]]] = []  # raw bytes of recent name sequences, their strings


def joint_state(data: bytes) -> SimpleNamespace:
    r = _Buf(data)
    h = r.header()
    r.align(4)
    start = r.p
    for raw, cached in _names_cache:
        # Every message of a topic repeats the same names (16 joints, 8 extrinsics): match the
        # bytes instead of re-parsing the strings.
        if r.b[start:start + len(raw)] == raw:
            names = list(cached)
            r.p = start + len(raw)
            break
    else:
        names = [r.string() for _ in range(r.u32())]
        _names_cache.insert(0, (bytes(r.b[start:r.p]), list(names)))
        del _names_cache[4:]
    return SimpleNamespace(header=h, name=names, position=r.f64_array(), velocity=r.f64_array(),
                           effort=r.f64_array())


def pose_stamped(data: bytes) -> SimpleNamespace:
    r = _Buf(data)
    h = r.header()
    r.align(8)
    x, y, z = _F8X3.unpack_from(r.b, r.p)
    qx, qy, qz, qw = _F8X4.unpack_from(r.b, r.p + 24)
    return SimpleNamespace(header=h, pose=SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z),
                                                          orientation=SimpleNamespace(x=qx, y=qy, z=qz, w=qw)))


def point_cloud2(data: bytes) -> SimpleNamespace:
    r = _Buf(data)
    h = r.header()
    height, width = r.u32(), r.u32()
    fields = []
    for _ in range(r.u32()):
        name = r.string()
        offset = r.u32()
        datatype = r.u8()
        count = r.u32()
        fields.append(SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count))
    is_big = bool(r.u8())
    point_step, row_step = r.u32(), r.u32()
    n = r.u32()
    if r.p + n > len(r.b):
        raise ValueError("data runs past the end")
    payload = np.frombuffer(r.b[r.p:r.p + n], dtype=np.uint8)
    return SimpleNamespace(header=h, height=height, width=width, fields=fields, is_bigendian=is_big,
                           point_step=point_step, row_step=row_step, data=payload)


FAST = {T.JOINT_STATE: joint_state, T.POSE_STAMPED: pose_stamped, T.POINT_CLOUD2: point_cloud2}


def deserialize(data: bytes, msgtype: str):
    """Decode with the fast path when there is one, else (or when it refuses) with rosbags."""
    fast = FAST.get(msgtype)
    if fast is not None:
        try:
            return fast(data)
        except (ValueError, struct.error, IndexError):
            pass
    return T.typestore().deserialize_cdr(data, msgtype)
