"""CDR (little-endian, XCDR1 plain) encoding of the message types of recording format v1.1.

Hand-written for speed: the recorder serializes every sample in the caller's control loop, and mcap-ros2-support's
dynamic serializer is ~10x slower. Alignment is relative to the end of the 4-byte encapsulation header, as in ROS 2.
The tests check every codec against mcap-ros2-support in both directions. Types not listed here (other topics of an
imported bag) are decoded with mcap-ros2-support.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, Sequence

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE
_NS = 1_000_000_000


def split_stamp(t_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in ns."""
    sec, nsec = divmod(int(t_ns), _NS)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f"time {t_ns} ns does not fit builtin_interfaces/Time")
    return sec, nsec


class CdrWriter:
    """Appends CDR fields to a buffer that starts with the encapsulation header."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def _pack(self, fmt: str, size: int, *values: Any) -> None:
        self._align(size)
        self.buf += struct.pack(fmt, *values)

    def u32(self, v: int) -> None:
        self._pack("<I", 4, v)

    def i32(self, v: int) -> None:
        self._pack("<i", 4, v)

    def boolean(self, v: bool) -> None:
        self.buf.append(1 if v else 0)

    def f64s(self, values: Sequence[float]) -> None:
        """A fixed-size float64 array (or consecutive float64 fields)."""
        if values:
            self._pack(f"<{len(values)}d", 8, *values)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def stamp(self, t_ns: int) -> None:
        self._pack("<iI", 4, *split_stamp(t_ns))

    def header(self, t_ns: int, frame_id: str) -> None:
        self.stamp(t_ns)
        self.string(frame_id)

    def f64_seq(self, values: Sequence[float]) -> None:
        self.u32(len(values))
        self.f64s(values)

    def string_seq(self, values: Sequence[str]) -> None:
        self.u32(len(values))
        for s in values:
            self.string(s)

    def bool_seq(self, values: Sequence[bool]) -> None:
        self.u32(len(values))
        self.buf += bytes(1 if v else 0 for v in values)

    def octets(self, data: bytes) -> None:
        """uint8[]"""
        self.u32(len(data))
        self.buf += data

    def bytes(self) -> bytes:
        return bytes(self.buf)


class CdrReader:
    """Reads CDR fields in order; raises ValueError on a short or malformed buffer."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[1] != 0x01:
            raise ValueError("not little-endian CDR (bad encapsulation header)")
        self.data = memoryview(data)
        self.pos = 4

    def _unpack(self, fmt: str, size: int, nbytes: int) -> tuple:
        self.pos += (-(self.pos - 4)) % size
        end = self.pos + nbytes
        if end > len(self.data):
            raise ValueError("message ends early")
        values = struct.unpack_from(fmt, self.data, self.pos)
        self.pos = end
        return values

    def u32(self) -> int:
        return self._unpack("<I", 4, 4)[0]

    def boolean(self) -> bool:
        return bool(self._unpack("<B", 1, 1)[0])

    def f64s(self, n: int) -> tuple[float, ...]:
        return self._unpack(f"<{n}d", 8, 8 * n) if n else ()

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.data):
            raise ValueError("bad string length")
        raw = bytes(self.data[self.pos : self.pos + n - 1])
        self.pos += n
        return raw.decode()

    def header(self) -> tuple[int, str]:
        sec, nsec = self._unpack("<iI", 4, 8)
        return sec * _NS + nsec, self.string()

    def f64_seq(self) -> tuple[float, ...]:
        return self.f64s(self.u32())

    def string_seq(self) -> list[str]:
        return [self.string() for _ in range(self.u32())]

    def bool_seq(self) -> list[bool]:
        n = self.u32()
        if self.pos + n > len(self.data):
            raise ValueError("message ends early")
        values = [b != 0 for b in self.data[self.pos : self.pos + n]]
        self.pos += n
        return values

    def octets(self) -> bytes:
        n = self.u32()
        if self.pos + n > len(self.data):
            raise ValueError("message ends early")
        raw = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        return raw


# --- Stamped 6/7-vectors (PoseStamped, TwistStamped, WrenchStamped): precompiled structs per frame id ---------


@lru_cache(maxsize=64)
def _stamped_struct(frame_id: str, n: int) -> struct.Struct:
    raw = frame_id.encode()
    end_of_string = 12 + len(raw) + 1  # sec, nanosec, length, chars, NUL
    pad = (-end_of_string) % 8
    return struct.Struct(f"<4siII{len(raw) + 1}s{pad}x{n}d")


