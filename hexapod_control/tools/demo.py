"""The main-job demo: the paper's hexapod machines its tilted circle under
computed-torque control, through the real ROS graph.

    make demo                                   # = scripts/setup.sh + python -m hexapod_control.tools.demo
    python -m hexapod_control.tools.demo --circle-fraction 0.25 --out /tmp/quick
    python -m hexapod_control.tools.demo --realtime   # wall-clock plant instead of lockstep
    python -m hexapod_control.tools.demo --quick --part   # the quarter circle, then the part
    python -m hexapod_control.tools.demo --program config/programs/part_pocket.ngc

What runs.  plant_node, ik_node, fk_node and feedforward_node are started
as separate processes from the installed executables (what ``ros2 run
hexapod_control <exe>`` executes), with config/<node>.yaml, plus the
``record`` tool writing every topic to MCAP.  Deterministic by default: the
plant runs in lockstep (one control period per voltage command, publishing
/clock; the other nodes use sim time and feedforward_node pairs setpoint and
feedback by stamp), so the simulated time runs as fast as the loop does.

The job is a part program: the paper's circle (radius 0.40 m, 30° tilt, 12
m/min, horizontal platform), written as G-code from config/demo.yaml
(:func:`circle_program`; the full circle is config/programs/paper_circle.ngc)
— approach, dwell, the circle, dwell, home — sent to ik_node on its
``program`` topic, which plans and runs it like any program.  The runs (each
the whole program): the computed-torque feedforward with the jerk-limited
feed profile; feedback only (every ``enable_<term>`` parameter of
feedforward_node set false); and the feedforward with the trapezoidal
profile of the paper's study (ik_node ``jerk_limited`` false), so Fig. 8
stays comparable with the paper.

Determinism.  In lockstep ik_node reads /clock through the demo (remapped
to ``demo/clock``): the demo withholds one tick to hold the loop still while
it sends a program or switches parameters, then releases it, so every run
is the same tick for tick.  The phases' windows (the circle's line of the
program) come from the same plan, made offline with ik_node's parameters.

The part.  After the circle's runs the full demo runs a part program once,
with the feedforward (``part_program`` of config/demo.yaml: the pocket
config/programs/part_pocket.ngc, sharp and blended corners, small arcs and
an A/B tilt, with the 100 mm end mill), from where the circle program left
the machine: the run ``part``, its contour error measured at the tool tip
against the planned path, and part_feed.png (commanded feed along the path,
the strut and drive limits' usage, the measured error).  ``--quick`` leaves
it out unless ``--part`` asks for it; ``--no-part`` leaves it out of the
full demo.  ``--program FILE`` runs FILE as the part instead of the circle.

``--true-machine FILE`` gives the plant another machine file than the
controller (the model is never exact; config/true_machines/ has a payload
and a damping variant).  ``--friction`` simulates the joint friction and
compensates it; ``--friction uncompensated`` simulates it only (the
controller does not know it).

Output (``--out``, default results/demo): summary.json, the summary table on
stdout, path.png (path and contour error along the circle for every run),
fig8_feedforward_terms.png, fig10_friction.png, voltages_currents.png,
feed_along_path.png (the circle's feed profiles), part_feed.png and
part.ngc (the part), program.ngc (the circle), demo.mcap (every topic;
rosbag2, Foxglove and rosbags read it) and logs/.
Exit status: 0 success, 1 failure (a node died, a phase timed out, a
program was refused, the controller held the machine: a setpoint jump or a
following-error trip), 2 usage, 130 interrupted — every started process is
stopped in all cases.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

import numpy as np

from . import _ros
from .graph import format_param as _fmt_param
from .. import cdr
from ..model import share_file

__all__ = ['main', 'load_settings', 'DemoNode', 'DemoError']

#: the circle's runs, then the part's (the part program, once, with the feedforward)
CIRCLE_RUNS = ('feedforward', 'feedback_only', 'trapezoidal')
RUN_LABEL = {'feedforward': 'feedforward', 'feedback_only': 'feedback only',
             'trapezoidal': 'ff trapezoidal', 'part': 'part (ff)'}
#: the per-run settings: feedforward terms on, and ik_node's jerk-limited profile
RUN_SETTINGS = {'feedforward': (True, True), 'feedback_only': (False, True),
                'trapezoidal': (True, False), 'part': (True, True)}
FRICTION_MODES = ('off', 'compensated', 'uncompensated')
CLOCK_RELAY = 'demo/clock'


class DemoError(RuntimeError):
    """The demo could not complete (the message says why)."""


class Interrupted(DemoError):
    pass


# ----------------------------------------------------------------- settings

def _source_root() -> Path:
    return Path(__file__).resolve().parents[2]


def load_settings(path=None) -> dict:
    import yaml
    path = Path(path) if path else Path(share_file('config', 'demo.yaml'))
    with open(path, encoding='utf-8') as f:
        d = yaml.safe_load(f) or {}
    d['_source'] = str(path)
    return d


def _circle_from(settings: dict, fraction: float):
    """The circle's geometry and nominal (trapezoidal) profile as a CirclePath."""
    from ..trajectory import circle_path
    c = settings['circle']
    return circle_path(center=tuple(float(x) for x in c['center']), radius=float(c['radius']),
                       tilt=math.radians(float(c['tilt_deg'])), feed=float(c['feed']),
                       accel=float(c['accel']),
                       orientation=tuple(math.radians(float(a)) for a in c['orientation_deg']),
                       start_angle=math.radians(float(c.get('start_angle_deg', 0.0))),
                       turns=float(c.get('turns', 1.0)) * fraction)


def _num(x: float) -> str:
    """A G-code number: at most 6 decimals, no trailing zeros, no '-0'."""
    t = f'{x:.6f}'.rstrip('0').rstrip('.')
    return '0' if t in ('-0', '') else t


CIRCLE_N = 30             # the N number of the circle's block in circle_program


def circle_line(text: str) -> int:
    """The text line (1-based, as motion_status reports it) of the circle's block."""
    for k, ln in enumerate(text.splitlines(), 1):
        if ln.startswith(f'N{CIRCLE_N} '):
            return k
    raise DemoError(f'no N{CIRCLE_N} block in the circle program')


