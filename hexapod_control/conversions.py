"""Messages <-> numpy arrays: the only module that knows message layouts.

Parsing functions validate at the boundary and raise :class:`InputError` (a
``ValueError``) carrying a stable ``code`` (``NON_FINITE``, ``BAD_LENGTH``,
``BAD_JOINT_NAMES``, ``BAD_QUATERNION``, ``BAD_FRAME``, ``BAD_LAYOUT``,
``IMPLAUSIBLE``, ...) so a node can count rejections per cause, report them
and keep running.  ``bounds``: the plausibility boxes of the fields
(:class:`hexapod_control.plausibility.InputBounds`' message views, field
name -> Box): a finite value outside its box is refused as ``IMPLAUSIBLE``
before anything is computed from it.  Building functions take arrays that
the caller has already checked.

Stamps: :class:`StampGuard` refuses a stamp before the last accepted one
(``STAMP_BACKWARDS``), more than ``lead`` ahead of the node's own clock
(``STAMP_AHEAD``) or more than ``age`` behind it (``STAMP_STALE``), and a
refused stamp leaves the guard as it was: one message stamped a year ahead
cannot make the genuine stream "backwards".

Conventions (REP 103 and the topic contract): poses q = [X, Y, Z, φ, θ, ψ]
with pₒ in W [m] and z-x-z Euler angles [rad], W_R_P = Rz(φ)Rx(θ)Rz(ψ);
ROS quaternions are (x, y, z, w) of W_R_P; twists are [linear; angular] in
W; stamps travel as integer nanoseconds.

``std_msgs/Float64MultiArray`` (motor voltages) has no header: its layout is
one dimension labelled ``strut`` of size 6 (stride 6, data_offset 0) and the
data are the six voltages [V] in strut order; nothing else is encoded in it.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from . import kinematics as kin
from .plausibility import InputError   # defined in the core: core rules refuse inputs too

__all__ = [
    'InputError', 'NON_FINITE', 'BAD_LENGTH', 'BAD_JOINT_NAMES', 'BAD_QUATERNION', 'BAD_FRAME',
    'BAD_LAYOUT', 'BAD_MESSAGE', 'IMPLAUSIBLE', 'STAMP_BACKWARDS', 'STAMP_AHEAD', 'STAMP_STALE',
    'QUATERNION_TOLERANCE', 'STAMP_LEAD', 'STAMP_AGE', 'check_box',
    'stamp_to_ns', 'ns_to_stamp', 'ns_to_sec', 'header_stamp_ns',
    'quaternion_from_rotation', 'quaternion_from_euler_zxz', 'rotation_from_quaternion',
    'pose_to_msg', 'pose_from_msg', 'pose_stamped_to_msg', 'pose_stamped_bytes',
    'trajectory_to_msg', 'trajectory_from_msg',
    'joint_state_to_msg', 'joint_state_from_msg',
    'twist_stamped_to_msg', 'twist_from_msg',
    'float_array_to_msg', 'float_array_from_msg',
    'clock_to_msg', 'clock_from_msg',
    'diagnostic_status', 'diagnostic_array', 'status_values', 'status_level',
    'strut_markers', 'StampGuard',
]

NON_FINITE = 'NON_FINITE'
BAD_LENGTH = 'BAD_LENGTH'
BAD_JOINT_NAMES = 'BAD_JOINT_NAMES'
BAD_QUATERNION = 'BAD_QUATERNION'
BAD_FRAME = 'BAD_FRAME'
BAD_LAYOUT = 'BAD_LAYOUT'
BAD_MESSAGE = 'BAD_MESSAGE'
IMPLAUSIBLE = 'IMPLAUSIBLE'
STAMP_BACKWARDS = 'STAMP_BACKWARDS'
STAMP_AHEAD = 'STAMP_AHEAD'
STAMP_STALE = 'STAMP_STALE'

# Stamp window (StampGuard defaults; the nodes' max_stamp_lead / max_stamp_age):
# a stamp more than STAMP_LEAD ahead of the node's clock cannot come from a
# publisher whose clock agrees with it (real time: the same host or NTP, ms;
# lockstep: a message may run one period ahead of the /clock that follows it);
# one more than STAMP_AGE behind is stale (a replayed recording, a clock of
# another epoch).
STAMP_LEAD = 1.0              # s
STAMP_AGE = 10.0              # s

# |‖q‖ − 1| above this is refused as "not a unit quaternion" (a float32
# round trip or a hand-typed 4-decimal quaternion stays well inside).
QUATERNION_TOLERANCE = 1e-3


# ---------------------------------------------------------------- time ----

def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> int nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def header_stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def ns_to_stamp(ns: int):
    """Nanoseconds (int >= 0) -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def ns_to_sec(ns: int) -> float:
    return ns * 1e-9


