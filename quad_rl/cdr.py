"""The loop's hot messages as CDR bytes, without building rclpy message objects: what rclpy
publishes for a ``bytes`` payload and hands to a ``raw=True`` subscription. The layouts are
the standard types' (sensor_msgs/JointState, nav_msgs/Odometry), so every other subscriber,
``ros2 topic echo``, a recorder or Foxglove, sees exactly the messages it always saw.

Plain CDR, little endian (encapsulation ``00 01 00 00``), as rmw_fastrtps writes it: each
primitive aligned to its size relative to the end of the 4-byte encapsulation header, strings
as a uint32 length (with the NUL) followed by the bytes and the NUL, sequences as a uint32
count followed by the elements. A buffer that is truncated, too long, big-endian or otherwise
not the layout is a one-line ValueError, never a crash of the node."""

from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

ENCAPSULATION = b'\x00\x01\x00\x00'
_ORIGIN = len(ENCAPSULATION)
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_POSE_TWIST = struct.Struct('<7d')   # position xyz, orientation xyzw
_VECTORS = struct.Struct('<6d')      # linear xyz, angular xyz
# rclpy's serialize_message sizes a payload by its worst-case alignment (up to 7 bytes for each
# sequence of doubles, even an empty one): a decoder accepts that much after the layout.
TAIL_SLACK = 32


def _pad(offset: int, size: int) -> int:
    """Padding before a primitive of ``size`` bytes at ``offset`` (from the buffer start)."""
    return -(offset - _ORIGIN) % size


class _Writer:
    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)
        self.padding: set[int] = set()  # positions of alignment bytes (no data)

    def align(self, size: int) -> int:
        n = _pad(len(self.buf), size)
        self.padding.update(range(len(self.buf), len(self.buf) + n))
        self.buf += b'\x00' * n
        return len(self.buf)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += _U32.pack(value)

    def string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self.u32(len(data))
        self.buf += data

    def doubles(self, values: Sequence[float]) -> int:
        """Offset of the first double (aligned only when there is one, as Fast CDR does)."""
        if values:
            self.align(8)
        start = len(self.buf)
        self.buf += struct.pack(f'<{len(values)}d', *values)
        return start


class _Reader:
    def __init__(self, data, what: str):
        self.data, self.what, self.pos = memoryview(data), what, _ORIGIN
        if len(data) < _ORIGIN or bytes(self.data[:_ORIGIN]) != ENCAPSULATION:
            raise ValueError(f'{what} of {len(data)} bytes is invalid: expected little-endian '
                             f'CDR (encapsulation {ENCAPSULATION.hex(" ")})')

    def _take(self, size: int, align: int) -> int:
        start = self.pos + _pad(self.pos, align)
        if start + size > len(self.data):
            raise ValueError(f'{self.what} of {len(self.data)} bytes is truncated: expected at '
                             f'least {start + size}')
        self.pos = start + size
        return start

    def u32(self) -> int:
        return _U32.unpack_from(self.data, self._take(4, 4))[0]

    def stamp_ns(self) -> int:
        sec, nanosec = _STAMP.unpack_from(self.data, self._take(8, 4))
        return sec * 1_000_000_000 + nanosec

    def string(self) -> str:
        n = self.u32()
        start = self._take(n, 1)
        if n == 0 or self.data[start + n - 1] != 0:
            raise ValueError(f'{self.what}: a string of length {n} is invalid: expected a '
                             'NUL-terminated string')
        return bytes(self.data[start:start + n - 1]).decode(errors='replace')

    def doubles(self, count: int | None = None) -> tuple[float, ...]:
        n = self.u32() if count is None else count
        if n == 0:
            return ()
        return struct.unpack_from(f'<{n}d', self.data, self._take(8 * n, 8))

    def skip_doubles(self, n: int) -> None:
        self._take(8 * n, 8)

    def end(self) -> None:
        if len(self.data) - self.pos > TAIL_SLACK:
            raise ValueError(f'{self.what} of {len(self.data)} bytes is too long: the layout '
                             f'ends at {self.pos}')


def _write_header(w: _Writer, frame_id: str) -> int:
    """The Header at the start of the payload; returns the stamp's offset."""
    stamp_at = w.align(4)
    w.buf += _STAMP.pack(0, 0)
    w.string(frame_id)
    return stamp_at


def _put_stamp(buf: bytearray, offset: int, stamp_ns: int) -> None:
    _STAMP.pack_into(buf, offset, *divmod(stamp_ns, 1_000_000_000))