def circle_program(settings: dict, fraction: float = 1.0, setup=None) -> str:
    """The demo's job as G-code: the circle of ``settings['circle']``
    (a :func:`_circle_from` CirclePath: centre, radius, tilt, feed, start
    angle, orientation, turns ≤ 1) times ``fraction``.

    The circle's plane is work frame G54, set by the program itself (G10 L2
    P1: origin at the centre, rotated by the tilt about X of M = X of W), so
    the arc is a G2 in its XY plane; the tool is none (G49: the tool tip is
    pₒ), and A B C hold the platform at the circle's orientation.  Blocks:
    approach from where the machine is (home) to the start, dwell, the arc
    (block N30, see :func:`circle_line`), dwell, back to the work origin's home point, dwell, M2.
    """
    from .. import kinematics as kin
    from ..toolpath import W_R_M, abc_from_rotation, load_setup, rotation_abc
    circle = _circle_from(settings, fraction)
    if circle.turns > 1.0 + 1e-12:
        raise DemoError('circle: turns × fraction above 1 is not written as one G2')
    setup = setup if setup is not None else load_setup()
    c_M = W_R_M.T @ (circle.center - setup.machine_origin)
    tilt = math.degrees(circle.tilt)
    R_G = rotation_abc([circle.tilt, 0.0, 0.0])       # M_R_G54: the tilt about X
    R_T = W_R_M.T @ kin.rotation_zxz(circle.orientation)      # M_R_T of the platform
    abc = np.degrees(abc_from_rotation(R_G.T @ R_T))
    r = circle.radius * 1e3
    a0 = circle.start_angle
    a1 = a0 + 2 * math.pi * circle.turns
    # in G54: e1 = +X, e2 = −Y (the sense of travel from e1 to e2 is clockwise)
    x0, y0 = r * math.cos(a0), -r * math.sin(a0)
    x1, y1 = r * math.cos(a1), -r * math.sin(a1)
    home_M = W_R_M.T @ (np.asarray(settings.get('home_point_m', setup.machine_origin), float)
                        - setup.machine_origin)
    home_G = R_G.T @ (home_M - c_M) * 1e3
    fmm = circle.feed * 60e3
    abc_s = ' '.join(f'{k}{_num(v)}' for k, v in zip('ABC', abc))
    return '\n'.join([
        '(paper_circle.ngc - the tilted circle of Harib & Srinivasan 2003, section 9.1)',
        f'(radius {_num(r)} mm at {_num(fmm / 1e3)} m/min in the plane tilted {_num(tilt)} deg '
        'about X; no tool: the)',
        '(tool tip is the platform point p_o; written by hexapod_control.tools.demo.circle_program)',
        'G21 G90 G94 G17 G91.1 G49 G61',
        f'G10 L2 P1 X{_num(c_M[0] * 1e3)} Y{_num(c_M[1] * 1e3)} Z{_num(c_M[2] * 1e3)} '
        f"A{_num(tilt)} B0 C0   (G54: the circle's plane)",
        'G54',
        f'N10 G1 X{_num(x0)} Y{_num(y0)} Z0 {abc_s} F{_num(fmm)}   (approach)',
        'N20 G4 P0.1',
        f'N{CIRCLE_N} G2 X{_num(x1)} Y{_num(y1)} I{_num(-x0)} J{_num(-y0)}   (the circle)',
        'N40 G4 P0.1',
        f'N50 G1 X{_num(home_G[0])} Y{_num(home_G[1])} Z{_num(home_G[2])}   (home)',
        'N60 G4 P0.1',
        'N70 M2',
        ''])


class ProgramCircle:
    """The circle as the program commands it: the geometry of a CirclePath
    (centre, normal, radius, e1, e2, start angle, tilt, feed, orientation,
    turns, length) and the profile of the planned program over the circle's
    window: ``sample(t)`` (t [s] from the circle's start) and ``duration``.
    """

    def __init__(self, circle, plan, t0: float, t1: float, accel: float):
        self._c = circle
        self._plan = plan
        self.t_start = float(t0)
        self.duration = float(t1 - t0)
        self.accel = float(accel)

    def __getattr__(self, name):
        return getattr(self._c, name)

    def sample(self, t):
        return self._plan.sample(self.t_start + np.asarray(t, dtype=float))


def line_windows(plan, period: float) -> dict:
    """{program line: (first, last) program time [s] at which it is the current
    line}, on the servo grid (plan.sample_info).
    """
    t = np.arange(0.0, plan.duration + period / 2, period)
    lines = np.asarray(plan.sample_info(t)['line'], dtype=int)
    out = {}
    for ln in np.unique(lines):
        k = np.flatnonzero(lines == ln)
        out[int(ln)] = (float(t[k[0]]), float(t[k[-1]]))
    return out


# --------------------------------------------------------------------- node