class StampGuard:
    """The stamps of one input: refuses a negative stamp (not a time), one
    before the last accepted one (equal stamps pass: a re-published
    message) and one outside the window
    of the node's clock ``now_ns``: more than ``lead`` [s] ahead
    (``STAMP_AHEAD``) or more than ``age`` [s] behind (``STAMP_STALE``).
    :meth:`check` never changes the guard; only :meth:`accept` does, so a
    refused stamp advances nothing.  ``allow_zero``: a zero stamp means
    "unstamped" (``ros2 topic pub`` default) and is not compared.
    """

    def __init__(self, allow_zero: bool = False, lead: float = STAMP_LEAD, age: float = STAMP_AGE):
        self.last = None
        self.allow_zero = allow_zero
        self.lead_ns = int(round(lead * 1e9))
        self.age_ns = int(round(age * 1e9))

    def check_window(self, ns: int, now_ns: int) -> None:
        """Refuse ``ns`` outside [now − age, now + lead] (raises InputError)."""
        if self.allow_zero and ns == 0:
            return
        if ns > now_ns + self.lead_ns:
            raise InputError(STAMP_AHEAD, f'stamp {ns * 1e-9:.9f} s is {(ns - now_ns) * 1e-9:.6g} s '
                                          f"ahead of this node's clock ({now_ns * 1e-9:.9f} s; "
                                          f'at most {self.lead_ns * 1e-9:g} s)')
        if ns < now_ns - self.age_ns:
            raise InputError(STAMP_STALE, f'stamp {ns * 1e-9:.9f} s is {(now_ns - ns) * 1e-9:.6g} s '
                                          f"behind this node's clock ({now_ns * 1e-9:.9f} s; "
                                          f'at most {self.age_ns * 1e-9:g} s)')

    def check(self, ns: int, now_ns: int | None = None) -> None:
        """Refuse ``ns`` before the last accepted stamp, then (with ``now_ns``)
        outside the window.
        """
        if self.allow_zero and ns == 0:
            return
        if ns < 0:
            raise InputError(STAMP_STALE, f'stamp {ns * 1e-9:.9f} s is before the epoch: not a time')
        if self.last is not None and ns < self.last:
            raise InputError(STAMP_BACKWARDS, f'stamp {ns * 1e-9:.9f} s is before the last '
                                              f'accepted {self.last * 1e-9:.9f} s')
        if now_ns is not None:
            self.check_window(ns, now_ns)

    def accept(self, ns: int) -> None:
        if self.allow_zero and ns == 0:
            return
        self.last = ns

    def take(self, ns: int, now_ns: int | None = None) -> None:
        """:meth:`check`, then :meth:`accept`."""
        self.check(ns, now_ns)
        self.accept(ns)

    def reset(self) -> None:
        self.last = None


# ------------------------------------------------------------ helpers ----

def check_box(a, box, what: str) -> None:
    """Refuse ``a`` (n,) outside ``box`` (a plausibility.Box, or None: no
    check) with ``IMPLAUSIBLE``, naming the element and the bound.
    """
    if box is None:
        return
    k = box.violation(a)
    if k is not None:
        raise InputError(IMPLAUSIBLE, f'{what}[{k}] = {float(a[k]):.6g} is outside the plausible '
                                      f'range [{box.lo[k]:.6g}, {box.hi[k]:.6g}] of this machine')


