"""The control loop's messages as CDR bytes, written and read without rclpy message objects.

Each lockstep sample the loop sends six messages and reads four. Building one as an rclpy
message object (its constructor imports and type-checks every field), converting it to C and
serializing it costs about 10 us, and so does reading one back: a tenth of what the nodes
spend per sample beside their traffic (docs/benchmarks.md). The messages the loop sends have
fixed shapes (one joint, known names), so a :class:`JointStateCdr` keeps each shape's bytes as
a template and writes only the stamp and the numbers into it; ``Publisher.publish`` takes the
bytes as they are. :func:`read_joint_state` and :func:`read_joint_trajectory` read any
message of those types into light views with the fields of the rclpy messages that the
parsers of :mod:`friction_control.nodes.messages` use.

The format is the one rmw_fastrtps writes: XCDR1 (plain CDR), little-endian, behind the
4-byte encapsulation header ``00 01 00 00``; each primitive aligned to its size from the end
of that header; strings as a uint32 length counting the closing NUL. Padding is written as
zeros (rmw leaves it unset). Big-endian data (another DDS implementation may send it) is not
read here: the readers return None and the caller falls back to rclpy's deserializer. Any
other malformed data raises ValueError. ``test/test_wire.py`` holds both directions against
rclpy's own serializer.
"""
from __future__ import annotations

import struct
from typing import NamedTuple, Sequence

ENCAPSULATION = b'\x00\x01\x00\x00'
"""CDR_LE: plain CDR, little-endian (the first byte pair), no options."""
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_F64 = struct.Struct('<d')
_CLOCK = struct.Struct('<4siI')
_INT32_MAX = 2 ** 31 - 1