class DemoNode:
    """The demo's rclpy node: the clock gate (lockstep), program and target
    requests, statuses, diagnostics and the true pose for the progress line.
    """

    def __init__(self, contract, model, sim: bool, period: float):
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        self.node = node = Node('demo', parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, sim)])
        self.c = c = contract
        self.model = model
        self.sim = sim
        self.period = period
        self.pub_target = node.create_publisher(c.msg_type('pose_target'), c.name('pose_target'),
                                                c.qos('pose_target'))
        self.pub_program = node.create_publisher(c.msg_type('program'), c.name('program'),
                                                 c.qos('program'))
        self.gate = True                  # closed until the graph (and recorder) are ready
        self.paused_tick = None           # the clock message withheld (lockstep)
        self.t_ns = None                  # newest tick (sim time, or wall time in real time)
        self.ticks = 0
        self.tick_wall = []               # (tick time [ns], monotonic [s]) of every new tick
        self.statuses = []
        self.diag = {}
        self.true_raw = None
        node.create_subscription(c.msg_type('motion_status'), c.name('motion_status'),
                                 self.on_status, c.qos('motion_status'))
        node.create_subscription(c.msg_type('diagnostics'), c.name('diagnostics'), self.on_diag,
                                 c.qos('diagnostics'))
        node.create_subscription(c.msg_type('true_pose'), c.name('true_pose'), self.on_true,
                                 c.qos('true_pose'), raw=True)
        if sim:
            self.pub_clock = node.create_publisher(c.msg_type('clock'), CLOCK_RELAY, c.qos('clock'))
            node.create_subscription(c.msg_type('clock'), c.name('clock'), self.on_clock,
                                     c.qos('clock'), raw=True)
        else:
            node.create_timer(period, self.on_timer)

    # ------------------------------------------------------------ inputs
    def on_clock(self, raw):
        raw = bytes(raw)
        t = cdr.header_stamp_ns(raw)
        if t != self.t_ns:
            self.t_ns = t
            self.ticks += 1
            self.tick_wall.append((t, time.monotonic()))
        if self.gate:
            self.paused_tick = raw
            return
        self.pub_clock.publish(raw)

    def on_timer(self):                    # real time: the progress line's clock
        t = self.node.get_clock().now().nanoseconds
        self.t_ns = t
        self.ticks += 1
        self.tick_wall.append((t, time.monotonic()))

    def on_status(self, msg):
        from .target import MotionStatus
        self.statuses.append(MotionStatus(msg))

    def on_diag(self, msg):
        from ..conversions import status_level, status_values
        for st in msg.status:
            self.diag[st.name.split('/')[-1]] = (status_level(st), st.message, status_values(st),
                                                 time.monotonic())

    def on_true(self, raw):
        self.true_raw = raw

    def true_pose(self):
        """Pose q (6,) of the newest plant/true_pose message, None before the first."""
        if self.true_raw is None:
            return None
        from rclpy.serialization import deserialize_message
        from ..conversions import pose_from_msg
        m = deserialize_message(bytes(self.true_raw), self.c.msg_type('true_pose'))
        return pose_from_msg(m, self.c.frame('true_pose'), reference=self.model.home_pose)

    def true_position(self):
        if self.true_raw is None:
            return None
        from rclpy.serialization import deserialize_message
        m = deserialize_message(bytes(self.true_raw), self.c.msg_type('true_pose'))
        p = m.pose.position
        return np.array([p.x, p.y, p.z])

    # ------------------------------------------------------------ output
    def release(self):
        """Open the gate and pass on the withheld clock tick (lockstep)."""
        self.gate = False
        raw, self.paused_tick = self.paused_tick, None
        if raw is not None and self.sim:
            self.pub_clock.publish(raw)

    def paused_tick_ns(self):
        return None if self.paused_tick is None else cdr.header_stamp_ns(self.paused_tick)

    def send_target(self, q):
        from .. import conversions as cv
        stamp = self.node.get_clock().now().nanoseconds
        msg = cv.pose_stamped_to_msg(q, stamp, self.c.frame('pose_target'))
        self.pub_target.publish(msg)
        return stamp

    def send_program(self, text: str) -> str:
        from std_msgs.msg import String
        from ..executive import program_id
        self.pub_program.publish(String(data=text))
        return program_id(text)


# ---------------------------------------------------------------- sequencer

