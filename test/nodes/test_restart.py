"""Crash and restart of each node, in real time (issue 15 §3).

The shipped real-time graph (hexapod_control.tools.graph: the params files,
250 Hz as in test_demo_realtime.py, so that the loop fits this shared
2-core host; the loop at SCHED_FIFO, as bench/ros_loop.py runs it) moves
the platform 150 mm along X at 0.2 m/s.  Mid-move, at
constant speed, one node is killed with SIGKILL (no clean stop: what a crash
or a power cut does) and started again with the same arguments.  Per case:

* ``ik_node`` — without setpoints feedforward_node sends no voltages: the
  plant's drive watchdog stops the struts on the brakes (COMMAND_TIMEOUT,
  latched).  The restarted ik_node starts at the measured pose (its first
  setpoint is the pose estimate, at rest): feedforward_node records no
  SETPOINT_JUMP.  ``ik_node-start_pose`` is the same with ``start_from:
  start_pose`` (the behaviour before): its first setpoint is home, a jump
  feedforward_node refuses — the check above can fail.
* ``feedforward_node`` — no voltages: the same drive watchdog stop.  The
  restarted feedforward_node comes up holding: the setpoint (the move's end)
  is beyond following_error_limit of the struts, its first cycle trips into
  the hold at the measured lengths, and the platform stays where it stood.
* ``fk_node`` — the loop does not need it (feedforward_node regulates the
  strut lengths): the move goes on to its end; the restarted fk_node
  re-converges (from the commanded pose) and estimates the true pose.
* ``plant_node`` — the drives power-cycled: the platform stands where it
  was (a real machine's spring-applied brakes hold it without power; the
  simulation has no memory, so the restart is told where it stood:
  ``initial_pose``, the one argument added).  It starts on its brakes;
  feedforward_node's feedback watchdog had cut the voltage and sent
  drive_enable false meanwhile.

Then the operator's procedure of docs/safety.md, the same for every case: a
pose_target at the pose_estimate (the setpoint back to the machine), then
``feedforward/reset_fault`` (clears a following-error trip, or sends
drive_enable true again for drives that stopped on their watchdog), and a
target is reached.  No process dies.

Bounds do not depend on the host's speed: the brakes engage within
command_timeout (plus a period) of the last command on the plant's clock,
which follows the wall clock, so the platform moves at most about
v · (command_timeout + 2 periods) after the kill at the speed v it had;
every wait is on a condition with a generous deadline.  Per case the
largest motion after the kill and the times to recover are printed (``-s``;
docs/safety.md has the table).
"""
from collections import deque
import time

import numpy as np
import pytest

from hexapod_control import conversions as cv
from hexapod_control.loader import load_model
from hexapod_control.tools import graph
from ros_helpers import diagnostic_values, Launcher, Probe, require_install

RATE = 250.0
PERIOD = 1.0 / RATE
MOVE = np.array([0.15, 0.0, 0.0, 0.0, 0.0, 0.0])        # m: 20 mm ramp, 110 mm at SPEED, 20 mm
KILL_AT = 0.075                                         # m along the move: mid-cruise
CASES = ('ik_node', 'ik_node-start_pose', 'feedforward_node', 'fk_node', 'plant_node')
LONG = 60.0                                             # s, a deadline no healthy host reaches
SPEED = 0.2                                             # m/s, ik_node's linear_speed
# On top of the shipped graph: the loop at SCHED_FIFO (as bench/ros_loop.py runs
# it), fk_node one below, so that it keeps its pace on a host whose cores other
# work fills (a lockstep loop elsewhere runs flat out); refused (no
# CAP_SYS_NICE), the nodes run normally and say so
PRIORITY = {'plant_node': 20, 'ik_node': 20, 'feedforward_node': 20, 'fk_node': 19}
TOLERANT = {exe: {'realtime_priority': prio} for exe, prio in PRIORITY.items()}


