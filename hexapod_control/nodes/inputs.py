"""Input parsing shared by the nodes: raw servo-rate messages
(:class:`RawInput`) and /clock messages that are not a time
(:func:`clock_refusal`).
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

from .. import conversions as cv

__all__ = ['RawInput', 'clock_refusal', 'BAD_CLOCK', 'CLOCK_MAX_STEP']

BAD_CLOCK = 'BAD_CLOCK'         # a /clock message that is not a time (negative, nanosec >= 1e9)
CLOCK_MAX_STEP = 1.0            # s: a /clock further ahead of the node clock is refused


class RawInput:
    """Parser of a raw subscription's message (serialized bytes) into
    ``(stamp_ns, values)``.

    The servo-rate streams between the nodes carry the canonical layout of
    :mod:`hexapod_control.cdr`'s writers: ``reader`` (a cdr.LayoutReader)
    parses those by their offsets, without building rclpy's message objects
    and converting them.  Anything else — another publisher's
    serializer, a wrong name, length, frame or a non-finite value — goes the
    general way: rclpy's deserializer and ``convert(msg) -> values``, the
    validating conversion, so every refusal keeps its code and reason.
    ``fields``: the reader's arrays, in the order ``convert`` returns them.
    ``bounds``: field name -> plausibility Box, checked on the offset path
    for every array of the layout (also one not returned, such as an effort
    nobody reads); ``convert`` must check the same boxes (the constructors
    :meth:`joint_state`, :meth:`trajectory`, :meth:`float_array` pass one
    mapping to both).  A message too short to hold a header, or one rclpy
    cannot deserialize, is refused as ``BAD_MESSAGE`` naming the expected
    type."""

    __slots__ = ('reader', 'msg_type', 'convert', 'fields', 'stamped', 'checks')

    def __init__(self, reader, msg_type, convert: Callable, fields: Sequence[str],
                 stamped: bool = True, bounds: Mapping | None = None):
        self.reader = reader
        self.msg_type = msg_type
        self.convert = convert
        self.fields = tuple(fields)
        self.stamped = stamped
        self.checks = tuple((name, box) for name, box in (bounds or {}).items()
                            if box is not None and name in {a[0] for a in reader.arrays})

    @classmethod
    def joint_state(cls, names: Sequence[str], msg_type, bounds: Mapping | None = None):
        """strut_feedback: (stamp, (position, velocity)); effort checked when present."""
        from .. import cdr
        return cls(cdr.JointStateWriter(names).reader(), msg_type,
                   lambda m: cv.joint_state_from_msg(m, names, velocity=True, bounds=bounds)[:2],
                   ('position', 'velocity'), bounds=bounds)

    @classmethod
    def trajectory(cls, names: Sequence[str], frame_id: str, msg_type, bounds: Mapping | None = None):
        """A one-point JointTrajectory: (stamp, (positions, velocities, accelerations))."""
        from .. import cdr
        return cls(cdr.TrajectoryWriter(names, frame_id).reader(), msg_type,
                   lambda m: cv.trajectory_from_msg(m, names, frame_id, bounds=bounds),
                   ('positions', 'velocities', 'accelerations'), bounds=bounds)

    @classmethod
    def float_array(cls, n: int, msg_type, bounds: Mapping | None = None):
        """motor_voltages: (None, (data,))."""
        from .. import cdr
        return cls(cdr.Float64ArrayWriter(n).reader(), msg_type,
                   lambda m: (cv.float_array_from_msg(m, n, bounds=bounds),), ('data',),
                   stamped=False, bounds=bounds)

    def __call__(self, raw):
        r = self.reader.read(raw)
        if r is not None:
            stamp, arrays = r
            for name, box in self.checks:
                cv.check_box(arrays[name], box, name)
            return stamp, tuple(arrays[f] for f in self.fields)
        from rclpy.serialization import deserialize_message
        what = f'{len(raw)} bytes as {self.msg_type.__name__}'
        if self.stamped and len(raw) < 12:
            # encapsulation + the header stamp: rclpy would take a few bytes for a message
            raise cv.InputError(cv.BAD_MESSAGE, f'cannot deserialize {what}: too short for a header')
        try:
            msg = deserialize_message(raw, self.msg_type)
        except Exception as e:  # noqa: BLE001 - bytes from the wire
            # (rmw's own text can be a stale error of another type: ours names this one)
            raise cv.InputError(cv.BAD_MESSAGE, f'cannot deserialize {what} '
                                                f'({type(e).__name__})') from None
        return (cv.header_stamp_ns(msg) if self.stamped else None), self.convert(msg)


def clock_refusal(msg) -> str | None:
    """None if the rosgraph_msgs/Clock ``msg`` is a time (sec >= 0, 0 <= nanosec
    < 1e9), else the reason it is not."""
    t = msg.clock
    if t.sec < 0 or t.nanosec >= 1_000_000_000:
        return f'/clock sec {t.sec}, nanosec {t.nanosec} is not a time (sec >= 0, nanosec < 1e9)'
    return None