class Stamp(NamedTuple):
    """``builtin_interfaces/Time`` (and ``Duration``): what ``stamp_to_ns`` reads."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateView(NamedTuple):
    """A ``sensor_msgs/JointState`` read from CDR; arrays as tuples."""

    header: Header
    name: list[str]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class TrajectoryPointView(NamedTuple):
    """A ``trajectory_msgs/JointTrajectoryPoint`` read from CDR."""

    positions: tuple[float, ...]
    velocities: tuple[float, ...]
    accelerations: tuple[float, ...]
    effort: tuple[float, ...]
    time_from_start: Stamp


class JointTrajectoryView(NamedTuple):
    """A ``trajectory_msgs/JointTrajectory`` read from CDR."""

    header: Header
    joint_names: list[str]
    points: list[TrajectoryPointView]


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a stamp in integer nanoseconds; ValueError outside what
    ``builtin_interfaces/Time`` holds (0 to 2^31 - 1 s here: the loop's stamps are >= 0)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if not 0 <= sec <= _INT32_MAX:
        raise ValueError(f'stamp {stamp_ns} ns does not fit a builtin_interfaces/Time')
    return sec, nanosec


# -- writing -----------------------------------------------------------------------------------
class _Template:
    """Builds one message shape's bytes: constants written, numbers left as zeroed slots."""

    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        self.data += bytes(-(len(self.data) - len(ENCAPSULATION)) % size)

    def u32(self, value: int) -> None:
        self.align(4)
        self.data += _U32.pack(value)

    def string(self, text: str) -> None:
        raw = text.encode('utf-8')
        self.u32(len(raw) + 1)
        self.data += raw + b'\x00'

    def strings(self, texts: Sequence[str]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def doubles(self, count: int) -> int | None:
        """A sequence of ``count`` doubles; the offset of its first (None when empty)."""
        self.u32(count)
        if not count:
            return None
        self.align(8)
        offset = len(self.data)
        self.data += bytes(8 * count)
        return offset


class JointStateCdr:
    """``sensor_msgs/JointState`` of fixed ``names`` (and ``frame_id``) as CDR bytes.

    One template per combination of array lengths, made on first use: the encoder's velocity
    is empty without a velocity sensor, its effort empty on the first sample.
    """

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        self.names = tuple(names)
        self.frame_id = frame_id
        self._shapes: dict[tuple[int, int, int], tuple[bytes, tuple[int | None, ...],
                                                       tuple[struct.Struct, ...]]] = {}

    def _shape(self, lengths: tuple[int, int, int]
               ) -> tuple[bytes, tuple[int | None, ...], tuple[struct.Struct, ...]]:
        shape = self._shapes.get(lengths)
        if shape is None:
            out = _Template()
            out.data += bytes(_STAMP.size)
            out.string(self.frame_id)
            out.strings(self.names)
            offsets = tuple(out.doubles(n) for n in lengths)
            shape = (bytes(out.data), offsets,
                     tuple(struct.Struct(f'<{n}d') for n in lengths))
            self._shapes[lengths] = shape
        return shape

    def encode(self, stamp_ns: int, position: Sequence[float], velocity: Sequence[float] = (),
               effort: Sequence[float] = ()) -> bytes:
        """The message stamped ``stamp_ns`` with these arrays (each empty, or one value per
        name as ``JointState`` requires of a well-formed message; not checked here)."""
        template, offsets, packers = self._shape((len(position), len(velocity), len(effort)))
        data = bytearray(template)
        _STAMP.pack_into(data, 4, *split_stamp(stamp_ns))
        for offset, packer, values in zip(offsets, packers, (position, velocity, effort)):
            if offset is not None:
                packer.pack_into(data, offset, *values)
        return bytes(data)


class JointTrajectoryCdr:
    """``trajectory_msgs/JointTrajectory`` of fixed ``joint_names`` with one point (positions,
    velocities, accelerations of one value per joint, no effort, ``time_from_start`` 0)."""

    def __init__(self, joint_names: Sequence[str], frame_id: str = '') -> None:
        n = len(joint_names)
        out = _Template()
        out.data += bytes(_STAMP.size)
        out.string(frame_id)
        out.strings(joint_names)
        out.u32(1)  # one point
        self._offsets = (out.doubles(n), out.doubles(n), out.doubles(n))
        out.doubles(0)  # effort
        out.align(4)
        out.data += _STAMP.pack(0, 0)  # time_from_start
        self._template = bytes(out.data)
        self._packer = struct.Struct(f'<{n}d')
        self.joint_names = tuple(joint_names)

    def encode(self, stamp_ns: int, positions: Sequence[float], velocities: Sequence[float],
               accelerations: Sequence[float]) -> bytes:
        """The trajectory stamped ``stamp_ns``; ValueError unless each array has one value
        per joint."""
        n = len(self.joint_names)
        if not len(positions) == len(velocities) == len(accelerations) == n:
            raise ValueError(f'a point of {n} joints needs {n} positions, velocities and '
                             f'accelerations, got {len(positions)}, {len(velocities)} and '
                             f'{len(accelerations)}')
        data = bytearray(self._template)
        _STAMP.pack_into(data, 4, *split_stamp(stamp_ns))
        for offset, values in zip(self._offsets, (positions, velocities, accelerations)):
            if offset is not None:
                self._packer.pack_into(data, offset, *values)
        return bytes(data)


def clock_cdr(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` at ``stamp_ns``."""
    return _CLOCK.pack(ENCAPSULATION, *split_stamp(stamp_ns))


# -- reading -----------------------------------------------------------------------------------
class _Reader:
    """Reads plain little-endian CDR from ``data``; ValueError for anything out of bounds."""

    __slots__ = ('data', 'offset')

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.offset = 4

    def u32(self) -> int:
        self.offset += -self.offset & 3
        try:
            (value,) = _U32.unpack_from(self.data, self.offset)
        except struct.error:
            raise ValueError(f'CDR ends at byte {len(self.data)} inside a uint32') from None
        self.offset += 4
        return value

    def stamp(self) -> Stamp:
        self.offset += -self.offset & 3
        try:
            sec, nanosec = _STAMP.unpack_from(self.data, self.offset)
        except struct.error:
            raise ValueError(f'CDR ends at byte {len(self.data)} inside a time') from None
        self.offset += 8
        return Stamp(sec, nanosec)

    def string(self) -> str:
        size = self.u32()
        start, end = self.offset, self.offset + size
        if end > len(self.data):
            raise ValueError(f'CDR string of {size} bytes runs past the end')
        self.offset = end
        if not size:
            return ''  # some writers send an empty string without its NUL
        if self.data[end - 1] != 0:
            raise ValueError('CDR string without its closing NUL')
        # As rclpy reads it: the C string ends at its first NUL, bytes that are not UTF-8
        # become U+FFFD (a stranger's odd joint name must not cost the message).
        return self.data[start:self.data.find(0, start, end)].decode('utf-8', 'replace')

    def strings(self) -> list[str]:
        count = self.u32()
        if 4 * count > len(self.data) - self.offset:
            raise ValueError(f'CDR sequence of {count} strings runs past the end')
        return [self.string() for _ in range(count)]

    def doubles(self) -> tuple[float, ...]:
        count = self.u32()
        if not count:
            return ()
        self.offset += -(self.offset - 4) & 7
        end = self.offset + 8 * count
        if end > len(self.data):
            raise ValueError(f'CDR sequence of {count} doubles runs past the end')
        values = (_F64.unpack_from(self.data, self.offset) if count == 1
                  else struct.unpack_from(f'<{count}d', self.data, self.offset))
        self.offset = end
        return values

    def header(self) -> Header:
        return Header(self.stamp(), self.string())


def _little_endian(data: bytes) -> bool:
    if len(data) < 4 or data[0] != 0:
        raise ValueError('not CDR: no encapsulation header')
    return data[1] == 1


def read_joint_state(data: bytes) -> JointStateView | None:
    """The ``sensor_msgs/JointState`` in ``data``; None when it is big-endian CDR."""
    if not _little_endian(data):
        return None
    read = _Reader(data)
    return JointStateView(read.header(), read.strings(), read.doubles(), read.doubles(),
                          read.doubles())


def read_joint_trajectory(data: bytes) -> JointTrajectoryView | None:
    """The ``trajectory_msgs/JointTrajectory`` in ``data``; None when it is big-endian CDR."""
    if not _little_endian(data):
        return None
    read = _Reader(data)
    header, names = read.header(), read.strings()
    count = read.u32()
    if 20 * count > len(data) - read.offset:  # a point takes at least 4 counts and a time
        raise ValueError(f'CDR sequence of {count} trajectory points runs past the end')
    points = [TrajectoryPointView(read.doubles(), read.doubles(), read.doubles(),
                                  read.doubles(), read.stamp()) for _ in range(count)]
    return JointTrajectoryView(header, names, points)