class Machine:
    """The real-time graph as processes, and a probe that records it."""

    def __init__(self, launcher: Launcher, probe: Probe):
        self.la = launcher
        self.probe = probe
        self.model = load_model()
        self.specs = {s.executable: s for s in graph.nodes('realtime', rate=RATE)}
        # the plant in one frozen step per period and no markers: a quarter of its
        # cost, so that the loop keeps its pace on this shared host
        for exe, extra in TOLERANT.items():
            self.specs[exe].parameters.update(extra)
        self.procs = {}
        # the streams the probe needs all along; the others from the restart on
        # (the probe, at normal priority, must keep up with what it records)
        self.true = probe.sub('true_pose', depth=5000)
        self.status = probe.sub('motion_status')
        probe.sub('diagnostics')
        for exe in self.specs:
            self.start(exe)

    def start(self, exe, extra=()):
        self.procs[exe] = self.la.start(exe, ros_args=[*self.specs[exe].ros_args(), *extra])
        return self.procs[exe]

    def logs(self):
        out = ''
        for n, p in self.procs.items():
            d, v = diagnostic_values(self.probe, n)
            out += f'\n--- {n}: {None if d is None else d.message}\n{v}\n{p.output()[-2500:]}'
        out += '\n--- motion_status: ' + '\n'.join(
            f'{t:.3f} {m.message} {cv.status_values(m)}' for t, m in list(self.status)[-6:])
        return out

    def wait(self, pred, what, timeout=LONG):
        try:
            return self.probe.wait_for(pred, timeout, what)
        except TimeoutError as e:
            pytest.fail(f'{e}{self.logs()}')

    # -- what the probe saw
    def true_samples(self, since_ns=None):
        """(stamp [ns], position (3,)) of every true pose (since a stamp)."""
        out = []
        for _, m in list(self.true):
            t = cv.header_stamp_ns(m)
            if since_ns is None or t > since_ns:
                p = m.pose.position
                out.append((t, np.array([p.x, p.y, p.z])))
        return out

    def position(self):
        p = self.true[-1][1].pose.position
        return np.array([p.x, p.y, p.z])

    def diag(self, node, pred, what, timeout=LONG):
        def ok():
            d, v = diagnostic_values(self.probe, node)
            return d if d is not None and pred(d, v) else None
        return self.wait(ok, what, timeout)

    def record_all(self):
        """From now on also the estimates, setpoints and voltages: best effort,
        a short queue (the probe must not fall behind, its replies neither).
        """
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        c = self.probe.contract
        self.light = []
        for key, attr in (('pose_estimate', 'est'), ('setpoint_cartesian', 'sp'),
                          ('motor_voltages', 'volts')):
            q = deque(maxlen=500)
            self.light.append(self.probe.node.create_subscription(
                c.msg_type(key), c.name(key), lambda m, q=q: q.append((time.monotonic(), m)), qos))
            setattr(self, attr, q)

    def stop_recording(self):
        for sub in self.light:
            self.probe.node.destroy_subscription(sub)
        self.light = []

    def caught_up(self, t_ns):
        """Wait until the probe holds true poses stamped after t_ns (it may lag)."""
        self.wait(lambda: self.true and cv.header_stamp_ns(self.true[-1][1]) > t_ns,
                  'the probe to catch up with the true poses')

    def estimate_after(self, t_mono):
        m = self.wait(lambda: next((m for t, m in reversed(self.est) if t > t_mono), None),
                      'a pose_estimate')
        return cv.pose_from_msg(m, 'world', reference=self.model.home_pose)

    # -- requests
    def target(self, q, what):
        """Publish a pose_target at q; wait until it is done; returns its stamp.
        Sent again (the same message) until ik_node reports on it: a killed
        node's reader stays matched until its lease expires, so a publisher
        that sees a subscriber may not yet see the restarted one.
        """
        pub = self.probe.wait_matched('pose_target', timeout=LONG)
        stamp = time.time_ns()
        msg = cv.pose_stamped_to_msg(q, stamp, 'world')
        key = f'{stamp * 1e-9:.9f}'

        def about_it():
            return [cv.status_values(m) for _, m in self.status
                    if cv.status_values(m).get('target_stamp') == key]
        end = time.monotonic() + LONG
        while not about_it() and time.monotonic() < end:
            pub.publish(msg)
            try:
                self.probe.wait_for(about_it, 2.0, 'a status')
            except TimeoutError:
                pass

        def done():
            return next((v for v in reversed(about_it()) if v['state'] in ('done', 'rejected')),
                        None)
        v = self.wait(done, f'the {what} target to be done')
        assert v['state'] == 'done', (what, v, self.logs())
        return stamp

    def reset_fault(self):
        """feedforward/reset_fault; asked again until answered (as target())."""
        from std_srvs.srv import Trigger
        c = self.probe.contract
        end = time.monotonic() + LONG
        while True:
            try:
                return self.probe.call(Trigger, c.service_name('reset_fault'),
                                       Trigger.Request(), timeout=5.0)
            except TimeoutError:
                if time.monotonic() > end:
                    raise

    def ready(self):
        """The graph up, ik_node started, the plant released by the first command."""
        self.wait(lambda: any(cv.status_values(m)['state'] == 'idle' for _, m in self.status),
                  'ik_node to start')
        # released, or already stopped again (a stall of the host before the
        # probe saw the release: check_running says so)
        self.diag('plant_node', lambda d, v: (v.get('brakes') == 'false' and
                                              int(v.get('commands', 0)) > 0) or
                  v.get('stop') not in (None, '', 'STARTUP'), 'the plant released by the first command')
        self.wait(lambda: len(self.true) > 10, 'true poses')
        self.probe.spin(1.0)
        self.check_running('after the start-up')

    def operator_procedure(self, q_est, home):
        """docs/safety.md's procedure: the setpoint to the machine (a target at
        its pose estimate q_est), ``feedforward/reset_fault``; the brakes
        released and the controller following again; then home (6,) reached.
        """
        self.stop_recording()
        self.target(q_est, 'pose_estimate')
        r = self.reset_fault()
        assert r.success, r.message
        self.diag('plant_node', lambda d, v: v.get('brakes') == 'false', 'the brakes released')
        self.diag('feedforward_node', lambda d, v: v.get('fault') == '' and cv.status_level(d) == 0,
                  'feedforward_node following again')
        self.target(home, 'home')
        self.wait(lambda: np.max(np.abs(self.position() - home[:3])) < 1e-4, 'the platform at home')

    def to_middle_of_move(self, home):
        """A target MOVE from ``home`` (6,); returns at the middle of the move by
        the wall clock (the probe's view of the platform may lag: the move
        starts at ik_node's next tick), _Stalled if the loop stopped meanwhile.
        """
        from hexapod_control.trajectory import LinearMove
        goal = home + MOVE
        pub = self.probe.wait_matched('pose_target', timeout=LONG)
        duration = LinearMove(home, goal, SPEED, 1.0, 0.5, 2.0).duration
        t_pub = time.monotonic()
        pub.publish(cv.pose_stamped_to_msg(goal, time.time_ns(), 'world'))

        def mid_move():
            self.check_running('during the move')
            return time.monotonic() - t_pub >= 0.5 * duration
        self.wait(mid_move, 'the middle of the move', 30.0)

    def check_alive(self):
        """Every node still runs and printed no traceback."""
        for n, p in self.procs.items():
            assert p.alive(), f'{n} died{self.logs()}'
            assert 'Traceback' not in p.output(), f'{n}{self.logs()}'

    def check_running(self, when):
        """_Stalled when the loop has stopped itself (a trip, the brakes)."""
        d, v = diagnostic_values(self.probe, 'feedforward_node')
        p, w = diagnostic_values(self.probe, 'plant_node')
        if v.get('fault') or w.get('brakes') != 'false':
            raise _Stalled(f'{when}: feedforward_node {v.get("fault") or "running"}, plant '
                           f'{w.get("stop") or "released"}, late plant cycles '
                           f'{w.get("late_cycles")}, plant step {w.get("step_time_mean_ms")} ms')


