"""``target``: send the platform a pose target, in the units people think in.

    ros2 run hexapod_control target 400 300 0 mm                   # X Y Z [mm], home orientation
    ros2 run hexapod_control target 0.4 0.3 0 0 -90 0 --wait       # X Y Z [m], φ θ ψ [deg] (z-x-z)
    ros2 run hexapod_control target 400mm 0.3m 0 0 -80deg 0 --wait
    ros2 run hexapod_control target 0 0.3 0 --quat -0.7071 0 0 0.7071   # (x, y, z, w) of W_R_P
    ros2 run hexapod_control target --pose home --wait             # a named pose of the machine file

Position: three values, in ``--unit`` (default m; a trailing positional
``mm``/``m`` sets it too) or each with its own suffix (``400mm``, ``0.3m``).
Orientation: three z-x-z Euler angles φ θ ψ (W_R_P = Rz(φ) Rx(θ) Rz(ψ)) in
``--angle-unit`` (default deg, suffix ``deg``/``rad`` per value), or
``--quat x y z w``; omitted: the machine's home orientation (platform
horizontal, θ = −90°).  The interpreted target is printed in m and deg
before it is sent, so a unit slip is visible.

``--wait`` blocks until ik_node reports the motion of *this* target on
``motion_status`` (matched by the target's header stamp) as done (exit 0)
or rejected (exit 1, the reason printed); no ik_node / no answer within
``--timeout`` exits 3; Ctrl-C exits 130.  Without ``--wait`` the tool exits
0 once ik_node has received the target (a matched subscriber).

The tool is an ordinary node (``target``): ``--ros-args -r __ns:=/cell1``,
remaps of ``pose_target`` / ``motion_status`` and ``-p use_sim_time:=true``
work as for any node.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time

import numpy as np

from . import _ros

__all__ = ['parse_quantity', 'build_target', 'main', 'MotionStatus']

_LENGTH = {'m': 1.0, 'mm': 1e-3, 'cm': 1e-2}
_ANGLE = {'deg': math.pi / 180.0, '°': math.pi / 180.0, 'rad': 1.0}
_Q_RE = re.compile(r'^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Z°]*)\s*$')


def parse_quantity(text: str, default_unit: str, units: dict) -> float:
    """A number with an optional unit suffix -> SI value.  ``ValueError`` names the token."""
    m = _Q_RE.match(str(text))
    if not m:
        raise ValueError(f'{text!r} is not a number (with an optional unit {"/".join(units)})')
    value, unit = float(m.group(1)), (m.group(2) or default_unit)
    if unit not in units:
        raise ValueError(f'{text!r}: unknown unit {unit!r} (expected one of {"/".join(units)})')
    if not math.isfinite(value):
        raise ValueError(f'{text!r} is not finite')
    return value * units[unit]


def build_target(values, unit='m', angle_unit='deg', quat=None, home_orientation=None):
    """(position (3,) [m], quaternion (x, y, z, w), euler (3,) [rad] or None).

    values: 3 position tokens, optionally followed by 3 angle tokens, and
    optionally a last token ``mm``/``m``/``cm`` that sets the position unit.
    quat: 4 numbers (normalised if within 1e-3 of unit norm).
    home_orientation: z-x-z angles (3,) used when neither is given.
    """
    from ..conversions import quaternion_from_rotation
    from ..kinematics import rotation_zxz
    vals = list(values)
    if vals and vals[-1] in _LENGTH:
        unit = vals.pop()
    if len(vals) not in (3, 6):
        raise ValueError(f'expected X Y Z [φ θ ψ] (3 or 6 values), got {len(vals)}: {vals}')
    pos = np.array([parse_quantity(v, unit, _LENGTH) for v in vals[:3]])
    euler = None
    if len(vals) == 6:
        if quat is not None:
            raise ValueError('give the orientation either as three angles or as --quat, not both')
        euler = np.array([parse_quantity(v, angle_unit, _ANGLE) for v in vals[3:]])
    if quat is not None:
        qv = np.array([float(x) for x in quat])
        n = float(np.linalg.norm(qv))
        if not (np.all(np.isfinite(qv)) and abs(n - 1.0) <= 1e-3):
            raise ValueError(f'--quat {qv.tolist()} is not a unit quaternion (norm {n:.6g})')
        return pos, qv / n, None
    if euler is None:
        if home_orientation is None:
            raise ValueError('no orientation given and no home orientation known')
        euler = np.asarray(home_orientation, dtype=float)
    return pos, quaternion_from_rotation(rotation_zxz(euler)), euler


class MotionStatus:
    """Parsed ``motion_status`` (diagnostic_msgs/DiagnosticStatus) of ik_node."""

    def __init__(self, msg):
        from ..conversions import status_level, status_values
        self.level = status_level(msg)
        self.message = msg.message
        self.values = status_values(msg)
        self.state = self.values.get('state', '')
        self.reason = self.values.get('reason', '')

    def target_stamp_ns(self):
        """The stamp of the target this status is about [ns], or None."""
        for key in ('target_stamp_ns', 'target_stamp'):
            v = self.values.get(key)
            if v is None:
                continue
            try:
                return int(v) if key.endswith('_ns') else float(v) * 1e9
            except ValueError:
                return None
        return None

    def is_for(self, stamp_ns: int) -> bool:
        ts = self.target_stamp_ns()
        if ts is None:
            return False
        # printed as float seconds: exact to ~1 ns plus float64 rounding
        # (2.2e-16 relative: ~0.4 µs for a wall-clock stamp)
        return abs(ts - stamp_ns) <= 2.0 + abs(stamp_ns) * 1e-15

    def __str__(self):
        extra = f' ({self.reason})' if self.reason else ''
        return f'{self.state}{extra}: {self.message}'


def _home_orientation():
    try:
        from ..model import load_model
        return load_model().home_pose[3:]
    except Exception:  # noqa: BLE001 - the machine file is optional for this tool
        return np.array([0.0, -math.pi / 2, 0.0])


def _named_pose(name):
    from ..model import load_model
    m = load_model()
    if name == 'home':
        return np.asarray(m.home_pose, dtype=float)
    poses = dict(getattr(m, 'poses', {}) or {})
    if name not in poses:
        raise ValueError(f'unknown pose {name!r}: known are home, {", ".join(sorted(poses))}')
    return np.asarray(poses[name], dtype=float)


def make_parser():
    p = argparse.ArgumentParser(
        prog='target', description='Publish a pose target for ik_node (pose_target) and '
        'optionally wait for the motion to finish.',
        epilog='Units: position m (default) or mm/cm; angles z-x-z φ θ ψ, deg (default) or rad. '
               'Exit: 0 done/sent, 1 rejected, 2 usage, 3 timeout, 130 interrupted.')
    p.add_argument('values', nargs='*', metavar='V',
                   help='X Y Z [PHI THETA PSI] [mm|m]; each value may carry a unit suffix '
                        '(400mm, -90deg)')
    p.add_argument('--unit', choices=sorted(_LENGTH), default='m', help='unit of X Y Z (default m)')
    p.add_argument('--angle-unit', choices=['deg', 'rad'], default='deg',
                   help='unit of the angles (default deg)')
    p.add_argument('--quat', nargs=4, type=float, metavar=('X', 'Y', 'Z', 'W'),
                   help='orientation as a unit quaternion (x, y, z, w) of W_R_P')
    p.add_argument('--pose', metavar='NAME', help='a named pose of the machine file (home, '
                   'paper_example, ...) instead of values')
    p.add_argument('--frame', default=None, help="frame_id (default: the contract's world frame)")
    p.add_argument('--wait', action='store_true', help='block until the motion is done or rejected')
    p.add_argument('--timeout', type=float, default=None,
                   help='seconds to wait for ik_node and (with --wait) for the motion '
                        '(default 10 s without --wait; 300 s with --wait)')
    p.add_argument('--quiet', '-q', action='store_true', help='print only the outcome')
    return p


def _remote_use_sim_time(t, topic, timeout):
    """use_sim_time of the node subscribed to ``topic`` (ik_node), asked
    through its parameter service; None when it cannot be asked.
    """
    from rcl_interfaces.srv import GetParameters
    node = t.node
    infos = node.get_subscriptions_info_by_topic(topic)
    if not infos:
        return None
    ns = infos[0].node_namespace.rstrip('/')
    client = node.create_client(GetParameters, f'{ns}/{infos[0].node_name}/get_parameters')
    try:
        if not t.spin_until(client.service_is_ready, timeout=timeout):
            return None
        future = client.call_async(GetParameters.Request(names=['use_sim_time']))
        if not t.spin_until(future.done, timeout=timeout) or future.result() is None:
            return None
        values = future.result().values
        return bool(values[0].bool_value) if values else None
    finally:
        node.destroy_client(client)


def _use_graph_clock(t, contract, topic, timeout):
    """Stamp targets on the receiving node's clock (ik_node refuses a target
    stamped before the last one, so a wall-clock stamp would break later
    sim-time targets and the other way round).  Unless the user set
    use_sim_time, ask ik_node for its use_sim_time; if it cannot be asked,
    follow /clock: switch sim time on when something publishes it.  With sim
    time, wait for the first clock message.
    """
    from rclpy.parameter import Parameter
    node = t.node
    explicit = any('use_sim_time' in a for a in t.argv)
    if not explicit:
        sim = _remote_use_sim_time(t, topic, min(timeout, 5.0))
        if sim is None:
            clock_topic = contract.name('clock')
            t.spin_until(lambda: node.count_publishers(clock_topic) > 0, timeout=2.0)
            sim = node.count_publishers(clock_topic) > 0
        if sim:
            node.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
    if node.get_parameter('use_sim_time').value:
        t.spin_until(lambda: node.get_clock().now().nanoseconds > 0, timeout=timeout)


def _stamp_ns(node):
    ns = node.get_clock().now().nanoseconds
    return ns if ns > 0 else time.time_ns()


def _pose_target_rejections(diags):
    """{node: (total of rejected.pose_target.*, last_rejection)} from /diagnostics statuses."""
    from ..conversions import status_values
    out = {}
    for st in diags:
        v = status_values(st)
        n = sum(int(float(val)) for k, val in v.items() if k.startswith('rejected.pose_target.'))
        out[st.name] = (n, v.get('last_rejection', ''))
    return out


def main(argv=None) -> int:
    parser = make_parser()
    args, full = _ros.parse_args(parser, argv)
    try:
        if args.pose:
            if args.values or args.quat:
                raise ValueError('--pose replaces the values and --quat')
            q = _named_pose(args.pose)
            pos, quat, euler = build_target(q[:3].tolist(), 'm', 'rad', None, q[3:])
            euler = q[3:]
        else:
            pos, quat, euler = build_target(args.values, args.unit, args.angle_unit, args.quat,
                                            _home_orientation())
    except ValueError as e:
        parser.print_usage(sys.stderr)
        print(f'target: error: {e}', file=sys.stderr)
        return _ros.EXIT_USAGE

    from ..contract import load_contract
    c = load_contract()
    from geometry_msgs.msg import PoseStamped
    timeout = args.timeout if args.timeout is not None else (300.0 if args.wait else 10.0)

    def say(text):
        if not args.quiet:
            print(text, flush=True)

    with _ros.ToolContext('target', full) as t:
        node = t.node
        pub = node.create_publisher(c.msg_type('pose_target'), c.name('pose_target'),
                                    c.qos('pose_target'))
        statuses = []
        node.create_subscription(c.msg_type('motion_status'), c.name('motion_status'),
                                 lambda m: statuses.append(MotionStatus(m)), c.qos('motion_status'))
        # a target refused before planning (bad frame, stamp, quaternion) gets no
        # motion_status, only a count on /diagnostics: watch that too
        refusals = {}
        node.create_subscription(
            c.msg_type('diagnostics'), c.name('diagnostics'),
            lambda m: refusals.update(_pose_target_rejections(m.status)), c.qos('diagnostics'))
        ang = ('  φ θ ψ = ' + ' '.join(f'{math.degrees(a):.3f}' for a in euler) + ' deg'
               if euler is not None else '')
        say(f'target: {pub.topic_name}: X Y Z = {pos[0]:.6f} {pos[1]:.6f} {pos[2]:.6f} m'
            f' ({pos[0] * 1e3:.3f} {pos[1] * 1e3:.3f} {pos[2] * 1e3:.3f} mm){ang}'
            f'  quat(x y z w) = {" ".join(f"{v:.6f}" for v in quat)}')
        t0 = time.monotonic()
        if not t.spin_until(lambda: pub.get_subscription_count() > 0, timeout=timeout):
            if t.interrupted:
                return _ros.EXIT_INTERRUPTED
            print(f'target: no subscriber on {pub.topic_name} after {timeout:g} s '
                  '(is ik_node running in this namespace / ROS_DOMAIN_ID?)', file=sys.stderr)
            return _ros.EXIT_TIMEOUT
        _use_graph_clock(t, c, pub.topic_name, timeout)
        # let the latched status of an earlier motion (and, with --wait, one
        # diagnostics report to compare refusal counts against) arrive first
        t.spin_for(0.2)
        if args.wait:
            t.spin_until(lambda: bool(refusals), timeout=1.0)
        refused_before = dict(refusals)
        msg = PoseStamped()
        stamp = _stamp_ns(node)
        from ..conversions import ns_to_stamp
        msg.header.stamp = ns_to_stamp(stamp)
        msg.header.frame_id = args.frame if args.frame is not None else c.frame('pose_target')
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quat)
        seen = len(statuses)
        pub.publish(msg)
        if not args.wait:
            # give DDS a moment to deliver before the node goes away
            t.spin_for(0.2)
            say(f'target: sent (stamp {stamp // 10**9}.{stamp % 10**9:09d} s)')
            return _ros.EXIT_OK

        outcome = {}
        last_state = ['']

        def finished():
            for st in statuses[seen:]:
                if not st.is_for(stamp):
                    continue
                if st.state != last_state[0] and st.state not in ('done', 'rejected'):
                    last_state[0] = st.state
                    rem = st.values.get('remaining')
                    say(f'target: {st.state}' + (f' ({float(rem):.2f} s to go)' if rem and
                                                 st.state == 'moving' else ''))
                if st.state in ('done', 'rejected'):
                    outcome['status'] = st
                    return True
            del statuses[seen:]      # consumed; keep the list short
            for name, (n, last) in refusals.items():
                if name in refused_before and n > refused_before[name][0]:
                    # a planning rejection also comes on motion_status (with its
                    # code): give it a moment before concluding from diagnostics
                    first = outcome.setdefault('refused_at', time.monotonic())
                    if time.monotonic() - first > 0.5:
                        outcome['refused'] = f'{name}: {last}'
                        return True
            return False

        left = max(0.0, timeout - (time.monotonic() - t0))
        ok = t.spin_until(finished, timeout=left)
        if t.interrupted:
            print('target: interrupted (the motion goes on; send another target to change it)',
                  file=sys.stderr)
            return _ros.EXIT_INTERRUPTED
        if not ok:
            print(f'target: no done/rejected on motion_status for this target within {timeout:g} s',
                  file=sys.stderr)
            return _ros.EXIT_TIMEOUT
        if 'refused' in outcome:
            print(f'target: REJECTED (input refused): {outcome["refused"]}', file=sys.stderr)
            return _ros.EXIT_REJECTED
        st = outcome['status']
        if st.state == 'rejected':
            print(f'target: REJECTED: {st.reason or "?"}: {st.message}', file=sys.stderr)
            return _ros.EXIT_REJECTED
        say(f'target: done: {st.message}')
        return _ros.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