@lru_cache(maxsize=64)
def _frame_bytes(frame_id: str) -> bytes:
    return frame_id.encode() + b"\x00"


def encode_stamped(t_ns: int, frame_id: str, values: Sequence[float]) -> bytes:
    """A std_msgs/Header followed by len(values) float64 (pose: 7, twist and wrench: 6)."""
    sec, nsec = split_stamp(t_ns)
    raw = _frame_bytes(frame_id)
    return _stamped_struct(frame_id, len(values)).pack(ENCAPSULATION, sec, nsec, len(raw), raw, *values)


def decode_stamped(data: bytes, n: int) -> tuple:
    """(stamp_ns, frame_id, v_0 .. v_{n-1}) of a stamped 6/7-vector message."""
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    return (stamp_ns, frame_id, *r.f64s(n))


# --- Messages with strings and sequences ---------------------------------------------------------------------


def encode_compressed_image(t_ns: int, frame_id: str, fmt: str, data: bytes) -> bytes:
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(fmt)
    w.octets(data)
    return w.bytes()


def decode_compressed_image(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    return stamp_ns, frame_id, r.string(), r.octets()


def encode_camera_info(
    t_ns: int, frame_id: str, *, height: int, width: int, distortion_model: str, d: Sequence[float],
    k: Sequence[float], r: Sequence[float], p: Sequence[float], binning_x: int = 0, binning_y: int = 0,
    roi: tuple[int, int, int, int, bool] = (0, 0, 0, 0, False),
) -> bytes:
    if (len(k), len(r), len(p)) != (9, 9, 12):
        raise ValueError("camera_info needs k and r of 9 values and p of 12")
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.u32(height)
    w.u32(width)
    w.string(distortion_model)
    w.f64_seq(d)
    w.f64s(k)
    w.f64s(r)
    w.f64s(p)
    w.u32(binning_x)
    w.u32(binning_y)
    for v in roi[:4]:
        w.u32(v)
    w.boolean(roi[4])
    return w.bytes()


def decode_camera_info(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    height, width, model = r.u32(), r.u32(), r.string()
    d = r.f64_seq()
    k, rr, p = r.f64s(9), r.f64s(9), r.f64s(12)
    binning = (r.u32(), r.u32())
    roi = (r.u32(), r.u32(), r.u32(), r.u32(), r.boolean())
    return stamp_ns, frame_id, height, width, model, d, k, rr, p, *binning, roi


def encode_primitive(t_ns: int, frame_id: str, name: str, index: int, params: dict[str, float]) -> bytes:
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(name)
    w.u32(index)
    w.string_seq(list(params))
    w.f64_seq([float(v) for v in params.values()])
    return w.bytes()


def decode_primitive(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    name, index = r.string(), r.u32()
    names, values = r.string_seq(), r.f64_seq()
    if len(names) != len(values):
        raise ValueError("param_names and param_values differ in length")
    return stamp_ns, frame_id, name, index, dict(zip(names, values))


def encode_symbolic_state(
    t_ns: int, frame_id: str, state: str, predicates: dict[str, bool], measures: dict[str, float]
) -> bytes:
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(state)
    w.string_seq(list(predicates))
    w.bool_seq(list(predicates.values()))
    w.string_seq(list(measures))
    w.f64_seq([float(v) for v in measures.values()])
    return w.bytes()


def decode_symbolic_state(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    state = r.string()
    pred_names, pred_values = r.string_seq(), r.bool_seq()
    measure_names, measure_values = r.string_seq(), r.f64_seq()
    if len(pred_names) != len(pred_values) or len(measure_names) != len(measure_values):
        raise ValueError("name and value sequences differ in length")
    return stamp_ns, frame_id, state, dict(zip(pred_names, pred_values)), dict(zip(measure_names, measure_values))


def encode_belief(t_ns: int, frame_id: str, estimator: str, estimate: str, states: Sequence[str],
                  probabilities: Sequence[float]) -> bytes:
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(estimator)
    w.string(estimate)
    w.string_seq(list(states))
    w.f64_seq([float(v) for v in probabilities])
    return w.bytes()


def decode_belief(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    estimator, estimate = r.string(), r.string()
    names, values = r.string_seq(), r.f64_seq()
    if len(names) != len(values):
        raise ValueError("state_names and probabilities differ in length")
    return stamp_ns, frame_id, estimator, estimate, dict(zip(names, values))


def encode_decision(t_ns: int, frame_id: str, source: str, target: str, reason: str) -> bytes:
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(source)
    w.string(target)
    w.string(reason)
    return w.bytes()


def decode_decision(data: bytes) -> tuple:
    r = CdrReader(data)
    stamp_ns, frame_id = r.header()
    return stamp_ns, frame_id, r.string(), r.string(), r.string()


def encode_tf_message(transforms: Sequence[tuple]) -> bytes:
    """tf2_msgs/TFMessage of transforms ``(stamp_ns, parent, child, x, y, z, qx, qy, qz, qw)`` (m, unit
    quaternion x y z w: the child frame's pose in the parent frame)."""
    w = CdrWriter()
    w.u32(len(transforms))
    for stamp_ns, parent, child, *values in transforms:
        w.header(stamp_ns, parent)
        w.string(child)
        w.f64s(values)
    return w.bytes()


@lru_cache(maxsize=64)
def _single_tf_struct(parent: str, child: str) -> struct.Struct:
    a, b = len(parent.encode()) + 1, len(child.encode()) + 1  # with the NUL
    end_parent = 16 + a  # count, sec, nanosec, length, chars
    pad_parent = (-end_parent) % 4
    end_child = end_parent + pad_parent + 4 + b
    return struct.Struct(f"<4sIiII{a}s{pad_parent}xI{b}s{(-end_child) % 8}x7d")


def encode_tf_single(t_ns: int, parent: str, child: str, values: Sequence[float]) -> bytes:
    """A tf2_msgs/TFMessage of one transform (the pose's, at every pose sample): ``encode_tf_message`` of
    ``[(t_ns, parent, child, *values)]``, through a precompiled struct."""
    sec, nsec = split_stamp(t_ns)
    a, b = _frame_bytes(parent), _frame_bytes(child)
    return _single_tf_struct(parent, child).pack(ENCAPSULATION, 1, sec, nsec, len(a), a, len(b), b, *values)


def decode_tf_message(data: bytes) -> tuple:
    """(stamp_ns, parent of the first transform (0, "" without one), transforms) of a tf2_msgs/TFMessage;
    ``transforms`` is a tuple of ``(stamp_ns, parent, child, x, y, z, qx, qy, qz, qw)``."""
    r = CdrReader(data)
    transforms = []
    for _ in range(r.u32()):
        stamp_ns, parent = r.header()
        child = r.string()
        transforms.append((stamp_ns, parent, child, *r.f64s(7)))
    first = transforms[0][:2] if transforms else (0, "")
    return (*first, tuple(transforms))


@dataclass(frozen=True)
class Codec:
    """Decoder of one message type into a row: (stamp_ns, frame_id, *fields); ``columns`` names the fields."""

    decode: Callable[[bytes], tuple]
    columns: tuple[str, ...]


DECODERS: dict[str, Codec] = {
    "geometry_msgs/msg/PoseStamped": Codec(lambda b: decode_stamped(b, 7),
                                           ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")),
    "geometry_msgs/msg/TwistStamped": Codec(lambda b: decode_stamped(b, 6),
                                            ("vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps", "wz_radps")),
    "geometry_msgs/msg/WrenchStamped": Codec(lambda b: decode_stamped(b, 6),
                                             ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")),
    "sensor_msgs/msg/CompressedImage": Codec(decode_compressed_image, ("format", "data")),
    "sensor_msgs/msg/CameraInfo": Codec(decode_camera_info, (
        "height", "width", "distortion_model", "d", "k", "r", "p", "binning_x", "binning_y", "roi")),
    "nistbench_msgs/msg/Primitive": Codec(decode_primitive, ("name", "index", "params")),
    "nistbench_msgs/msg/SymbolicState": Codec(decode_symbolic_state, ("state", "predicates", "measures")),
    "nistbench_msgs/msg/Belief": Codec(decode_belief, ("estimator", "estimate", "probabilities")),
    "nistbench_msgs/msg/Decision": Codec(decode_decision, ("source", "target", "reason")),
    "tf2_msgs/msg/TFMessage": Codec(decode_tf_message, ("transforms",)),
}