def _still_since(samples, tol=1e-9):
    """Stamp from which the positions stay within ``tol`` of the last one (None if never)."""
    if not samples:
        return None
    last = samples[-1][1]
    t = samples[-1][0]
    for s, p in reversed(samples):
        if np.max(np.abs(p - last)) > tol:
            break
        t = s
    return t


class _Stalled(Exception):
    """The loop stopped itself before the kill (a stall of the host tripped it)."""


ATTEMPTS = 3


@pytest.mark.parametrize('case', CASES)
def test_a_killed_node_restarted_leaves_a_safe_machine_and_the_operator_brings_it_back(case):
    """A stall of this shared host longer than a few periods is a real fault
    for a machine, and the controller stops it (a following-error trip, the
    drive watchdog) — as test_demo_realtime.py accepts, such a stop before
    the kill is not this test's subject: the case starts again on a fresh
    graph, at most ATTEMPTS times.  After the kill nothing is excused.
    """
    require_install(*graph.SIM_NODES)
    exe = case.split('-')[0]
    why = []
    for _ in range(ATTEMPTS):
        la = Launcher()
        probe = Probe('restart')
        try:
            _run_case(case, exe, Machine(la, probe))
            return
        except _Stalled as e:
            why.append(str(e))
        finally:
            probe.close()
            la.shutdown()
    pytest.skip(f'the host stalled the loop before the kill in {ATTEMPTS} attempts: {why}')