class Sequencer:
    """Runs the phases in the main thread, spinning the demo node meanwhile."""

    def __init__(self, tool: _ros.ToolContext, dn: DemoNode, procs, circle, timeouts: dict,
                 progress: bool = True, circle_line: int | None = None, friction: bool = False):
        self.t = tool
        self.friction = friction            # the feedforward compensates the joint friction
        self.dn = dn
        self.procs = procs
        self.circle = circle
        self.circle_line = circle_line
        self.timeouts = timeouts
        self.progress = progress
        self.phases = []
        self.programs = {}                  # run -> the program id ik_node ran
        self.run = ''
        self.phase = 'start-up'
        self.line = 0
        self.fraction = 0.0
        self.tty = sys.stdout.isatty()
        self._last_print = 0.0
        self._last_check = 0.0
        self._last_status_len = 0

    # ----------------------------------------------------------- spinning
    def wait(self, pred, what: str, timeout: float):
        t_end = time.monotonic() + timeout
        while True:
            if self.t.interrupted:
                raise Interrupted('interrupted')
            if pred():
                return
            now = time.monotonic()
            if now > t_end:
                raise DemoError(f'timed out after {timeout:g} s waiting for {what}')
            if now - self._last_check > 0.5:
                self._last_check = now
                self.procs.check()
            if self.progress and now - self._last_print > (0.5 if self.tty else 5.0):
                self._last_print = now
                self.print_progress()
            self.t.spin_once(0.02)

    def print_progress(self, final=False):
        dn = self.dn
        t = (dn.t_ns or 0) * 1e-9
        phase = 'circle' if (self.phase == 'program' and self.line == self.circle_line) else self.phase
        line = f'[demo] {RUN_LABEL.get(self.run, self.run):<14} {phase:<9} t = {t:8.3f} s'
        if self.phase == 'program':
            line += f'  line {self.line:<4d} {100 * self.fraction:3.0f} %'
        p = dn.true_position()
        if p is not None and phase == 'circle' and self.circle is not None:
            from ._analysis import circle_distance
            e = float(circle_distance(p, self.circle.center, self.circle.normal, self.circle.radius))
            line += f'  contour error {e * 1e6:9.2f} µm'
        n = len(dn.tick_wall)
        if n > 50:
            k = min(n - 1, 500)
            dt = dn.tick_wall[-1][1] - dn.tick_wall[-1 - k][1]
            if dt > 0:
                line += f'  loop {k / dt:6.0f} Hz'
        if self.tty:
            sys.stdout.write('\r' + line.ljust(self._last_status_len) + ('\n' if final else ''))
            self._last_status_len = len(line)
        else:
            sys.stdout.write(line + '\n')
        sys.stdout.flush()

    def note(self, text):
        if self.tty and self._last_status_len:
            sys.stdout.write('\n')
            self._last_status_len = 0
        print(f'[demo] {text}', flush=True)

    # ------------------------------------------------------------ phases
    def barrier(self, action=None):
        """Hold the loop at a tick (lockstep), run ``action()``, release it."""
        dn = self.dn
        dn.gate = True
        if dn.sim:
            self.wait(lambda: dn.paused_tick is not None, 'the loop to pause', 30.0)
        result = action() if action is not None else None
        dn.release()
        return result

    def _status_for(self, stamp, states, since):
        for st in self.dn.statuses[since:]:
            if st.is_for(stamp) and st.state in states:
                return st
        return None

    def _program_status(self, pid, states, since):
        for st in self.dn.statuses[since:]:
            if st.values.get('program') == pid and st.state in states:
                return st
        return None

    def run_program(self, text: str, plan, period: float, circle_line: int | None = None):
        """One program through ik_node, from a held loop; returns the program's
        start time t0 [ns] (program time 0) and records its lines' windows
        (the window of line ``circle_line`` is the phase 'circle').
        """
        dn = self.dn
        self.phase = 'program'
        self.circle_line = circle_line
        box = {}

        def send():
            since = len(dn.statuses)
            pid = dn.send_program(text)
            self.wait(lambda: self._program_status(pid, ('running', 'rejected'), since) is not None,
                      'ik_node to accept the program', 120.0)
            st = self._program_status(pid, ('running', 'rejected'), since)
            if st.state == 'rejected':
                raise DemoError(f'ik_node rejected the program at {st.values.get("line")}:'
                                f'{st.values.get("col")}: {st.reason}: {st.message}')
            # the withheld tick is the program's first: it advances it by one period
            tick = dn.paused_tick_ns() if dn.sim else dn.t_ns
            box.update(pid=pid, since=since, t0=int(tick) - int(round(period * 1e9)),
                       w0=time.monotonic())
        self.barrier(send)
        pid, since = box['pid'], box['since']
        self.programs[self.run] = pid

        def done():
            for st in dn.statuses[since:]:
                if st.values.get('program') != pid:
                    continue
                try:
                    self.line = int(st.values.get('line', 0))
                    self.fraction = float(st.values.get('fraction', 0.0))
                except ValueError:
                    pass
                if st.state == 'aborted':
                    raise DemoError(f'the program was aborted at line {self.line}')
                if st.state == 'done':
                    return True
            return False
        self.wait(done, 'the program to finish', self.timeouts['phase'])
        t0 = box['t0']
        for ln, (a, b) in line_windows(plan, period).items():
            name = 'circle' if ln == self.circle_line else f'line {ln}'
            self.phases.append({'run': self.run, 'phase': name, 'line': ln,
                                't0_ns': t0 + int(round(a * 1e9)), 't1_ns': t0 + int(round(b * 1e9)),
                                'wall_s': time.monotonic() - box['w0']})
        return t0

    def move(self, q, phase):
        """A pose target for ik_node; returns when its motion is done."""
        dn = self.dn
        self.phase = phase
        since = len(dn.statuses)
        stamp = dn.send_target(q)
        self.wait(lambda: self._status_for(stamp, ('done', 'rejected'), since) is not None,
                  f'the {phase} move to finish', self.timeouts['phase'])
        st = self._status_for(stamp, ('done', 'rejected'), since)
        if st.state == 'rejected':
            raise DemoError(f'ik_node rejected the {phase} target {np.round(q, 4).tolist()}: '
                            f'{st.reason}: {st.message}')

    def recover_following_error(self):
        """Real time, a plant that coasts at zero voltage from its start until
        the loop starts (plant_node ``hold_until_commanded: false``; by default
        it stands on its brakes): the platform sags while the graph comes up
        (seconds), and beyond following_error_limit feedforward_node trips at
        its first cycle and holds the machine where it is.  Then the operator's procedure
        (docs/safety.md): the setpoint to the machine (a target at its pose —
        the true pose here, the estimate on a machine), then reset_fault.
        Returns the number of trips recovered (0 or 1).
        """
        dn = self.dn
        t0 = time.monotonic()
        self.wait(lambda: dn.diag.get('feedforward_node', (0, '', {}, 0))[3] > t0 + 0.2,
                  'feedforward_node diagnostics after the start', 10.0)
        if dn.diag['feedforward_node'][2].get('fault') != 'FOLLOWING_ERROR_HOLD':
            return 0
        q = dn.true_pose()
        self.note(f'start-up: {dn.diag["feedforward_node"][1].split(";")[0]} (the plant sagged '
                  f'while the graph came up); setpoint to the machine, then reset')
        self.move(q, 'recover')
        srv = dn.c.srv_type('reset_fault')
        cli = dn.node.create_client(srv, dn.c.service_name('reset_fault'))
        try:
            self.wait(cli.service_is_ready, 'the reset_fault service', 10.0)
            fut = cli.call_async(srv.Request())
            self.wait(fut.done, 'the reset_fault response', 10.0)
        finally:
            dn.node.destroy_client(cli)
        r = fut.result()
        if not r.success:
            raise DemoError(f'feedforward_node refused the reset: {r.message}')
        self.note(f'start-up: {r.message}')
        return 1

    def dwell(self, seconds):
        if seconds <= 0:
            return
        dn = self.dn
        t_end = dn.t_ns + int(seconds * 1e9)
        self.wait(lambda: dn.t_ns >= t_end, 'the dwell', self.timeouts['phase'])

    def set_parameters(self, node_name: str, values: dict):
        """Set parameters of ``node_name`` through its parameter service."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        node = self.dn.node
        cli = node.create_client(SetParameters, f'{node_name}/set_parameters')
        try:
            self.wait(cli.service_is_ready, f'the {node_name} parameter service', 30.0)
            req = SetParameters.Request()
            req.parameters = [Parameter(k, Parameter.Type.BOOL, v).to_parameter_msg()
                              for k, v in values.items()]
            fut = cli.call_async(req)
            self.wait(fut.done, f'{node_name} to set its parameters', 30.0)
            bad = [r.reason for r in fut.result().results if not r.successful]
            if bad:
                raise DemoError(f'{node_name} refused {values}: {bad}')
        finally:
            node.destroy_client(cli)

    def set_run(self, feedforward: bool, jerk_limited: bool):
        """All enable_<term> of feedforward_node (enable_friction on only when
        the demo compensates the plant's friction) and ik_node's jerk_limited.
        """
        from ..dynamics import TERM_KEYS
        self.set_parameters('feedforward_node', {
            f'enable_{t}': feedforward and (t != 'friction' or self.friction) for t in TERM_KEYS})
        self.set_parameters('ik_node', {'jerk_limited': jerk_limited})


# ---------------------------------------------------------------- the demo

def _ensure_installed(no_setup: bool) -> None:
    from ._procs import executable
    exes = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record', 'composed')
    missing = [e for e in exes if not executable(e).is_file()]
    if not missing:
        return
    setup = _source_root() / 'scripts' / 'setup.sh'
    if no_setup or not setup.is_file():
        raise DemoError(f'not installed: {", ".join(missing)} (run scripts/setup.sh / make setup, '
                        'or colcon build and source install/setup.bash)')
    print('[demo] building the package (scripts/setup.sh)', flush=True)
    subprocess.run(['bash', str(setup)], check=True)
    missing = [e for e in exes if not executable(e).is_file()]
    if missing:
        raise DemoError(f'still not installed after setup: {missing}')


def _node_args(exe, sim, extra: dict, ns=None, remaps=None):
    args = ['--params-file', share_file('config', f'{exe}.yaml')]
    for k, v in {'use_sim_time': sim, **extra}.items():
        args += ['-p', f'{k}:={_fmt_param(v)}']
    for k, v in (remaps or {}).items():
        args += ['-r', f'{k}:={v}']
    if ns:
        args += ['-r', f'__ns:={ns}']
    return args


def make_parser():
    p = argparse.ArgumentParser(
        prog='demo', description="The paper's hexapod machines its tilted circle under "
        'computed-torque control, through the ROS graph (see the module docstring).')
    p.add_argument('--out', default=None, help='results folder (default: results/demo)')
    p.add_argument('--config', default=None, help='demo settings YAML (default config/demo.yaml)')
    p.add_argument('--circle-fraction', type=float, default=1.0,
                   help='run this fraction of the circle (default 1: the full circle)')
    p.add_argument('--quick', action='store_true', help='= --circle-fraction 0.25 (tests, a look)')
    p.add_argument('--realtime', action='store_true',
                   help='plant on the wall clock instead of lockstep (not deterministic)')
    p.add_argument('--rate', type=float, default=1000.0,
                   help='servo rate [Hz] of plant, ik and feedforward (default 1000; a machine '
                        'that cannot keep 1 kHz in real time: --realtime --rate 500)')
    p.add_argument('--priority', type=int, default=0,
                   help='real time: SCHED_FIFO priority of the loop (plant, ik, feedforward and '
                        "the demo's interpolator; fk_node one less; default 0: normal "
                        'scheduling).  The recorder stays at normal priority: on a machine the '
                        'loop nearly fills, it starves: use it only with cores to spare)')
    p.add_argument('--friction', nargs='?', const='compensated', default=None,
                   choices=FRICTION_MODES, metavar='{compensated,uncompensated,off}',
                   help='simulate the joint friction in the plant (a much slower step) and '
                        'compensate it in the feedforward; "--friction uncompensated": simulate '
                        'it only (a machine with friction the controller does not know); '
                        "default: config/demo.yaml's friction")
    p.add_argument('--runs', default=None,
                   help='comma-separated subset of feedforward,feedback_only,trapezoidal '
                        "(default: config/demo.yaml's runs)")
    p.add_argument('--part', action=argparse.BooleanOptionalAction, default=None,
                   help="after the circle's runs, run the part program (config/demo.yaml "
                        'part_program) once with the feedforward (default: with the full '
                        'circle only, not with --quick / --circle-fraction)')
    p.add_argument('--program', default=None, metavar='FILE',
                   help='run this part program (once, with the feedforward) instead of the circle')
    p.add_argument('--true-machine', default=None, metavar='FILE',
                   help="machine file of the simulated plant (default: the controller's): "
                        'the model is never exact')
    p.add_argument('--namespace', default=None, help='ROS namespace of the demo graph')
    p.add_argument('--exec-prefix', action='append', default=[], metavar='NODE=COMMAND',
                   help='start NODE (plant_node, ik_node, fk_node, feedforward_node, record) '
                        "through COMMAND, which must exec it, e.g. 'plant_node=ip netns exec "
                        "drives' (another host; repeatable)")
    p.add_argument('--composed', action='store_true',
                   help='the four nodes in one process (the composed executable), each with the '
                        'arguments it has as its own process')
    p.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    p.add_argument('--no-setup', action='store_true', help='never run scripts/setup.sh')
    p.add_argument('--quiet', '-q', action='store_true', help='no progress line')
    return p


def main(argv=None) -> int:
    args, full = _ros.parse_args(make_parser(), argv)
    try:
        settings = load_settings(args.config)
    except (OSError, ValueError) as e:
        print(f'demo: cannot read the settings: {e}', file=sys.stderr)
        return _ros.EXIT_USAGE
    fraction = 0.25 if args.quick else args.circle_fraction
    # the plant integrates at 1 ms (plant_node integration_step): whole periods only
    steps = 1000.0 / args.rate if args.rate > 0 else 0.0
    if not (1 <= round(steps) <= 100 and abs(steps - round(steps)) < 1e-9):
        print('demo: --rate must be 1000 Hz divided by a whole number (1000, 500, 250, ...)',
              file=sys.stderr)
        return _ros.EXIT_USAGE
    try:
        wrappers = exec_prefixes(args.exec_prefix)
    except ValueError as e:
        print(f'demo: {e}', file=sys.stderr)
        return _ros.EXIT_USAGE
    args.wrappers = wrappers
    if args.composed and set(wrappers) - {'record'}:
        print('demo: --composed runs the four nodes in one process: --exec-prefix only for record',
              file=sys.stderr)
        return _ros.EXIT_USAGE
    if not (0 < fraction <= 1.0):
        print('demo: --circle-fraction must be in (0, 1]', file=sys.stderr)
        return _ros.EXIT_USAGE
    runs = (args.runs.split(',') if args.runs else list(settings.get('runs') or CIRCLE_RUNS))
    bad = [r for r in runs if r not in CIRCLE_RUNS]
    if bad:
        print(f'demo: unknown run(s) {bad}; known: {list(CIRCLE_RUNS)}', file=sys.stderr)
        return _ros.EXIT_USAGE
    if args.program and args.part is not None:
        print('demo: --program FILE runs FILE instead of the circle; --part / --no-part '
              'choose the part after the circle', file=sys.stderr)
        return _ros.EXIT_USAGE
    try:
        friction = friction_mode(settings.get('friction', False), args.friction)
    except ValueError as e:
        print(f'demo: {e}', file=sys.stderr)
        return _ros.EXIT_USAGE
    if args.program:
        part, runs = args.program, []
    elif args.part or (args.part is None and fraction == 1.0):
        part = settings.get('part_program') or None
    else:
        part = None
    out = Path(args.out) if args.out else Path(os.environ.get('HEXAPOD_CONTROL_ROOT',
                                                              os.getcwd())) / 'results' / 'demo'
    # the demo's graph stays on this machine unless the user chose otherwise
    # (a second demo elsewhere on the LAN in the same domain would cross-talk)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        return _run(args, full, settings, fraction, runs, friction, out, part)
    except (Interrupted, KeyboardInterrupt):     # Ctrl-C in or out of the graph's spin
        print('\n[demo] interrupted: every process was stopped', file=sys.stderr)
        return _ros.EXIT_INTERRUPTED
    except DemoError as e:
        print(f'\n[demo] FAILED: {e}', file=sys.stderr)
        return 1


PREFIXABLE = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')


def exec_prefixes(values) -> dict:
    """``['plant_node=ip netns exec drives', ...]`` -> {node: [command words]};
    ValueError for an unknown node or an empty command.
    """
    import shlex
    out = {}
    for v in values or ():
        node, sep, cmd = v.partition('=')
        words = shlex.split(cmd)
        if not sep or node not in PREFIXABLE or not words:
            raise ValueError(f'--exec-prefix wants NODE=COMMAND with NODE one of '
                             f'{", ".join(PREFIXABLE)}, not {v!r}')
        out[node] = words
    return out


def friction_mode(setting, option=None) -> str:
    """The demo's joint friction: 'off'; 'compensated' (the plant simulates
    it, feedforward_node compensates it: the model matches the machine); or
    'uncompensated' (the plant simulates it, the controller does not know it).
    ``option``: the --friction value (None: not given) over ``setting``,
    config/demo.yaml's friction (false, true = compensated, or a mode);
    ValueError for anything else.
    """
    v = setting if option is None else option
    if v is None or v is False:
        return 'off'
    if v is True:
        return 'compensated'
    if isinstance(v, str) and v in FRICTION_MODES:
        return v
    raise ValueError(f'friction must be false, true or one of {", ".join(FRICTION_MODES)} '
                     f'(got {v!r})')


def _float(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def part_file(value) -> Path:
    """The part program's file: ``value`` where it names a file, else the
    package's config/<value> (demo.yaml's ``part_program: programs/...``).
    """
    p = Path(value).expanduser()
    return p if p.is_file() else Path(share_file('config', str(value)))


def _plan_offline(text, model, period, ik_overrides: dict, jerk_limited: bool, start=None):
    """The plan ik_node makes of ``text`` from ``start`` (default home; its
    parameters: the params file, the demo's overrides): the phases' windows
    come from it.  Returns (motion.Plan, toolpath.Setup, ik_node's parameters).
    """
    from ..executive import REJECTED, Executive, TargetLimits, program_config
    from .run_program import ik_parameters
    p = ik_parameters(None, model)
    for k, v in ik_overrides.items():
        setattr(p, k, v)
    p.jerk_limited = jerk_limited
    setup, limits, check = program_config(model, p)
    start = model.home_pose if start is None else np.asarray(start, float)
    ex = Executive(model, start, period, TargetLimits(), 1, setup, limits, check)
    st = ex.submit_program(text)
    if st.state == REJECTED:
        raise DemoError(f'the program is infeasible at {st.line}:{st.col}: {st.reason}: {st.text}')
    return ex.program.plan, setup, p


def _run(args, full, settings, fraction, runs, friction, out: Path, part=None) -> int:
    from ..contract import load_contract
    from ..loader import load_model
    from ._procs import ChildDied, ProcessGroup
    _ensure_installed(args.no_setup)
    contract = load_contract()
    model = load_model()
    sim = not args.realtime
    period = 1.0 / args.rate
    node_cfg = settings.get('nodes') or {}
    circle_geo = _circle_from(settings, fraction)
    ik_cfg = {'control_period': period, 'path_acceleration': circle_geo.accel,
              **(node_cfg.get('ik_node') or {})}
    text = circle_program(settings, fraction) if runs else None
    circle_line_no = circle_line(text) if runs else None
    plans = {jl: _plan_offline(text, model, period, ik_cfg, jl)[0]
             for jl in sorted({RUN_SETTINGS[r][1] for r in runs})}
    circles = {}
    for jl, plan in plans.items():
        a, b = line_windows(plan, period)[circle_line_no]
        circles[jl] = ProgramCircle(circle_geo, plan, a, b, circle_geo.accel)
    circle = circles.get(True) or circles.get(False)
    part_run = None
    if part:
        path = Path(part) if args.program else part_file(part)
        try:
            part_text = path.read_text(encoding='utf-8')
        except OSError as e:
            raise DemoError(f'cannot read the part program {path}: {e.strerror}') from None
        # from where the circle program leaves the machine (its last point)
        start = None
        if plans:
            last = plans[RUN_SETTINGS[runs[-1]][1]]
            start = last.sample(last.duration)[0][-1]
        plan, setup, ikp = _plan_offline(part_text, model, period, ik_cfg, RUN_SETTINGS['part'][1],
                                         start)
        part_run = {'file': str(part), 'text': part_text, 'plan': plan, 'setup': setup,
                    'drive_friction': bool(ikp.drive_friction)}
    all_runs = runs + (['part'] if part_run else [])
    timeouts = {'startup': 60.0, 'phase': 900.0, **(settings.get('timeouts') or {})}
    # a results folder of our own files only
    out.mkdir(parents=True, exist_ok=True)
    for name in ('summary.json', 'demo.mcap', 'record_stats.json', 'path.png', 'program.ngc',
                 'fig8_feedforward_terms.png', 'fig10_friction.png', 'voltages_currents.png',
                 'feed_along_path.png', 'part_feed.png', 'part.ngc'):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / 'logs', ignore_errors=True)
    if text is not None:
        (out / 'program.ngc').write_text(text, encoding='utf-8')
    if part_run:
        (out / 'part.ngc').write_text(part_run['text'], encoding='utf-8')
    mcap_path = out / 'demo.mcap'
    stats_path = out / 'record_stats.json'
    ns = args.namespace
    what = []
    if runs:
        what.append(f'circle r = {circle_geo.radius} m, tilt {math.degrees(circle_geo.tilt):.0f}°, '
                    f'{circle_geo.feed * 60:g} m/min, {circle_geo.turns:g} turn(s), '
                    f'{circle.duration:.2f} s as a part program ({text.count(chr(10))} lines, '
                    f'{plans[max(plans)].duration:.2f} s)')
    if part_run:
        what.append(f'part {part_run["file"]} ({part_run["text"].count(chr(10))} lines, '
                    f'{part_run["plan"].duration:.2f} s)')
    print(f'[demo] {"lockstep (deterministic)" if sim else "real time"}; {"; then ".join(what)}; '
          f'runs: {", ".join(RUN_LABEL[r] for r in all_runs)}; friction {friction}'
          f'{"; plant: " + args.true_machine if args.true_machine else ""}; '
          f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")} '
          f'({os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"].lower()}); results in {out}', flush=True)

    _check_no_other_graph(contract, ns)
    procs = ProcessGroup(out / 'logs')
    wall0 = time.monotonic()
    seq = None
    try:
        composed = []                          # --composed: the nodes' arguments, one process

        def start(exe, ros_args, **kw):        # --exec-prefix: on another host
            if getattr(args, 'composed', False) and exe != 'record':
                composed.extend(['--node', exe, '--ros-args', *ros_args, '--'])
                return None
            return procs.start(exe, ros_args, wrapper=getattr(args, 'wrappers', {}).get(exe, ()),
                               **kw)
        servo = {'control_period': period}     # plant, ik and feedforward
        if not sim and args.priority > 0:       # the servo loop's processes at SCHED_FIFO
            servo['realtime_priority'] = args.priority
        true_machine = {'machine_file': str(Path(args.true_machine).resolve())} \
            if args.true_machine else {}
        start('plant_node', _node_args('plant_node', False, {
            'mode': 'lockstep' if sim else 'realtime', 'friction': friction != 'off', **servo,
            **true_machine, **(node_cfg.get('plant_node') or {})}, ns))
        # lockstep: ik_node ticks on the demo's relay of /clock (the gate)
        ik_remaps = {contract.name('clock'): CLOCK_RELAY} if sim else {}
        # where ik_node starts: lockstep, at home, where the plant starts and the
        # offline plan begins (deterministic); real time, at the machine's pose
        ik_start = {'start_from': 'start_pose' if sim else 'estimate'}
        start('ik_node', _node_args('ik_node', sim, {**servo, **ik_start, **ik_cfg}, ns,
                                    ik_remaps))
        fk_prio = {'realtime_priority': args.priority - 1} if not sim and args.priority > 1 else {}
        start('fk_node', _node_args('fk_node', sim, {**fk_prio, **(node_cfg.get('fk_node')
                                                                   or {})}, ns))
        # lockstep: every cycle's terms for Fig. 8 (real time keeps the shipped
        # every 10th: six messages a cycle less for the nodes and the recorder)
        ff_rt = {'terms_decimation': 1} if sim else {}
        start('feedforward_node', _node_args('feedforward_node', sim, {
            'enable_friction': friction == 'compensated', **servo, **ff_rt,
            **(node_cfg.get('feedforward_node') or {})}, ns))
        if composed:
            procs.start('composed', [], args=composed)
        ready_path = out / 'logs' / 'record.ready'
        rec_args = ['-o', str(mcap_path), '--stats', str(stats_path), '--all', '-q',
                    '--ready-file', str(ready_path), '--require',
                    # every topic with a publisher in this mode (no /clock in real time)
                    *[k for k in contract.topics
                      if k not in ('pose_target', 'feed_override') and (sim or k != 'clock')]]
        start('record', ['-p', f'use_sim_time:={_fmt_param(sim)}'] +
              (['-r', f'__ns:={ns}'] if ns else []), args=rec_args)
        demo_argv = [full[0], '--ros-args'] + (['-r', f'__ns:={ns}'] if ns else [])
        holder = {}

        def make_node():
            holder['dn'] = DemoNode(contract, model, sim, period)
            return holder['dn'].node
        with _ros.ToolContext('demo', demo_argv, node_factory=make_node) as t:
            dn = holder['dn']
            if not sim and args.priority > 0:
                from ..process import set_realtime_priority
                refused = set_realtime_priority(args.priority)
                if refused:
                    print(f'[demo] {refused}', file=sys.stderr, flush=True)
            seq = Sequencer(t, dn, procs, circle, timeouts, progress=not args.quiet,
                            circle_line=circle_line_no, friction=friction == 'compensated')
            _wait_graph(seq, dn, contract, timeouts['startup'])
            # real time: ik_node waits for the machine's pose before its first setpoint
            seq.wait(lambda: dn.statuses and dn.statuses[-1].state != 'waiting',
                     "ik_node to start at the machine's pose", timeouts['startup'])
            seq.wait(ready_path.exists, 'the recorder to match every publisher', timeouts['startup'])
            # the recorder sees its readers matched; each writer in the other
            # processes matches them in its own discovery time: give that a
            # moment with the loop still held (nothing is published meanwhile)
            t.spin_for(0.5)
            print(f'[demo] graph up in {time.monotonic() - wall0:.1f} s: plant_node, ik_node, '
                  f'fk_node, feedforward_node{" (one process)" if composed else ""}, record',
                  flush=True)
            dn.release()                                    # the loop starts
            recovered = 0 if sim else seq.recover_following_error()
            dwell = float(settings.get('dwell', 0.1))
            current = (True, True)
            for run in all_runs:
                seq.run = run
                want = RUN_SETTINGS[run]
                if want != current:
                    seq.phase = 'switch'
                    seq.barrier(lambda: seq.set_run(*want))
                    seq.note(f'{RUN_LABEL[run]}: feedforward {"on" if want[0] else "off"}, '
                             f'{"jerk-limited" if want[1] else "trapezoidal"} feed profile')
                    current = want
                if run == 'part':
                    seq.note(f'part: {part_run["file"]}')
                    seq.run_program(part_run['text'], part_run['plan'], period)
                else:
                    seq.run_program(text, plans[want[1]], period, circle_line_no)
                seq.dwell(dwell)
                if not args.quiet:
                    seq.print_progress(final=True)
                seq.note(f'{RUN_LABEL[run]}: done')
            # pause the loop for good, let the plant report its final counts
            seq.phase = 'finish'
            dn.gate = True
            if sim:
                seq.wait(lambda: dn.paused_tick is not None, 'the loop to pause', 30.0)
            t_fin = time.monotonic()
            seq.wait(lambda: 'plant_node' in dn.diag and dn.diag['plant_node'][3] > t_fin + 0.1,
                     'the final plant diagnostics', 10.0)
            plant_diag = dict(dn.diag['plant_node'][2])
            ff_diag = dict(dn.diag.get('feedforward_node', (0, '', {}, 0))[2])
            tick_wall = np.array(dn.tick_wall, dtype=float).reshape(-1, 2)
            phases = list(seq.phases)
            if part_run:
                # what ik_node reported of the part on motion_status: (fraction, feed, override)
                pid = seq.programs.get('part')
                part_run['reported'] = [
                    tuple(_float(st.values.get(k)) for k in ('fraction', 'feed', 'override'))
                    for st in dn.statuses
                    if st.values.get('program') == pid and st.state == 'running']
            # the recorder first (it drains and closes the file), then the nodes
            rec = next(c for c in procs.children if c.name == 'record')
            procs.stop(rec, timeout=20.0)
            if rec.returncode not in (0, None):
                raise DemoError(f'record exited with {rec.returncode}:\n{rec.tail()}')
        codes = procs.stop_all()
    except ChildDied as e:
        procs.stop_all()
        raise DemoError(str(e)) from None
    except BaseException:
        procs.stop_all()
        raise
    wall = time.monotonic() - wall0
    print(f'[demo] graph stopped ({", ".join(f"{k} {v}" for k, v in codes.items())}); '
          f'{wall:.0f} s; analysing {mcap_path.name}', flush=True)
    from . import _report
    summary = _report.analyse(
        mcap_path=mcap_path, stats_path=stats_path, contract=contract, model=model,
        circle=circle, phases=phases, runs=all_runs, sim=sim, period=period, friction=friction,
        tick_wall=tick_wall, plant_diag=plant_diag, ff_diag=ff_diag, wall=wall,
        settings=settings, fraction=fraction, circles=circles, plans=plans,
        true_machine=args.true_machine, program=args.program, part=part_run)
    files = _report.write_outputs(summary, out, plots=not args.no_plots)
    print(_report.table(summary))
    print(f'[demo] wrote {", ".join(files)} in {out}')
    if summary['feedforward_rejected'].get('setpoint_cartesian.SETPOINT_JUMP'):
        print('[demo] FAILED: the controller refused setpoint jumps and held the machine '
              '(the real-time loop stalled)', file=sys.stderr)
        return 1
    trips = int(float(summary['feedforward_final'].get('following_error_trips') or 0))
    if trips > recovered:
        print(f'[demo] FAILED: feedforward_node tripped on following error {trips} time(s) and '
              f'stopped the machine (fault {summary["feedforward_final"].get("fault") or "reset"}; '
              f'largest error {summary["feedforward_final"].get("following_error_max_m")} m)',
              file=sys.stderr)
        return 1
    return 0


def _check_no_other_graph(contract, ns, listen: float = 1.5):
    """Refuse to start beside another graph publishing this package's topics in
    the same ROS domain and namespace (their messages would mix with ours).
    """
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, args=[])
    try:
        node = rclpy.create_node('demo_probe', context=ctx, namespace=ns or '/')
        names = [contract.name(k) for k in ('strut_feedback', 'motor_voltages', 'clock',
                                            'setpoint_cartesian', 'pose_estimate')]
        t_end = time.monotonic() + listen
        found = []
        while time.monotonic() < t_end and not found:
            time.sleep(0.1)
            found = [n for n in names if node.count_publishers(n) > 0]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    if found:
        raise DemoError(f'another graph already publishes {", ".join(found)} on ROS_DOMAIN_ID='
                        f'{os.environ.get("ROS_DOMAIN_ID", "0")}: stop it, or run the demo in '
                        f'another domain (ROS_DOMAIN_ID=<n> make demo) or --namespace')


def _wait_graph(seq: Sequencer, dn: DemoNode, contract, timeout: float):
    """Every node and the recorder discovered (no fixed sleeps)."""
    node = dn.node
    ns = node.get_namespace().rstrip('/')

    def full(name):
        return name if name.startswith('/') else f'{ns}/{name}'
    pubs = {'plant_node': contract.name('strut_feedback'), 'fk_node': contract.name('pose_estimate'),
            'feedforward_node': contract.name('motor_voltages'),
            'ik_node': contract.name('setpoint_cartesian')}
    if dn.sim:
        pubs['plant_node (clock)'] = contract.name('clock')
    from .record import contract_topics
    recorded = [full(n) for n, _t, _k in contract_topics(contract)]

    def ready():
        for name in pubs.values():
            if node.count_publishers(name) < 1:
                return False
        if dn.pub_program.get_subscription_count() < 1:                      # ik_node
            return False
        if dn.sim and dn.pub_clock.get_subscription_count() < 1:             # ik_node's clock
            return False
        for topic in recorded:
            if not any(i.node_name == 'record' for i in node.get_subscriptions_info_by_topic(topic)):
                return False
        return True
    seq.wait(ready, 'the nodes and the recorder to be discovered', timeout)


if __name__ == '__main__':
    sys.exit(main())
