"""The main-job demo: the paper's hexapod machines its tilted circle under
computed-torque control, through the real ROS graph.

    make demo                                   # = scripts/setup.sh + python -m hexapod_control.tools.demo
    python -m hexapod_control.tools.demo --circle-fraction 0.25 --out /tmp/quick
    python -m hexapod_control.tools.demo --realtime   # wall-clock plant instead of lockstep

What runs.  plant_node, ik_node, fk_node and feedforward_node are started
as separate processes from the installed executables (what ``ros2 run
hexapod_control <exe>`` executes), with config/<node>.yaml, plus the
``record`` tool writing every topic to MCAP.  Deterministic by default: the
plant runs in lockstep (one control period per voltage command, publishing
/clock; the other nodes use sim time and feedforward_node pairs setpoint and
feedback by stamp), so the simulated time runs as fast as the loop does.

The job, twice: home → approach → the circle (radius 0.40 m, 30° tilt,
12 m/min, trapezoidal speed profile, horizontal platform) → home; first with
the computed-torque feedforward, then feedback only (every ``enable_<term>``
parameter of feedforward_node set false through its parameter service).

How the circle gets into the loop.  ik_node plans point-to-point moves from
pose targets and has no path mode.  Streaming the circle as dense targets
would replan every point, so the demo takes the role of the path
interpolator for the circle: ik_node is started with its three setpoint
outputs remapped under ``ik/``, and the demo's node publishes the contract's
``setpoint/*`` topics — relaying ik_node's stream (home, approach) or, for
the circle, sampling ``trajectory.circle_path`` on every /clock tick and
computing the strut setpoints with the same kinematics calls as ik_node.
Phase changes happen at a barrier: the demo withholds the setpoint of the
current tick (the lockstep loop waits), switches, and releases, so every run
is the same tick for tick.  After a partial circle (``--circle-fraction``)
ik_node's own setpoint is brought to the arc's end by targets while the demo
holds the machine there (ik_node does not read the feedback), then the
relay resumes.

Output (``--out``, default results/demo): summary.json, the summary table on
stdout, path.png (path and contour error along the circle for both runs),
fig8_feedforward_terms.png, fig10_friction.png, voltages_currents.png,
demo.mcap (every topic; rosbag2, Foxglove and rosbags read it) and logs/.
Exit status: 0 success, 1 failure (a node died, a phase timed out, a target
was refused, the controller held the machine: a setpoint jump or a
following-error trip), 2 usage, 130 interrupted — every started process is
stopped in all cases.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import _ros
from .graph import format_param as _fmt_param
from .. import cdr
from ..model import share_file

__all__ = ['main', 'load_settings', 'DemoNode', 'DemoError']

SETPOINT_KEYS = ('setpoint_pose', 'setpoint_struts', 'setpoint_cartesian')   # cartesian last
IK_PREFIX = 'ik'
RUN_LABEL = {'feedforward': 'feedforward', 'feedback_only': 'feedback only'}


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
    from ..trajectory import circle_path
    c = settings['circle']
    return circle_path(center=tuple(float(x) for x in c['center']), radius=float(c['radius']),
                       tilt=math.radians(float(c['tilt_deg'])), feed=float(c['feed']),
                       accel=float(c['accel']),
                       orientation=tuple(math.radians(float(a)) for a in c['orientation_deg']),
                       start_angle=math.radians(float(c.get('start_angle_deg', 0.0))),
                       turns=float(c.get('turns', 1.0)) * fraction)


# --------------------------------------------------------------------- node

class DemoNode:
    """The demo's rclpy node: setpoint relay / circle interpolator, barrier,
    phase bookkeeping, live figures for the progress line."""

    def __init__(self, contract, model, sim: bool, period: float):
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        self.node = node = Node('demo', parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, sim)])
        self.c = c = contract
        self.model = model
        self.sim = sim
        self.period = period
        self.period_ns = int(round(period * 1e9))
        self.pubs = {k: node.create_publisher(c.msg_type(k), c.name(k), c.qos(k))
                     for k in SETPOINT_KEYS}
        for k in SETPOINT_KEYS:
            node.create_subscription(c.msg_type(k), f'{IK_PREFIX}/{c.name(k)}',
                                     lambda raw, k=k: self.on_ik(k, raw), c.qos(k), raw=True)
        self.pub_target = node.create_publisher(c.msg_type('pose_target'), c.name('pose_target'),
                                                c.qos('pose_target'))
        self.mode = 'relay'
        self.gate = True                  # closed until the graph (and recorder) are ready
        self.held = {}
        self.paused_tick = None
        self.t_ns = None                  # newest tick (sim time, or wall time in real time)
        self.ticks = 0
        self.tick_wall = []               # (tick time [ns], monotonic [s]) of every new tick
        self.path = None
        self.path_t0 = None
        self.path_last = None             # (t, msgs)
        self.path_block = None
        self.path_k_end = None            # tick of the path's end (its end pose at rest)
        self.path_k_done = None           # last path tick published
        self.last_out = {}                # key -> newest stamp published (relay or path)
        self.hold_msgs = None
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
            node.create_subscription(c.msg_type('clock'), c.name('clock'), self.on_clock,
                                     c.qos('clock'), raw=True)
        else:
            node.create_timer(period, self.on_timer)

    # ------------------------------------------------------------ inputs
    def on_ik(self, key, raw):
        raw = bytes(raw)
        if self.mode == 'relay' and not self.gate:
            self._publish(key, raw, cdr.header_stamp_ns(raw))
            return
        self.held[key] = raw
        if key == 'setpoint_cartesian' and self.mode == 'relay' and self.gate:
            self.paused_tick = cdr.header_stamp_ns(raw)

    def on_clock(self, raw):
        t = cdr.header_stamp_ns(bytes(raw))
        if t != self.t_ns:
            self.t_ns = t
            self.ticks += 1
            self.tick_wall.append((t, time.monotonic()))
        if self.mode != 'path':
            return
        if self.gate:
            self.paused_tick = t
            return
        self.publish_path(t)

    def on_timer(self):                    # real time: the demo's own servo tick
        t = self.node.get_clock().now().nanoseconds
        self.t_ns = t
        self.ticks += 1
        self.tick_wall.append((t, time.monotonic()))
        if self.mode == 'path':
            # the path at the wall-clock time (the machine moves on while this
            # process is late; feedforward_node's step bound follows the stamp gap)
            self.publish_path(t)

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
        """q (6,) of the newest plant/true_pose (None before the first)."""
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
        """Open the gate and send the setpoint of the paused tick."""
        self.gate = False
        t = self.paused_tick
        self.paused_tick = None
        if self.mode == 'relay':
            held, self.held = self.held, {}
            for k in SETPOINT_KEYS:
                if k in held:
                    self._publish(k, held[k], cdr.header_stamp_ns(held[k]))
        elif t is not None:
            self.publish_path(t)

    def start_path(self, path, t0_ns):
        self.path = path
        self.path_t0 = t0_ns
        self.path_last = None
        self.path_block = None
        self.path_k_end = int(math.ceil(path.duration / self.period))
        self.path_k_done = None
        self.mode = 'path'

    def path_elapsed(self) -> float:
        if self.path is None or self.t_ns is None:
            return 0.0
        return (self.t_ns - self.path_t0) * 1e-9

    def path_finished(self) -> bool:
        """The last setpoint of the path (its end pose at rest) was published."""
        if self.path is None or self.path_k_done is None:
            return False
        return self.path_k_done >= self.path_k_end

    def publish_path(self, t_ns: int):
        """Setpoints of the path at time t_ns (on the period grid)."""
        from .. import conversions as cv
        from .. import kinematics as kin
        if self.path_last is not None and self.path_last[0] == t_ns:
            msgs = self.path_last[1]
        else:
            k = max(0, int(round((t_ns - self.path_t0) / self.period_ns)))
            T = self.period
            k_end = self.path_k_end
            k = min(k, k_end)                     # after the end: the end pose at rest
            self.path_k_done = k
            b = self.path_block
            if b is None or not b[0] <= k < b[0] + len(b[1]):
                ks = np.minimum(k + np.arange(128), k_end)
                q, qd, qdd = self.path.sample(ks * T)         # as ik_node: one vectorised call
                m = self.model
                b = (k, q, qd, qdd, kin.strut_lengths(m, q), kin.strut_rates(m, q, qd),
                     kin.strut_accelerations(m, q, qd, qdd))
                self.path_block = b
            j = k - b[0]
            q, qd, qdd, l, ld, ldd = (a[j] for a in b[1:])
            frame = self.c.frame('setpoint_cartesian')
            msgs = {'setpoint_pose': cv.pose_stamped_to_msg(q, t_ns, frame),
                    'setpoint_struts': cv.trajectory_to_msg(self.c.joints('setpoint_struts'),
                                                            l, ld, ldd, t_ns),
                    'setpoint_cartesian': cv.trajectory_to_msg(self.c.joints('setpoint_cartesian'),
                                                               q, qd, qdd, t_ns, frame)}
            self.path_last = (t_ns, msgs)
        for k in SETPOINT_KEYS:
            self._publish(k, msgs[k], t_ns)

    def _publish(self, key, msg, stamp_ns: int):
        """Publish unless older than what this topic already carried: in real
        time ik_node's and the demo's ticks interleave, and at a switch between
        relay and interpolator the first of the other source may be stamped
        before the last one sent (feedforward_node would refuse it)."""
        if stamp_ns < self.last_out.get(key, -1):
            return
        self.last_out[key] = stamp_ns
        self.pubs[key].publish(msg)

    def send_target(self, q):
        from .. import conversions as cv
        stamp = self.node.get_clock().now().nanoseconds
        msg = cv.pose_stamped_to_msg(q, stamp, self.c.frame('pose_target'))
        self.pub_target.publish(msg)
        return stamp


# ---------------------------------------------------------------- sequencer

class Sequencer:
    """Runs the phases in the main thread, spinning the demo node meanwhile."""

    def __init__(self, tool: _ros.ToolContext, dn: DemoNode, procs, circle, timeouts: dict,
                 progress: bool = True, friction: bool = False):
        self.t = tool
        self.friction = friction            # the plant simulates it: the feedforward compensates it
        self.dn = dn
        self.procs = procs
        self.circle = circle
        self.timeouts = timeouts
        self.progress = progress
        self.phases = []
        self.run = ''
        self.phase = 'start-up'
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
        line = f'[demo] {RUN_LABEL.get(self.run, self.run):<14} {self.phase:<9} t = {t:8.3f} s'
        p = dn.true_position()
        if p is not None and self.phase == 'circle':
            from ._analysis import circle_distance
            e = float(circle_distance(p, self.circle.center, self.circle.normal, self.circle.radius))
            line += f'  contour error {e * 1e6:9.2f} µm  ({100 * min(1, dn.path_elapsed() / self.circle.duration):3.0f} %)'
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
        """Pause the loop at a tick, run ``action()``, release it."""
        dn = self.dn
        dn.gate = True
        if dn.sim:
            self.wait(lambda: dn.paused_tick is not None, 'the loop to pause', 30.0)
        else:
            dn.paused_tick = None
        if action is not None:
            action()
        dn.release()

    def _status_for(self, stamp, states, since):
        for st in self.dn.statuses[since:]:
            if st.is_for(stamp) and st.state in states:
                return st
        return None

    def move(self, q, phase, record=True):
        """A pose target for ik_node; returns when its motion is done."""
        dn = self.dn
        self.phase = phase
        box = {}

        def send():
            since = len(dn.statuses)
            stamp = dn.send_target(q)
            self.wait(lambda: self._status_for(stamp, ('moving', 'queued', 'done', 'rejected'),
                                               since) is not None,
                      f'ik_node to accept the {phase} target', 30.0)
            st = self._status_for(stamp, ('moving', 'queued', 'done', 'rejected'), since)
            if st.state == 'rejected':
                raise DemoError(f'ik_node rejected the {phase} target {np.round(q, 4).tolist()}: '
                                f'{st.reason}: {st.message}')
            box.update(stamp=stamp, since=since, t0=dn.paused_tick if dn.sim else dn.t_ns,
                       w0=time.monotonic())
        if dn.sim:
            self.barrier(send)
        else:
            send()
        stamp = box['stamp']
        self.wait(lambda: self._status_for(stamp, ('done',), box['since']) is not None,
                  f'the {phase} move to finish', self.timeouts['phase'])
        if record:
            self._record(phase, box['t0'], box['w0'])

    def recover_following_error(self):
        """Real time, a plant that coasts at zero voltage from its start until
        the loop starts (plant_node ``hold_until_commanded: false``; by default
        it stands on its brakes): the platform sags while the graph comes up
        (seconds), and beyond following_error_limit feedforward_node trips at
        its first cycle and holds the machine where it is.  Then the operator's procedure
        (README, Safety): the setpoint to the machine (a target at its pose —
        the true pose here, the estimate on a machine), then reset_fault.
        Returns the number of trips recovered (0 or 1)."""
        dn = self.dn
        t0 = time.monotonic()
        self.wait(lambda: dn.diag.get('feedforward_node', (0, '', {}, 0))[3] > t0 + 0.2,
                  'feedforward_node diagnostics after the start', 10.0)
        if dn.diag['feedforward_node'][2].get('fault') != 'FOLLOWING_ERROR_HOLD':
            return 0
        q = dn.true_pose()
        self.note(f'start-up: {dn.diag["feedforward_node"][1].split(";")[0]} (the plant sagged '
                  f'while the graph came up); setpoint to the machine, then reset')
        self.move(q, 'recover', record=False)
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

    def _record(self, phase, t0, w0):
        self.phases.append({'run': self.run, 'phase': phase, 't0_ns': int(t0),
                            't1_ns': int(self.dn.t_ns), 'wall_s': time.monotonic() - w0})

    def dwell(self, seconds):
        if seconds <= 0:
            return
        dn = self.dn
        t_end = dn.t_ns + int(seconds * 1e9)
        self.wait(lambda: dn.t_ns >= t_end, 'the dwell', self.timeouts['phase'])

    def run_circle(self, ik_hold_q):
        """The circle through the demo's interpolator.

        ik_node keeps holding where the circle starts; after a partial circle
        its (virtual, unconnected) setpoint is brought to the arc's end by
        targets sent while the circle runs, in steps it accepts (its step
        bound), so the relay can resume there."""
        dn = self.dn
        self.phase = 'circle'
        box = {}

        def switch():
            t0 = dn.paused_tick if dn.sim else dn.t_ns
            dn.start_path(self.circle, t0)
            box.update(t0=t0, w0=time.monotonic())
        if dn.sim:
            self.barrier(switch)
        else:
            dn.gate = True
            switch()
            dn.gate = False
        end_q = self.circle.sample(self.circle.duration)[0]
        gap = float(np.linalg.norm(end_q[:3] - ik_hold_q[:3]))
        n = max(1, int(math.ceil(gap / 0.45))) if gap > 1e-9 else 0
        steps = [ik_hold_q + (end_q - ik_hold_q) * (j / n) for j in range(1, n + 1)]
        sync = {'sent': None}

        def resync_done():
            """Send the next step once the previous one is done; True when all are."""
            if sync['sent'] is not None:
                stamp, since = sync['sent']
                st = self._status_for(stamp, ('done', 'rejected'), since)
                if st is None:
                    return False
                if st.state == 'rejected':
                    raise DemoError(f'ik_node refused the re-synchronisation target: {st.reason}: '
                                    f'{st.message}')
                sync['sent'] = None
            if steps:
                since = len(dn.statuses)
                sync['sent'] = (dn.send_target(steps.pop(0)), since)
                return False
            return True
        self.wait(lambda: resync_done() and dn.path_finished(), 'the circle to finish',
                  self.timeouts['phase'])
        self._record('circle', box['t0'], box['w0'])

        def back_to_relay():
            dn.mode = 'relay'
            dn.path = None
        if dn.sim:
            self.barrier(back_to_relay)
        else:
            back_to_relay()
        return end_q

    def set_feedforward(self, enabled: bool):
        """All enable_<term> parameters of feedforward_node (its parameter service);
        enable_friction on only with the plant's friction."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        from ..dynamics import TERM_KEYS
        node = self.dn.node
        cli = node.create_client(SetParameters, 'feedforward_node/set_parameters')
        try:
            self.wait(cli.service_is_ready, 'the feedforward_node parameter service', 30.0)
            req = SetParameters.Request()
            req.parameters = [Parameter(f'enable_{t}', Parameter.Type.BOOL,
                                        enabled and (t != 'friction' or self.friction)
                                        ).to_parameter_msg() for t in TERM_KEYS]
            fut = cli.call_async(req)
            self.wait(fut.done, 'feedforward_node to set its parameters', 30.0)
            bad = [r.reason for r in fut.result().results if not r.successful]
            if bad:
                raise DemoError(f'feedforward_node refused enable_*:={enabled}: {bad}')
        finally:
            node.destroy_client(cli)