def _vector(values, n: int, what: str, box=None) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.shape != (n,):
        raise InputError(BAD_LENGTH, f'{what}: expected {n} values, got {a.size}')
    if not np.all(np.isfinite(a)):
        raise InputError(NON_FINITE, f'{what}: non-finite value in {a.tolist()}')
    check_box(a, box, what)
    return a


def _check_names(names, expected: Sequence[str], what: str) -> None:
    if list(names) != list(expected):
        raise InputError(BAD_JOINT_NAMES, f'{what}: joint names {list(names)} != {list(expected)}')


def _check_frame(msg, frame_id: str | None, what: str) -> None:
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise InputError(BAD_FRAME, f'{what}: frame_id {msg.header.frame_id!r} != {frame_id!r}')


# -------------------------------------------------------- orientation ----

def quaternion_from_rotation(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix R (3, 3)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:                                        # Shepperd: largest pivot first
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quaternion_from_euler_zxz(e) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of W_R_P = Rz(φ)Rx(θ)Rz(ψ),
    e = (φ, θ, ψ) [rad]: the product qz(φ) qx(θ) qz(ψ) in closed form (what
    :func:`quaternion_from_rotation` of ``kinematics.rotation_zxz(e)`` gives,
    without the matrix).
    """
    phi, theta, psi = (float(a) for a in e)
    c, s = math.cos(0.5 * theta), math.sin(0.5 * theta)
    p, m = 0.5 * (phi + psi), 0.5 * (phi - psi)
    q = np.array([s * math.cos(m), s * math.sin(m), c * math.sin(p), c * math.cos(p)])
    return -q if q[3] < 0 else q


def rotation_from_quaternion(xyzw) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# --------------------------------------------------------------- pose ----

def pose_to_msg(q, msg=None):
    """geometry_msgs/Pose of q (6,) [X, Y, Z, φ, θ, ψ] (filled into ``msg`` if given)."""
    from geometry_msgs.msg import Pose
    msg = Pose() if msg is None else msg
    q = np.asarray(q, dtype=float)
    x, y, z, w = quaternion_from_euler_zxz(q[3:]).tolist()
    p = msg.position
    p.x, p.y, p.z = float(q[0]), float(q[1]), float(q[2])
    o = msg.orientation
    o.x, o.y, o.z, o.w = x, y, z, w
    return msg


def pose_stamped_to_msg(q, stamp_ns: int, frame_id: str):
    """geometry_msgs/PoseStamped of q (6,) in ``frame_id`` stamped ``stamp_ns``."""
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    pose_to_msg(q, msg.pose)
    return msg


def pose_stamped_bytes(writer, q, stamp_ns: int) -> bytes:
    """Serialized PoseStamped of q (6,) [X, Y, Z, φ, θ, ψ] by a
    :class:`hexapod_control.cdr.PoseStampedWriter` (its frame).
    """
    return writer.encode(stamp_ns, q[:3], quaternion_from_euler_zxz(q[3:]))


def pose_from_msg(msg, frame_id: str | None = None, reference=None,
                  tolerance: float = QUATERNION_TOLERANCE, bounds=None) -> np.ndarray:
    """Pose q (6,) from a geometry_msgs/PoseStamped (or Pose when frame_id is None).

    The z-x-z angles are taken on the branch nearest ``reference`` (3,) (or
    a full pose (6,); default θ <= 0, see kinematics.euler_zxz_from_rotation).
    Refuses non-finite values, a zero or non-unit quaternion (| |q| − 1 | >
    ``tolerance``; within it the quaternion is normalised) and a frame_id
    other than ``frame_id``; with ``bounds`` (a Box over q, e.g.
    ``InputBounds.pose``) a position outside it (before anything is
    computed) or angles outside it (``IMPLAUSIBLE``).
    """
    pose = msg.pose if hasattr(msg, 'header') else msg
    if hasattr(msg, 'header'):
        _check_frame(msg, frame_id, 'pose')
    p, o = pose.position, pose.orientation
    x = np.array([p.x, p.y, p.z])
    quat = np.array([o.x, o.y, o.z, o.w])
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(quat))):
        raise InputError(NON_FINITE, f'pose: non-finite position {x.tolist()} or '
                                     f'orientation {quat.tolist()}')
    check_box(x, bounds, 'pose position')        # (the first three elements of the box)
    norm = float(np.linalg.norm(quat))
    if norm < 1e-9:
        raise InputError(BAD_QUATERNION, 'pose: zero quaternion')
    if abs(norm - 1.0) > tolerance:
        raise InputError(BAD_QUATERNION, f'pose: quaternion norm {norm:.6g} is not 1 '
                                         f'(tolerance {tolerance:g})')
    R = rotation_from_quaternion(quat / norm)
    ref = None
    if reference is not None:
        ref = np.asarray(reference, dtype=float)
        ref = ref[3:] if ref.shape == (6,) else ref
    e = kin.euler_zxz_from_rotation(R, reference=ref)
    q = np.concatenate((x, e))
    check_box(q, bounds, 'pose')
    return q


# --------------------------------------------------------- trajectory ----

def trajectory_to_msg(names: Sequence[str], positions, velocities, accelerations,
                      stamp_ns: int, frame_id: str = ''):
    """trajectory_msgs/JointTrajectory with one point (time_from_start 0)."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    pt = JointTrajectoryPoint()
    pt.positions = np.asarray(positions, dtype=float).tolist()
    pt.velocities = np.asarray(velocities, dtype=float).tolist()
    pt.accelerations = np.asarray(accelerations, dtype=float).tolist()
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(names)
    msg.points = [pt]
    return msg


def trajectory_from_msg(msg, names: Sequence[str], frame_id: str | None = None,
                        bounds: Mapping | None = None):
    """(positions, velocities, accelerations), each (n,), from a one-point
    JointTrajectory whose joint_names are ``names``; ``bounds``: field name
    -> Box (``InputBounds.cartesian`` or ``.struts``).
    """
    n = len(names)
    _check_frame(msg, frame_id, 'trajectory')
    _check_names(msg.joint_names, names, 'trajectory')
    if len(msg.points) != 1:
        raise InputError(BAD_LENGTH, f'trajectory: expected one point, got {len(msg.points)}')
    pt = msg.points[0]
    b = bounds or {}
    return tuple(_vector(getattr(pt, f), n, f, b.get(f))
                 for f in ('positions', 'velocities', 'accelerations'))


# -------------------------------------------------------- joint state ----

def joint_state_to_msg(names: Sequence[str], position=None, velocity=None, effort=None,
                       stamp_ns: int = 0):
    """sensor_msgs/JointState; None fields stay empty."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    if position is not None:
        msg.position = np.asarray(position, dtype=float).tolist()
    if velocity is not None:
        msg.velocity = np.asarray(velocity, dtype=float).tolist()
    if effort is not None:
        msg.effort = np.asarray(effort, dtype=float).tolist()
    return msg


def joint_state_from_msg(msg, names: Sequence[str], velocity: bool = True, effort: bool = False,
                         bounds: Mapping | None = None):
    """(position, velocity or None, effort or None), each (n,), from a JointState.

    The names must be exactly ``names`` (same order); position is required,
    velocity when ``velocity`` and effort when ``effort``; a field that is
    not required may be empty, else it is checked as a required one (a NaN
    effort nobody reads is still a broken message).  ``bounds``: field name
    -> Box (``InputBounds.joint_state``).
    """
    n = len(names)
    b = bounds or {}
    _check_names(msg.name, names, 'joint_state')
    pos = _vector(msg.position, n, 'position', b.get('position'))
    vel = eff = None
    if velocity or len(msg.velocity):
        vel = _vector(msg.velocity, n, 'velocity', b.get('velocity'))
    if effort or len(msg.effort):
        eff = _vector(msg.effort, n, 'effort', b.get('effort'))
    return pos, (vel if velocity else None), (eff if effort else None)


# -------------------------------------------------------------- twist ----

def twist_stamped_to_msg(twist, stamp_ns: int, frame_id: str):
    """geometry_msgs/TwistStamped of twist (6,) = [ẋ; ω] in ``frame_id``."""
    from geometry_msgs.msg import TwistStamped
    t = np.asarray(twist, dtype=float).tolist()
    msg = TwistStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    lin, ang = msg.twist.linear, msg.twist.angular
    lin.x, lin.y, lin.z = t[0], t[1], t[2]
    ang.x, ang.y, ang.z = t[3], t[4], t[5]
    return msg


def twist_from_msg(msg) -> np.ndarray:
    """[ẋ; ω] (6,) from a TwistStamped."""
    lin, ang = msg.twist.linear, msg.twist.angular
    return _vector([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], 6, 'twist')


# -------------------------------------------------------- float array ----

def float_array_to_msg(values, label: str = 'strut'):
    """std_msgs/Float64MultiArray: one dimension ``label`` of size n."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    data = np.asarray(values, dtype=float).tolist()
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    msg.layout.data_offset = 0
    msg.data = data
    return msg


def float_array_from_msg(msg, n: int = 6, label: str = 'strut',
                         bounds: Mapping | None = None) -> np.ndarray:
    """(n,) from a Float64MultiArray; an empty layout (``ros2 topic pub``) is
    accepted, otherwise it must be one dimension ``label`` of size n.
    ``bounds``: {'data': Box} (``InputBounds.voltages``).
    """
    v = _vector(msg.data, n, 'data', (bounds or {}).get('data'))
    dims = msg.layout.dim
    if dims and (len(dims) != 1 or dims[0].size != n or dims[0].label not in (label, '')
                 or msg.layout.data_offset != 0):
        raise InputError(BAD_LAYOUT, f'array layout {[(d.label, d.size) for d in dims]} '
                                     f'offset {msg.layout.data_offset}: expected [({label!r}, {n})]')
    return v


# -------------------------------------------------------------- clock ----

def clock_to_msg(ns: int):
    from rosgraph_msgs.msg import Clock
    return Clock(clock=ns_to_stamp(ns))


def clock_from_msg(msg) -> int:
    return stamp_to_ns(msg.clock)


# -------------------------------------------------------- diagnostics ----

def _fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return 'true' if v else 'false'
    if isinstance(v, (float, np.floating)):
        return f'{float(v):.9g}'
    if isinstance(v, (list, tuple, np.ndarray)):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return str(v)


def diagnostic_status(name: str, level: int, message: str, hardware_id: str = '',
                      values: Mapping[str, Any] | None = None):
    """diagnostic_msgs/DiagnosticStatus; ``values`` become KeyValue strings
    (floats with 9 significant digits, bools as true/false).
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    st = DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in (values or {}).items()]
    return st


def diagnostic_array(stamp_ns: int, statuses: Iterable):
    from diagnostic_msgs.msg import DiagnosticArray
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.status = list(statuses)
    return msg


def status_values(status) -> dict:
    """{key: value} strings of a DiagnosticStatus."""
    return {kv.key: kv.value for kv in status.values}


def status_level(status) -> int:
    lv = status.level
    return lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)


# ------------------------------------------------------------ markers ----

def strut_markers(base_points, platform_points_w, stamp_ns: int, frame_id: str,
                  ns: str = 'hexapod', strut_width: float = 0.03):
    """visualization_msgs/MarkerArray: the six struts (LINE_LIST, id 0), the
    platform hexagon (LINE_STRIP, id 1) and the base hexagon (id 2).
    base_points, platform_points_w: (6, 3) bᵢ and aᵢ in W [m].
    """
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray
    stamp = ns_to_stamp(stamp_ns)
    b = np.asarray(base_points, dtype=float).tolist()
    a = np.asarray(platform_points_w, dtype=float).tolist()

    def marker(mid, kind, pts, width, rgba):
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = frame_id
        m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = width
        m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in pts]
        return m

    struts = [p for i in range(6) for p in (b[i], a[i])]
    out = MarkerArray()
    out.markers = [marker(0, Marker.LINE_LIST, struts, strut_width, (0.9, 0.6, 0.1, 1.0)),
                   marker(1, Marker.LINE_STRIP, a + a[:1], strut_width, (0.2, 0.5, 0.9, 1.0)),
                   marker(2, Marker.LINE_STRIP, b + b[:1], strut_width, (0.5, 0.5, 0.5, 1.0))]
    return out