def _match(template: bytes, stamp_at: int, values_at: int, values: struct.Struct, data,
           other_at: int | None = None, other: struct.Struct | None = None):
    """The fast path of a decoder: (stamp ns, values) when ``data`` has ``template``'s bytes
    everywhere but the stamp and the value fields (so the same strings, counts and zero
    padding), else None."""
    n = len(template)
    if not n <= len(data) <= n + TAIL_SLACK or bytes(data[:stamp_at]) != template[:stamp_at]:
        return None
    fields = [(stamp_at, _STAMP.size), (values_at, values.size)]
    if other is not None:
        fields.append((other_at, other.size))
    at = stamp_at
    for start, size in sorted(fields):
        if bytes(data[at:start]) != template[at:start]:
            return None
        at = start + size
    if bytes(data[at:n]) != template[at:n]:
        return None
    sec, nanosec = _STAMP.unpack_from(data, stamp_at)
    return sec * 1_000_000_000 + nanosec, values.unpack_from(data, values_at)


class JointStateEncoder:
    """JointState bytes for fixed names and numbers of values: the layout is built once and
    each message only writes its stamp and values. ``field`` is which of position, velocity
    and effort carries the ``count`` values (the others are empty)."""

    def __init__(self, names: Sequence[str], field: str, count: int, frame_id: str = ''):
        if field not in ('position', 'velocity', 'effort'):
            raise ValueError(f'field={field!r} is invalid: expected position, velocity or effort')
        w = _Writer()
        self._stamp_at = _write_header(w, frame_id)
        w.u32(len(names))
        for name in names:
            w.string(name)
        for which in ('position', 'velocity', 'effort'):
            n = count if which == field else 0
            w.u32(n)
            start = w.doubles([0.0] * n)
            if which == field:
                self._values_at = start
        self._template = bytes(w.buf)
        self.padding = frozenset(w.padding)
        self._values = struct.Struct(f'<{count}d')
        self.count = count

    def encode(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        if len(values) != self.count:
            raise ValueError(f'{len(values)} values are invalid: expected {self.count}')
        buf = bytearray(self._template)
        _put_stamp(buf, self._stamp_at, stamp_ns)
        self._values.pack_into(buf, self._values_at, *values)
        return bytes(buf)

    def match(self, data) -> tuple[int, tuple] | None:
        """(stamp ns, values) of bytes in exactly this encoder's layout (what it wrote, or any
        writer that zeroes its padding), else None: then decode_joint_state reads them."""
        return _match(self._template, self._stamp_at, self._values_at, self._values, data)


def decode_joint_state(data, what: str = 'JointState'):
    """(stamp ns, frame_id, names, position, velocity, effort) of JointState bytes."""
    r = _Reader(data, what)
    stamp = r.stamp_ns()
    frame_id = r.string()
    names = [r.string() for _ in range(r.u32())]
    position, velocity, effort = r.doubles(), r.doubles(), r.doubles()
    r.end()
    return stamp, frame_id, names, position, velocity, effort


class OdometryEncoder:
    """Odometry bytes for fixed frames: pose (position, orientation xyzw) and twist (linear,
    angular); the covariances are zero (unknown)."""

    def __init__(self, frame_id: str = 'world', child_frame_id: str = 'base_link'):
        self.frames = (frame_id, child_frame_id)
        w = _Writer()
        self._stamp_at = _write_header(w, frame_id)
        w.string(child_frame_id)
        self._pose_at = w.doubles([0.0] * 7)
        w.doubles([0.0] * 36)
        self._twist_at = w.doubles([0.0] * 6)
        w.doubles([0.0] * 36)
        self._template = bytes(w.buf)
        self.padding = frozenset(w.padding)

    def match(self, data) -> tuple[int, tuple, tuple] | None:
        """(stamp ns, pose, twist) of bytes in exactly this encoder's layout (zero
        covariances), else None: then decode_odometry reads them."""
        hit = _match(self._template, self._stamp_at, self._pose_at, _POSE_TWIST, data,
                     self._twist_at, _VECTORS)
        if hit is None:
            return None
        return hit[0], hit[1], _VECTORS.unpack_from(data, self._twist_at)

    def encode(self, stamp_ns: int, pose: Sequence[float], twist: Sequence[float]) -> bytes:
        """``pose``: x, y, z, qx, qy, qz, qw; ``twist``: vx, vy, vz, wx, wy, wz."""
        buf = bytearray(self._template)
        _put_stamp(buf, self._stamp_at, stamp_ns)
        _POSE_TWIST.pack_into(buf, self._pose_at, *pose)
        _VECTORS.pack_into(buf, self._twist_at, *twist)
        return bytes(buf)


def decode_odometry(data, what: str = 'odom'):
    """(stamp ns, frame_id, child_frame_id, pose (7), twist (6)) of Odometry bytes; the
    covariances are skipped."""
    r = _Reader(data, what)
    stamp = r.stamp_ns()
    frame_id = r.string()
    child = r.string()
    pose = r.doubles(7)
    r.skip_doubles(36)
    twist = r.doubles(6)
    r.skip_doubles(36)
    r.end()
    return stamp, frame_id, child, pose, twist


def header_frame_id(data, what: str = 'message') -> str:
    """The header.frame_id of a stamped message's bytes (the Header comes first)."""
    r = _Reader(data, what)
    r.stamp_ns()
    return r.string()


def decode_wrench(data, what: str = 'wrench'):
    """(stamp ns, force (3), torque (3)) of WrenchStamped bytes."""
    r = _Reader(data, what)
    stamp = r.stamp_ns()
    r.string()
    force, torque = r.doubles(3), r.doubles(3)
    r.end()
    return stamp, force, torque


# sensor_msgs/MultiDOFJointState: after the header and joint_names, three sequences of
# fixed-size elements, all doubles: transforms (translation xyz, rotation xyzw), twist
# (linear, angular), wrench (force, torque).
MULTI_DOF_FIELDS = (('transforms', 7), ('twist', 6), ('wrench', 6))


class MultiDofEncoder:
    """MultiDOFJointState bytes for fixed joint names and frame: ``fields`` names which of
    transforms, twist and wrench carry one element per joint (the others are empty); each
    message writes only its stamp and those arrays."""

    def __init__(self, names: Sequence[str], frame_id: str, fields: Sequence[str]):
        known = [name for name, _ in MULTI_DOF_FIELDS]
        if not set(fields) <= set(known):
            raise ValueError(f'fields={list(fields)} are invalid: expected some of {known}')
        w = _Writer()
        self._stamp_at = _write_header(w, frame_id)
        w.u32(len(names))
        for name in names:
            w.string(name)
        self.names, self.count = tuple(names), len(names)
        self._at: dict[str, tuple[int, int]] = {}
        for name, size in MULTI_DOF_FIELDS:
            n = self.count if name in fields else 0
            w.u32(n)
            self._at[name] = (w.doubles([0.0] * (n * size)), n * size)
        self._template = bytes(w.buf)
        self.padding = frozenset(w.padding)

    def match(self, data) -> tuple[int, dict] | None:
        """(stamp ns, {field: (n joints, element size) array}) of bytes in exactly this
        encoder's layout (the same names, frame and fields), else None: then
        decode_multi_dof reads them."""
        n = len(self._template)
        if not n <= len(data) <= n + TAIL_SLACK:
            return None
        fields = sorted([(self._stamp_at, _STAMP.size)] + [v for v in self._at.values() if v[1]])
        at = 0
        view = memoryview(data)
        for start, size in fields:
            size = size if start == self._stamp_at else 8 * size
            if view[at:start] != self._template[at:start]:
                return None
            at = start + size
        if view[at:n] != self._template[at:n]:
            return None
        sec, nanosec = _STAMP.unpack_from(data, self._stamp_at)
        sizes = dict(MULTI_DOF_FIELDS)
        return sec * 1_000_000_000 + nanosec, {
            name: (np.frombuffer(data, '<f8', count, start).reshape(-1, sizes[name])
                   if count else np.empty((0, sizes[name])))
            for name, (start, count) in self._at.items()}

    def encode(self, stamp_ns: int, **arrays) -> bytes:
        """``arrays``: for each field of the encoder, an (n joints, element size) array."""
        buf = bytearray(self._template)
        _put_stamp(buf, self._stamp_at, stamp_ns)
        for name, values in arrays.items():
            start, n = self._at[name]
            data = np.ascontiguousarray(values, dtype='<f8').tobytes()
            if len(data) != 8 * n:
                raise ValueError(f'{name} of {len(data) // 8} doubles is invalid: expected {n}')
            buf[start:start + 8 * n] = data
        return bytes(buf)


def multi_dof_names(data, what: str = 'MultiDOFJointState') -> tuple[list[str], int]:
    """(joint names, the offset just after them) of MultiDOFJointState bytes: the bytes from
    the frame id (offset 12) to that offset are the same for every message of one layout."""
    r = _Reader(data, what)
    r.stamp_ns()
    r.string()
    names = [r.string() for _ in range(r.u32())]
    return names, r.pos


def decode_multi_dof(data, what: str = 'MultiDOFJointState'):
    """(stamp ns, frame_id, joint names, {field: (n, element size) float64 array}) of
    MultiDOFJointState bytes; every non-empty field must have one element per joint."""
    r = _Reader(data, what)
    stamp = r.stamp_ns()
    frame_id = r.string()
    names = [r.string() for _ in range(r.u32())]
    arrays = {}
    for name, size in MULTI_DOF_FIELDS:
        n = r.u32()
        if n not in (0, len(names)):
            raise ValueError(f'{what}: {n} {name} for {len(names)} joints are invalid: expected '
                             f'none or {len(names)}')
        arrays[name] = (np.frombuffer(r.data, '<f8', n * size, r._take(8 * n * size, 8))
                        .reshape(n, size) if n else np.empty((0, size)))
    r.end()
    return stamp, frame_id, names, arrays
