"""``monitor``: a live terminal view of a running hexapod_control graph.

    ros2 run hexapod_control monitor                  # refresh 4 Hz until Ctrl-C
    ros2 run hexapod_control monitor --duration 5 --plain   # 5 s, no screen clearing (logs, CI)
    ros2 run hexapod_control monitor --ros-args -r __ns:=/cell1

Shows the pose estimate (fk_node) and its error against the setpoint
(ik_node) and, in simulation, against the plant's true pose; strut lengths
(setpoint, measured, error); the feedforward force per strut and its terms;
the motor voltages; the motion state; and the worst level and message of
``/diagnostics``.  Topics are the contract's (namespaces and remaps apply as
for any node).  Servo-rate topics are taken raw and only the newest sample
is decoded per refresh, so watching costs the graph little.

Exit: 0 after ``--duration`` or Ctrl-C; with ``--require-data`` 3 when
nothing arrived on pose_estimate within the duration.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from . import _ros

__all__ = ['main', 'Monitor', 'render']

_LEVEL = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
# topics taken raw (servo rate), by contract key
_STREAMS = ('pose_estimate', 'setpoint_pose', 'true_pose', 'strut_feedback', 'setpoint_struts',
            'joint_forces', 'motor_voltages', 'twist_estimate')


class Monitor:
    """Subscriptions of the monitor and the view model.  No printing."""

    def __init__(self, node, contract, stale_after: float = 1.0):
        self.node = node
        self.c = c = contract
        self.stale_after = stale_after
        self.latest = {}
        for key in _STREAMS:
            self._raw(key, key)
        self.terms = c.terms()
        for term in self.terms:
            self._raw(f'term.{term}', 'feedforward_terms', term=term)
        self.diag = {}            # status name -> (level, message, steady time)
        self.motion = None
        node.create_subscription(c.msg_type('diagnostics'), c.name('diagnostics'), self._on_diag,
                                 c.qos('diagnostics'))
        node.create_subscription(c.msg_type('motion_status'), c.name('motion_status'),
                                 self._on_motion, c.qos('motion_status'))

    def _raw(self, slot, key, **fields):
        latest = _ros.Latest(self.c.msg_type(key))
        self.latest[slot] = latest
        self.node.create_subscription(self.c.msg_type(key), self.c.name(key, **fields), latest,
                                      self.c.qos(key), raw=True)

    def _on_diag(self, msg):
        from ..conversions import status_level
        now = time.monotonic()
        for st in msg.status:
            self.diag[st.name] = (status_level(st), st.message, now)

    def _on_motion(self, msg):
        from .target import MotionStatus
        self.motion = MotionStatus(msg)

    # ---------------------------------------------------------------- view
    def _fresh(self, slot):
        lt = self.latest[slot]
        return lt.msg if lt.age() <= self.stale_after else None

    def worst_diagnostic(self):
        """(level, 'name: message') of the worst current status, or None."""
        if not self.diag:
            return None
        now = time.monotonic()
        best = None
        for name, (lv, message, t) in self.diag.items():
            if now - t > 10.0:
                lv, message = 3, f'stale ({now - t:.0f} s): {message}'
            if best is None or lv > best[0]:
                best = (lv, f'{name}: {message}')
        return best

    def snapshot(self) -> dict:
        """Everything the view shows, as plain numbers (None where unknown)."""
        from .. import conversions as cv
        s = {'counts': {k: v.count for k, v in self.latest.items()}}
        est = self._fresh('pose_estimate')
        sp = self._fresh('setpoint_pose')
        tru = self._fresh('true_pose')
        qe = cv.pose_from_msg(est) if est is not None else None
        s['estimate'] = qe
        s['setpoint'] = cv.pose_from_msg(sp, reference=qe) if sp is not None else None
        s['true'] = cv.pose_from_msg(tru, reference=qe) if tru is not None else None
        s['stamp'] = cv.header_stamp_ns(est) * 1e-9 if est is not None else None

        def pose_err(a, b):
            if a is None or b is None:
                return None
            from ..kinematics import rotation_zxz
            from ..trajectory import so3_log
            dp = np.linalg.norm(a[:3] - b[:3])
            da = np.linalg.norm(so3_log(rotation_zxz(a[3:]) @ rotation_zxz(b[3:]).T))
            return dp, da
        s['err_setpoint'] = pose_err(s['setpoint'], qe)
        s['err_true'] = pose_err(s['true'], qe)
        names = self.c.strut_names
        fb = self._fresh('strut_feedback')
        s['lengths'] = np.array(fb.position) if fb is not None and len(fb.position) == 6 else None
        s['forces'] = np.array(fb.effort) if fb is not None and len(fb.effort) == 6 else None
        st = self._fresh('setpoint_struts')
        s['length_sp'] = (np.array(st.points[0].positions)
                          if st is not None and st.points and len(st.points[0].positions) == 6
                          else None)
        ff = self._fresh('joint_forces')
        s['ff'] = np.array(ff.effort) if ff is not None and len(ff.effort) == 6 else None
        s['terms'] = {}
        for term in self.terms:
            m = self._fresh(f'term.{term}')
            if m is not None and len(m.effort) == 6:
                s['terms'][term] = np.array(m.effort)
        v = self._fresh('motor_voltages')
        s['voltages'] = np.array(v.data) if v is not None and len(v.data) == 6 else None
        s['motion'] = self.motion
        s['diag'] = self.worst_diagnostic()
        s['names'] = names
        return s


def _row(label, values, fmt, width=10):
    if values is None:
        return f'{label:<22}' + ' ' * 2 + '—'
    return f'{label:<22}' + ''.join(f'{v:>{width}{fmt}}' for v in values)


def render(s: dict, title: str = 'hexapod_control monitor') -> str:
    """The view of a :meth:`Monitor.snapshot` as text lines."""
    out = [title + (f'   t = {s["stamp"]:.3f} s' if s.get('stamp') is not None else '   (no pose estimate)')]
    m = s.get('motion')
    out.append(f'motion: {m}' if m is not None else 'motion: —')

    def pose_line(label, q):
        if q is None:
            return f'{label:<22}  —'
        return (f'{label:<22}' + ''.join(f'{v * 1e3:>10.3f}' for v in q[:3])
                + '  mm  ' + ''.join(f'{math.degrees(v):>9.3f}' for v in q[3:]) + '  deg')
    out.append(f'{"pose [X Y Z, φ θ ψ]":<22}' + ''.join(f'{k:>10}' for k in 'XYZ') + '      '
               + ''.join(f'{k:>9}' for k in ('φ', 'θ', 'ψ')))
    out.append(pose_line('  estimate (fk)', s.get('estimate')))
    out.append(pose_line('  setpoint (ik)', s.get('setpoint')))
    if s.get('true') is not None:
        out.append(pose_line('  true (plant)', s['true']))
    for label, key in (('  error vs setpoint', 'err_setpoint'), ('  error vs true pose', 'err_true')):
        e = s.get(key)
        if e is not None:
            out.append(f'{label:<22}{e[0] * 1e6:>10.1f} µm  {math.degrees(e[1]) * 3600:>9.2f} arcsec')
    names = s.get('names') or [f'strut_{i + 1}' for i in range(6)]
    out.append(f'{"struts":<22}' + ''.join(f'{n:>10}' for n in names))
    out.append(_row('  length [m]', s.get('lengths'), '.5f'))
    ls, lm = s.get('length_sp'), s.get('lengths')
    out.append(_row('  setpoint [m]', ls, '.5f'))
    out.append(_row('  error [µm]', None if ls is None or lm is None else (ls - lm) * 1e6, '.1f'))
    out.append(_row('  actuator force [N]', s.get('forces'), '.1f'))
    out.append(_row('  feedforward [N]', s.get('ff'), '.1f'))
    for term, vals in (s.get('terms') or {}).items():
        out.append(_row(f'    {term}', vals, '.1f'))
    out.append(_row('  voltage [V]', s.get('voltages'), '.2f'))
    d = s.get('diag')
    out.append('diagnostics: ' + (f'{_LEVEL.get(d[0], d[0])}  {d[1]}' if d else '— (none yet)'))
    return '\n'.join(out)


def make_parser():
    p = argparse.ArgumentParser(prog='monitor', description='Live terminal view of the hexapod.')
    p.add_argument('--rate', type=float, default=4.0, help='refresh rate [Hz] (default 4)')
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    p.add_argument('--plain', action='store_true',
                   help='append frames instead of redrawing the screen (default when not a tty)')
    p.add_argument('--require-data', action='store_true',
                   help='exit 3 if no pose estimate arrived before the end')
    return p


def main(argv=None) -> int:
    args, full = _ros.parse_args(make_parser(), argv)
    if not (args.rate > 0 and math.isfinite(args.rate)):
        print('monitor: --rate must be > 0', file=sys.stderr)
        return _ros.EXIT_USAGE
    from ..contract import load_contract
    plain = args.plain or not sys.stdout.isatty()
    with _ros.ToolContext('monitor', full) as t:
        mon = Monitor(t.node, load_contract())
        title = f'hexapod_control monitor  [{t.node.get_namespace()}]'
        t_end = None if args.duration is None else time.monotonic() + args.duration
        period = 1.0 / args.rate
        frames = 0
        while not t.interrupted:
            t_next = time.monotonic() + period
            if t_end is not None:
                t_next = min(t_next, t_end)
            t.spin_until(lambda: time.monotonic() >= t_next, step=min(0.05, period))
            text = render(mon.snapshot(), title)
            if plain:
                print(f'--- frame {frames}\n{text}', flush=True)
            else:
                sys.stdout.write('\x1b[H\x1b[2J' + text + '\n')
                sys.stdout.flush()
            frames += 1
            if t_end is not None and time.monotonic() >= t_end:
                break
        seen = mon.latest['pose_estimate'].count
        if args.require_data and seen == 0:
            print('monitor: no pose_estimate received', file=sys.stderr)
            return _ros.EXIT_TIMEOUT
        return _ros.EXIT_OK            # Ctrl-C is the normal way to leave a monitor


if __name__ == '__main__':
    sys.exit(main())