# ---------------------------------------------------------------- the demo

def _ensure_installed(no_setup: bool) -> None:
    from ._procs import executable
    exes = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')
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
        prog='demo', description='The paper\'s hexapod machines its tilted circle under '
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
                        'the demo\'s interpolator; fk_node one less; default 0: normal '
                        'scheduling).  The recorder stays at normal priority: on a machine the '
                        'loop nearly fills, it starves (here the FIFO writers then spun in the '
                        'kernel: use it only with cores to spare)')
    p.add_argument('--friction', action='store_true', default=None,
                   help='simulate and compensate the joint friction (slow: ~10x per step)')
    p.add_argument('--runs', default=None,
                   help='comma-separated subset of feedforward,feedback_only (default: both)')
    p.add_argument('--namespace', default=None, help='ROS namespace of the demo graph')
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
    if not (0 < fraction <= 1.0):
        print('demo: --circle-fraction must be in (0, 1]', file=sys.stderr)
        return _ros.EXIT_USAGE
    runs = (args.runs.split(',') if args.runs else list(settings.get('runs') or RUN_LABEL))
    bad = [r for r in runs if r not in RUN_LABEL]
    if bad:
        print(f'demo: unknown run(s) {bad}; known: {list(RUN_LABEL)}', file=sys.stderr)
        return _ros.EXIT_USAGE
    friction = bool(settings.get('friction', False)) if args.friction is None else True
    out = Path(args.out) if args.out else Path(os.environ.get('HEXAPOD_CONTROL_ROOT',
                                                              os.getcwd())) / 'results' / 'demo'
    # the demo's graph stays on this machine unless the user chose otherwise
    # (a second demo elsewhere on the LAN in the same domain would cross-talk)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        return _run(args, full, settings, fraction, runs, friction, out)
    except Interrupted:
        print('\n[demo] interrupted: every process was stopped', file=sys.stderr)
        return _ros.EXIT_INTERRUPTED
    except DemoError as e:
        print(f'\n[demo] FAILED: {e}', file=sys.stderr)
        return 1


