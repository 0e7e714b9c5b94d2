"""Serialized (CDR) forms of the servo-rate messages, for publishing bytes.

A node publishing at 1 kHz spends more time building rclpy message objects
(one Python object per sub-message, a property setter per field) and
converting them to C than computing what they carry.  Most of each of these
messages never changes between cycles (joint names, frame_id, layout): a
writer lays the message out once and, per cycle, writes only the stamp and
the numbers into a copy of that template.  ``Publisher.publish(bytes)``
sends the result as it is; subscribers receive the ordinary message type.

Encoding: the ROS 2 default, plain CDR (XCDR1), little-endian — a 4-byte
encapsulation header ``00 01 00 00``, then the fields in declaration order,
each primitive aligned to its size (float64 to 8) counted from the end of
the header, strings as uint32 length (with the NUL) + bytes + NUL, sequences
as uint32 count + elements.  Padding is written as zeros.  The layouts are
those of common_interfaces (Jazzy): test/ros/test_cdr.py checks every writer
against rclpy's own deserializer.

Reading: :class:`LayoutReader` parses a message laid out exactly as a
writer lays it out (the servo-rate messages between our own nodes) by its
offsets — a comparison of the fixed bytes and one ``frombuffer`` per array —
and answers None for anything else (another layout, padding or encapsulation
written differently by another serializer, a non-finite number); the caller
then takes the general path (rclpy's deserializer and the validating
conversion), so every refusal keeps its reason.

Pure Python (struct, numpy): no rclpy import.  Arrays are checked for their
length only; validating values is the caller's job, as for
:mod:`hexapod_control.conversions`' building functions.
"""
from __future__ import annotations

import math
import struct
from typing import Sequence

import numpy as np

__all__ = ['JointStateWriter', 'TrajectoryWriter', 'PoseStampedWriter', 'TwistStampedWriter',
           'Float64ArrayWriter', 'LayoutReader', 'ENCAPSULATION', 'header_stamp_ns']

ENCAPSULATION = b'\x00\x01\x00\x00'          # CDR, little-endian, no options
_STAMP = struct.Struct('<iI')
_NS = 1_000_000_000


def header_stamp_ns(raw) -> int:
    """Stamp [ns] of a serialized message that starts with a std_msgs/Header
    (or a rosgraph_msgs/Clock): int32 sec, uint32 nanosec right after the
    4-byte encapsulation header (byte 1 = 1: little-endian).  For raw
    subscriptions that need only the stamp of a servo-rate message.
    """
    sec, nsec = _STAMP.unpack_from(raw, 4) if raw[1] == 1 else struct.unpack_from('>iI', raw, 4)
    return sec * _NS + nsec


class _Layout:
    """A message under construction: bytes with CDR alignment and the offsets
    of its variable parts (name -> (offset, count of float64)).
    """

    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)
        self.slots: dict[str, tuple[int, int]] = {}

    def _align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        self.buf += b'\x00' * pad

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack('<I', v)

    def string(self, s: str) -> None:
        b = s.encode('utf-8')
        self.u32(len(b) + 1)
        self.buf += b + b'\x00'

    def strings(self, ss: Sequence[str]) -> None:
        self.u32(len(ss))
        for s in ss:
            self.string(s)

    def stamp(self) -> None:
        self._align(4)
        self.slots['stamp'] = (len(self.buf), 0)
        self.buf += b'\x00' * 8

    def header(self, frame_id: str) -> None:
        self.stamp()
        self.string(frame_id)

    def doubles(self, name: str, n: int) -> None:
        """Reserve n float64 in place (a fixed array or the body of a sequence)."""
        if n:
            self._align(8)
        self.slots[name] = (len(self.buf), n)
        self.buf += b'\x00' * (8 * n)

    def sequence(self, name: str | None, n: int) -> None:
        """sequence<float64> of n elements (an empty one when name is None)."""
        self.u32(n)
        if name is not None:
            self.doubles(name, n)

    def done(self) -> '_Template':
        return _Template(bytes(self.buf), self.slots)


class _Template:
    __slots__ = ('data', 'stamp', 'slots')

    def __init__(self, data: bytes, slots: dict):
        self.data = data
        self.stamp = slots.get('stamp', (None, 0))[0]
        self.slots = {k: v for k, v in slots.items() if k != 'stamp'}

    def fill(self, stamp_ns: int | None, **values) -> bytes:
        buf = bytearray(self.data)
        if self.stamp is not None:
            sec, nsec = divmod(int(stamp_ns), _NS)
            _STAMP.pack_into(buf, self.stamp, sec, nsec)
        for name, v in values.items():
            off, n = self.slots[name]
            a = np.asarray(v, dtype='<f8')
            if a.shape != (n,):
                raise ValueError(f'{name}: expected {n} values, got shape {a.shape}')
            buf[off:off + 8 * n] = a.tobytes()
        return bytes(buf)


class JointStateWriter:
    """sensor_msgs/JointState with fixed ``names`` (and ``frame_id``);
    ``encode(stamp_ns, position, velocity, effort)``, a None field empty.
    """

    def __init__(self, names: Sequence[str], frame_id: str = ''):
        self.names = tuple(names)
        self.frame_id = frame_id
        self._templates: dict = {}

    def _template(self, present: tuple) -> _Template:
        t = self._templates.get(present)
        if t is None:
            lay = _Layout()
            lay.header(self.frame_id)
            lay.strings(self.names)
            for field, on in zip(('position', 'velocity', 'effort'), present):
                lay.sequence(field if on else None, len(self.names) if on else 0)
            t = self._templates[present] = lay.done()
        return t

    def reader(self, position: bool = True, velocity: bool = True, effort: bool = True):
        """:class:`LayoutReader` of this writer's messages with those fields present."""
        return LayoutReader(self._template((position, velocity, effort)))

    def encode(self, stamp_ns: int, position=None, velocity=None, effort=None) -> bytes:
        fields = {k: v for k, v in (('position', position), ('velocity', velocity),
                                    ('effort', effort)) if v is not None}
        present = (position is not None, velocity is not None, effort is not None)
        return self._template(present).fill(stamp_ns, **fields)