def _run_case(case, exe, m):
    model = m.model
    home = model.home_pose
    timeout = float(graph._file_param('plant_node', 'command_timeout'))
    m.ready()
    m.to_middle_of_move(home)

    # ---- the kill
    victim = m.procs[exe]
    victim.proc.kill()
    t_kill_ns, t_kill = time.time_ns(), time.monotonic()
    victim.wait(10)
    m.record_all()
    if exe == 'plant_node':
        m.probe.spin(1.0)                   # what it published before it died
    else:
        m.caught_up(t_kill_ns + int(0.5e9))
    before = [(t, p) for t, p in m.true_samples() if t <= t_kill_ns]
    p_kill = before[-1][1]                  # the last true pose before the kill
    s = [(t, p) for t, p in before if t >= before[-1][0] - int(10 * PERIOD * 1e9)]
    v_kill = float(np.linalg.norm(s[-1][1] - s[0][1]) / ((s[-1][0] - s[0][0]) * 1e-9))
    assert 0.5 * SPEED < v_kill < 1.5 * SPEED, v_kill       # at the cruise speed
    assert 0.2 * MOVE[0] < p_kill[0] - home[0] < 0.8 * MOVE[0], p_kill

    # ---- the machine after the kill, before the restart
    if exe in ('ik_node', 'feedforward_node'):
        # no voltages: the drive watchdog brakes (latched COMMAND_TIMEOUT), ERROR
        d = m.diag('plant_node', lambda d, v: v.get('stop') == 'COMMAND_TIMEOUT', 'the brakes')
        assert cv.status_level(d) == 2 and 'COMMAND_TIMEOUT_STOP' in d.message, d.message
        assert cv.status_values(d)['stop_category'] == '1'
        m.probe.spin(0.5)
        after = m.true_samples(t_kill_ns)
        t_still = _still_since(after)
        assert t_still is not None and after[-1][0] - t_still > 0.3e9, 'not standing still'
        brake_s = (t_still - t_kill_ns) * 1e-9
        assert brake_s < timeout + 3 * PERIOD + 0.2, brake_s      # the plant's clock: wall time
    elif exe == 'fk_node':
        # the loop does not need fk_node: the move ends at its goal
        m.wait(lambda: any(cv.status_values(x)['state'] == 'done' for _, x in m.status),
               'the move to end without fk_node')
        d, v = diagnostic_values(m.probe, 'plant_node')
        assert v.get('brakes') == 'false', d.message
        brake_s = None
    else:
        # no feedback: feedforward_node's watchdog, zero voltage, drive_enable false
        d = m.diag('feedforward_node', lambda d, v: 'no strut_feedback' in d.message,
                   'the feedback watchdog')
        assert cv.status_level(d) == 2 and cv.status_values(d)['drive_enable'] == 'false'
        brake_s = 0.0                        # powered off: the brakes hold at once
    dead = m.true_samples(t_kill_ns)
    motion_kill = max([float(np.linalg.norm(p - p_kill)) for _, p in dead] or [0.0])
    if exe in ('ik_node', 'feedforward_node'):
        # physics: at most the speed at the kill for command_timeout and two periods
        bound = 1.5 * v_kill * (timeout + 2 * PERIOD) + 1e-3
        assert motion_kill < bound, (motion_kill, bound)

    # ---- the restart, with the same arguments
    extra = []
    if exe == 'plant_node':                 # the machine stands where it stood
        last = max(m.true, key=lambda x: cv.header_stamp_ns(x[1]))[1]     # the newest stamp
        q_last = cv.pose_from_msg(last, 'world', reference=home)
        extra = ['-p', f'initial_pose:={graph.format_param(q_last.tolist())}']
    if case == 'ik_node-start_pose':
        extra = ['-p', 'start_from:=start_pose']
    rest = max(m.true_samples(), key=lambda x: x[0])[1]        # the newest stamp
    t_restart = time.monotonic()
    t_restart_ns = time.time_ns()
    m.start(exe, extra)
    if exe == 'ik_node':
        first = m.wait(lambda: next((x for t, x in m.sp if t > t_restart), None),
                       "the restarted ik_node's first setpoint")
        t_ready = time.monotonic()
        q_first = np.array(first.points[0].positions)
        probe_pose = cv.pose_from_msg(m.true[-1][1], 'world', reference=home)
        m.probe.spin(1.0)                   # feedforward_node's verdict on it
        d, v = diagnostic_values(m.probe, 'feedforward_node')
        jumps = int(v.get('rejected.setpoint_cartesian.SETPOINT_JUMP', 0))
        if case == 'ik_node':
            # the measured pose, at rest: no jump for feedforward_node to refuse
            np.testing.assert_allclose(q_first, probe_pose, atol=1e-6)
            assert not np.any(first.points[0].velocities)
            assert jumps == 0, (d.message, v)
        else:                                # the old way: home, 100+ mm from the machine
            np.testing.assert_allclose(q_first, home, atol=1e-12)
            # counted on the next /diagnostics after the jump, however late that is
            m.diag('feedforward_node',
                   lambda d, v: int(v.get('rejected.setpoint_cartesian.SETPOINT_JUMP', 0)) > 0,
                   "feedforward_node counting the restarted ik_node's jump")
        # still on the brakes: they wait for the operator's re-enable
        d, v = diagnostic_values(m.probe, 'plant_node')
        assert v.get('stop') == 'COMMAND_TIMEOUT', d.message
    elif exe == 'feedforward_node':
        m.wait(lambda: next((1 for t, _ in m.volts if t > t_restart), None),
               "the restarted feedforward_node's voltages")
        t_ready = time.monotonic()
        d = m.diag('feedforward_node', lambda d, v: v.get('fault') == 'FOLLOWING_ERROR_HOLD',
                   'the restarted feedforward_node holding (its setpoint is far from the machine)')
    elif exe == 'fk_node':
        est = m.estimate_after(t_restart)
        t_ready = time.monotonic()
        np.testing.assert_allclose(est, cv.pose_from_msg(m.true[-1][1], 'world', reference=home),
                                   atol=1e-6)
        m.diag('fk_node', lambda d, v: int(v.get('solved', 0)) > 0 and cv.status_level(d) == 0,
               'fk_node tracking')
    else:
        # the new plant starts on its brakes: released only by a command that
        # takes the weight (its log says which), and nothing moves (below)
        new = m.procs['plant_node']
        m.wait(lambda: 'brakes released' in new.output(), 'the restarted plant released')
        out = new.output()
        assert ('start-up brakes released' in out or 'DRIVE_DISABLED cleared' in out), out
        m.wait(lambda: m.true_samples(t_restart_ns), 'true poses again')
        t_ready = time.monotonic()
        m.diag('feedforward_node', lambda d, v: v.get('fault') == 'FOLLOWING_ERROR_HOLD',
               'feedforward_node holding the machine where it stands')
    m.probe.spin(1.0)                       # standing (or, fk_node, at the goal)
    t_proc = time.monotonic()
    moved = [float(np.linalg.norm(p - p_kill)) for _, p in m.true_samples(t_kill_ns)]
    motion = max([motion_kill, *moved])
    if exe != 'fk_node':
        # nothing moved the platform since it stopped: brakes, or the restarted holding
        new = m.true_samples(t_restart_ns)
        drift = max(float(np.linalg.norm(p - rest)) for _, p in new)
        assert drift < 5e-4, (drift, rest, new[0], new[-1])

    # ---- the operator's procedure (docs/safety.md): setpoint to the machine, reset
    m.operator_procedure(m.estimate_after(time.monotonic()), home)
    t_done = time.monotonic()
    m.check_alive()
    fig = {'v_kill_m_s': round(v_kill, 4), 'brakes_after_s': None if brake_s is None else
           round(brake_s, 3), 'motion_after_kill_mm': round(1e3 * motion, 3),
           'motion_before_restart_mm': round(1e3 * motion_kill, 3),
           'restart_to_ready_s': round(t_ready - t_restart, 2),
           'restart_to_recovered_s': round(t_done - t_restart, 2),
           'procedure_s': round(t_done - t_proc, 2), 'kill_to_recovered_s': round(t_done - t_kill, 2)}
    print(case, fig)