def _run(args, full, settings, fraction, runs, friction, out: Path) -> int:
    from ..contract import load_contract
    from ..model import load_model
    from ._procs import ChildDied, ProcessGroup
    _ensure_installed(args.no_setup)
    contract = load_contract()
    model = load_model()
    circle = _circle_from(settings, fraction)
    sim = not args.realtime
    period = 1.0 / args.rate
    timeouts = {'startup': 60.0, 'phase': 900.0, **(settings.get('timeouts') or {})}
    # a results folder of our own files only
    out.mkdir(parents=True, exist_ok=True)
    for name in ('summary.json', 'demo.mcap', 'record_stats.json', 'path.png',
                 'fig8_feedforward_terms.png', 'fig10_friction.png', 'voltages_currents.png'):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / 'logs', ignore_errors=True)
    mcap_path = out / 'demo.mcap'
    stats_path = out / 'record_stats.json'
    ns = args.namespace
    node_cfg = settings.get('nodes') or {}
    print(f'[demo] {"lockstep (deterministic)" if sim else "real time"}; circle r = '
          f'{circle.radius} m, tilt {math.degrees(circle.tilt):.0f}°, {circle.feed * 60:g} m/min, '
          f'{circle.turns:g} turn(s), {circle.duration:.2f} s; runs: '
          f'{", ".join(RUN_LABEL[r] for r in runs)}; friction {"on" if friction else "off"}; '
          f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")} '
          f'({os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"].lower()}); results in {out}', flush=True)

    _check_no_other_graph(contract, ns)
    procs = ProcessGroup(out / 'logs')
    wall0 = time.monotonic()
    seq = None
    try:
        ik_remaps = {contract.name(k): f'{IK_PREFIX}/{contract.name(k)}' for k in SETPOINT_KEYS}
        servo = {'control_period': period}     # plant, ik and feedforward
        if not sim and args.priority > 0:       # the servo loop's processes at SCHED_FIFO
            servo['realtime_priority'] = args.priority
        procs.start('plant_node', _node_args('plant_node', False, {
            'mode': 'lockstep' if sim else 'realtime', 'friction': friction, **servo,
            **(node_cfg.get('plant_node') or {})}, ns))
        procs.start('ik_node', _node_args('ik_node', sim, {**servo, **(node_cfg.get('ik_node') or {})},
                                          ns, ik_remaps))
        fk_prio = {'realtime_priority': args.priority - 1} if not sim and args.priority > 1 else {}
        procs.start('fk_node', _node_args('fk_node', sim, {**fk_prio, **(node_cfg.get('fk_node')
                                                                         or {})}, ns))
        # real time: the per-term topics every 10th cycle (six messages a cycle
        # less for the nodes and the recorder on a loaded machine)
        ff_rt = {} if sim else {'terms_decimation': 10}
        procs.start('feedforward_node', _node_args('feedforward_node', sim, {
            'enable_friction': friction, **servo, **ff_rt, **(node_cfg.get('feedforward_node') or {})},
            ns))
        ready_path = out / 'logs' / 'record.ready'
        rec_args = ['-o', str(mcap_path), '--stats', str(stats_path), '--all', '-q',
                    '--ready-file', str(ready_path), '--require',
                    # every topic with a publisher in this mode (no /clock in real time)
                    *[k for k in contract.topics if k != 'pose_target' and (sim or k != 'clock')]]
        procs.start('record', ['-p', f'use_sim_time:={_fmt_param(sim)}'] +
                    (['-r', f'__ns:={ns}'] if ns else []), args=rec_args)
        demo_argv = [full[0], '--ros-args'] + (['-r', f'__ns:={ns}'] if ns else [])
        holder = {}

        def make_node():
            holder['dn'] = DemoNode(contract, model, sim, period)
            return holder['dn'].node
        with _ros.ToolContext('demo', demo_argv, node_factory=make_node) as t:
            dn = holder['dn']
            if not sim and args.priority > 0:   # the demo interpolates the circle: in the loop
                from ..nodes.common import set_realtime_priority
                refused = set_realtime_priority(args.priority)
                if refused:
                    print(f'[demo] {refused}', file=sys.stderr, flush=True)
            seq = Sequencer(t, dn, procs, circle, timeouts, progress=not args.quiet,
                            friction=friction)
            _wait_graph(seq, dn, contract, timeouts['startup'])
            seq.wait(ready_path.exists, 'the recorder to match every publisher', timeouts['startup'])
            # the recorder sees its readers matched; each writer in the other
            # processes matches them in its own discovery time: give that a
            # moment with the loop still held (nothing is published meanwhile)
            t.spin_for(0.5)
            print(f'[demo] graph up in {time.monotonic() - wall0:.1f} s: plant_node, ik_node, '
                  f'fk_node, feedforward_node, record', flush=True)
            dn.release()                                    # the loop starts
            recovered = 0 if sim else seq.recover_following_error()
            home = np.asarray(model.home_pose, dtype=float)
            start_q = circle.sample(0.0)[0]
            dwell = float(settings.get('dwell', 0.1))
            for run in runs:
                seq.run = run
                if run == 'feedback_only':
                    seq.phase = 'switch'
                    seq.barrier(lambda: seq.set_feedforward(False))
                    seq.note('feedforward terms disabled (feedforward_node enable_*:=false)')
                elif run == 'feedforward' and runs.index(run) > 0:
                    seq.barrier(lambda: seq.set_feedforward(True))
                seq.move(start_q, 'approach')
                seq.dwell(dwell)
                seq.run_circle(start_q)
                seq.dwell(dwell)
                seq.move(home, 'home')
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
        circle=circle, phases=phases, runs=runs, sim=sim, period=period, friction=friction,
        tick_wall=tick_wall, plant_diag=plant_diag, ff_diag=ff_diag, wall=wall,
        settings=settings, fraction=fraction)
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
    the same ROS domain and namespace (their messages would mix with ours)."""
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
            'ik_node': f'{IK_PREFIX}/{contract.name("setpoint_cartesian")}'}
    if dn.sim:
        pubs['plant_node (clock)'] = contract.name('clock')
    from .record import contract_topics
    recorded = [full(n) for n, _t, _k in contract_topics(contract)]

    def ready():
        for name in pubs.values():
            if node.count_publishers(name) < 1:
                return False
        if dn.pubs['setpoint_cartesian'].get_subscription_count() < 2:      # ff + record
            return False
        if dn.pubs['setpoint_pose'].get_subscription_count() < 2:           # fk + record
            return False
        for topic in recorded:
            if not any(i.node_name == 'record' for i in node.get_subscriptions_info_by_topic(topic)):
                return False
        return True
    seq.wait(ready, 'the nodes and the recorder to be discovered', timeout)


if __name__ == '__main__':
    sys.exit(main())