class TrajectoryWriter:
    """trajectory_msgs/JointTrajectory with one point (positions, velocities,
    accelerations; effort empty; time_from_start 0) and fixed ``names``.
    """

    def __init__(self, names: Sequence[str], frame_id: str = ''):
        n = len(names)
        lay = _Layout()
        lay.header(frame_id)
        lay.strings(tuple(names))
        lay.u32(1)                                   # points: one JointTrajectoryPoint
        lay.sequence('positions', n)
        lay.sequence('velocities', n)
        lay.sequence('accelerations', n)
        lay.sequence(None, 0)                        # effort
        lay.u32(0)                                   # time_from_start: Duration sec (int32) 0
        lay.u32(0)                                   # and nanosec 0
        self._t = lay.done()

    def reader(self):
        """:class:`LayoutReader` of this writer's messages."""
        return LayoutReader(self._t)

    def encode(self, stamp_ns: int, positions, velocities, accelerations) -> bytes:
        return self._t.fill(stamp_ns, positions=positions, velocities=velocities,
                            accelerations=accelerations)


class PoseStampedWriter:
    """geometry_msgs/PoseStamped in ``frame_id``: ``encode(stamp_ns, xyz, xyzw)``
    (position [m], unit quaternion (x, y, z, w)).
    """

    def __init__(self, frame_id: str):
        lay = _Layout()
        lay.header(frame_id)
        lay.doubles('pose', 7)                       # Point x y z, Quaternion x y z w
        self._t = lay.done()

    def encode(self, stamp_ns: int, xyz, xyzw) -> bytes:
        return self._t.fill(stamp_ns, pose=np.concatenate((np.asarray(xyz, dtype=float),
                                                           np.asarray(xyzw, dtype=float))))


class TwistStampedWriter:
    """geometry_msgs/TwistStamped in ``frame_id``: ``encode(stamp_ns, twist)``,
    twist (6,) = [linear x y z; angular x y z].
    """

    def __init__(self, frame_id: str):
        lay = _Layout()
        lay.header(frame_id)
        lay.doubles('twist', 6)
        self._t = lay.done()

    def encode(self, stamp_ns: int, twist) -> bytes:
        return self._t.fill(stamp_ns, twist=twist)


class Float64ArrayWriter:
    """std_msgs/Float64MultiArray: one dimension ``label`` of size n (stride n,
    data_offset 0), ``encode(values)``.
    """

    def __init__(self, n: int, label: str = 'strut'):
        lay = _Layout()
        lay.u32(1)                                   # layout.dim: one MultiArrayDimension
        lay.string(label)
        lay.u32(n)                                   # size
        lay.u32(n)                                   # stride
        lay.u32(0)                                   # data_offset
        lay.sequence('data', n)
        self._t = lay.done()

    def reader(self):
        """:class:`LayoutReader` of this writer's messages."""
        return LayoutReader(self._t)

    def encode(self, values) -> bytes:
        return self._t.fill(None, data=values)


class LayoutReader:
    """Reads the messages of one writer's layout (``writer.reader()``):
    ``read(raw) -> (stamp_ns, {name: (n,) float64 array})`` when ``raw`` has
    exactly that layout (same length; every byte outside the stamp and the
    arrays equal: encapsulation, frame_id, names, counts, padding) and every
    value is finite; else None (the caller parses it the general way).

    ``hits`` / ``misses`` count the two outcomes.
    """

    __slots__ = ('size', 'fixed', 'stamp', 'arrays', 'hits', 'misses')

    def __init__(self, template: '_Template'):
        data = template.data
        self.size = len(data)
        self.stamp = template.stamp
        self.arrays = tuple(sorted(((name, off, n) for name, (off, n) in template.slots.items()),
                                   key=lambda x: x[1]))
        spans = sorted(([(template.stamp, 8)] if template.stamp is not None else [])
                       + [(off, 8 * n) for _, off, n in self.arrays])
        fixed, pos = [], 0
        for off, size in spans:
            if off > pos:
                fixed.append((pos, off, data[pos:off]))
            pos = off + size
        if pos < len(data):
            fixed.append((pos, len(data), data[pos:]))
        self.fixed = tuple(fixed)
        self.hits = 0
        self.misses = 0

    def read(self, raw):
        if len(raw) != self.size:
            self.misses += 1
            return None
        for a, b, seg in self.fixed:
            if raw[a:b] != seg:
                self.misses += 1
                return None
        out = {}
        total = 0.0
        for name, off, n in self.arrays:
            v = np.frombuffer(raw, '<f8', n, off)
            total += float(v.sum())          # nan/inf anywhere makes the sum non-finite
            out[name] = v
        if not math.isfinite(total):
            self.misses += 1                 # (a finite sum overflowing: the general path decides)
            return None
        self.hits += 1
        if self.stamp is None:
            return None, out
        sec, nsec = _STAMP.unpack_from(raw, self.stamp)
        return sec * _NS + nsec, out
