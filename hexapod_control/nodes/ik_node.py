"""ik_node: pose targets and part programs -> Cartesian and strut setpoints.

An adapter over :class:`hexapod_control.executive.Executive`, which holds
every rule: ``pose_target`` (PoseStamped, W frame) becomes a trapezoidal
move (queued behind the running one, one slot); a ``program`` (String,
G-code) is parsed, planned and checked whole, then run under
``feed_override`` and the ``program/hold``, ``program/resume``,
``program/abort`` services.  Every event goes out on ``motion_status``
(state, reason code, program line:col, progress) and /diagnostics.

Servo ticks: with ``use_sim_time`` every ``/clock`` message is a tick (the
lockstep loop: the setpoint is stamped with the time it is for; a repeated
clock time re-publishes the same setpoint so late joiners catch up);
otherwise a timer at ``control_period``.  The motion time advances by the
clock's increments (real time: the wall clock's, so after a late tick the
setpoint is where the motion is *now*; feedforward_node's step bound scales
with the stamp gap); the core's :class:`hexapod_control.executive.ServoTicks`
decides what a tick does (advance, repeat, or refuse a stray clock).

Publishes per tick ``setpoint/cartesian`` (q, q̇, q̈), ``setpoint/struts``
(l, l̇, l̈ from (8), (15), (23)) and, decimated, ``setpoint/pose``.

Where it starts (``start_from``): ``estimate`` — as a CNC initialises its
commanded position from the feedback, no setpoint is published until a
``pose_estimate`` of fk_node is accepted by the core's
:class:`hexapod_control.executive.StartGate` (finite, reachable, fresh); the
executive then begins there, at rest, so a restarted ik_node never commands
a jump.  Meanwhile targets and programs are refused (``NOT_STARTED``),
/diagnostics says WARN what it waits for, and after ``start_timeout`` ERROR
(``START_TIMEOUT``, logged): the wait goes on, the first acceptable estimate
still starts it.  ``start_pose`` — the first setpoint is ``start_pose`` (a
simulation whose plant starts there).  ``auto`` (default) — ``estimate`` in
real time, ``start_pose`` with ``use_sim_time`` (the lockstep loop, whose
plant starts at the same home pose: deterministic).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import cdr
from .. import conversions as cv
from .. import kinematics as kin
from ..executive import (ADVANCE, MOVING, QUEUED, REFUSED, REJECTED, RUNNING, START_FROM,
                         BackgroundPlanner, Executive, ServoTicks, StartGate, TargetLimits,
                         program_config, program_id, waits_for_estimate)
from .common import (ERROR, OK, STAMP_PARAMS, WARN, HexapodNode, LateTicks, ParameterError,
                     ParamSpec, run)

NODE_NAME = 'ik_node'

MAX_PROGRAM_BYTES = 4_000_000       # a String larger than this is refused unparsed
PROGRAM_TOO_LARGE = 'PROGRAM_TOO_LARGE'


class IkNode(HexapodNode):
    NODE_NAME = NODE_NAME
    PARAMS = (
        ParamSpec('world_frame', 'world', 'frame_id of targets and setpoints (W)', read_only=True),
        ParamSpec('control_period', 0.001, 'servo period: setpoint rate without sim time and the '
                  'sampling grid of the motion', 's', range=(1e-4, 0.1), read_only=True),
        ParamSpec('timer_phase', 0.2, 'real time: where in each control period (fraction, on the '
                  'system clock) the servo timer ticks; 0.2 of a period after plant_node\'s step '
                  '(0.0), so that the setpoint -> voltage chain ends before '
                  'the plant\'s next step: the voltages act one period after the setpoint',
                  '', range=(0.0, 1.0), read_only=True),
        ParamSpec('linear_speed', 0.2, 'largest speed of p_o along the move (12 m/min as in '
                  'the paper)', 'm/s', range=(1e-6, 2.0), positive=True),
        ParamSpec('linear_acceleration', 1.0, 'largest linear acceleration (and deceleration)',
                  'm/s^2', range=(1e-6, 50.0), positive=True),
        ParamSpec('angular_speed', 0.5, 'largest rotation rate about the move axis', 'rad/s',
                  range=(1e-6, 10.0), positive=True),
        ParamSpec('angular_acceleration', 2.0, 'largest angular acceleration', 'rad/s^2',
                  range=(1e-6, 100.0), positive=True),
        ParamSpec('max_target_distance', 0.5, 'step bound: a target farther than this from the '
                  'start of its move is refused', 'm', range=(0.0, 10.0)),
        ParamSpec('max_target_rotation', 1.0, 'step bound: a target rotated more than this from '
                  'the start of its move is refused', 'rad', range=(0.0, math.pi)),
        ParamSpec('path_samples', 200, 'poses of the planned path checked for reachability '
                  '(one batched call)', '', range=(2, 100000)),
        ParamSpec('sample_block', 256, 'setpoints sampled per vectorised trajectory call (the '
                  'first block when the target is accepted, the next ones as the move goes)', '',
                  range=(1, 100000)),
        ParamSpec('quaternion_tolerance', 1e-3, 'largest deviation of the target quaternion norm '
                  'from 1 (normalised within it)', '', range=(1e-9, 0.5)),
        ParamSpec('pose_decimation', 10, 'publish setpoint/pose (for viewers and fk_node\'s '
                  're-seed) every N-th servo tick (10: 100 Hz at 1 kHz)', '', range=(1, 100000)),
        ParamSpec('status_period', 0.2, 'period of motion_status while moving (wall clock)', 's',
                  range=(0.01, 60.0)),
        ParamSpec('setup_file', '', 'work offsets and tool table of the cell for part programs '
                  '(YAML; empty: the installed config/setup.yaml)', read_only=True),
        ParamSpec('feed_max', 0.25, 'programs (applies to the next one planned): largest '
                  'tool-tip speed, also of rapids (G0)', 'm/s', range=(1e-6, 2.0), positive=True),
        ParamSpec('path_acceleration', 1.0, 'programs: largest tool-tip acceleration (the vector, '
                  'normal acceleration on curves included)', 'm/s^2', range=(1e-6, 50.0),
                  positive=True),
        ParamSpec('path_jerk', 20.0, 'programs: largest tool-tip jerk', 'm/s^3',
                  range=(1e-3, 1e4), positive=True),
        ParamSpec('path_angular_speed', 0.5, 'programs: largest rotation rate of the tool',
                  'rad/s', range=(1e-6, 10.0), positive=True),
        ParamSpec('path_angular_acceleration', 2.0, 'programs: largest angular acceleration',
                  'rad/s^2', range=(1e-6, 100.0), positive=True),
        ParamSpec('path_angular_jerk', 40.0, 'programs: largest angular jerk', 'rad/s^3',
                  range=(1e-3, 1e5), positive=True),
        ParamSpec('blend_tolerance', 1e-4, 'programs: corner blend tolerance of G64 without P',
                  'm', range=(0.0, 0.01)),
        ParamSpec('jerk_limited', True, 'programs: jerk-limited feed profiles; false: trapezoidal '
                  '(no jerk limit), as in the paper\'s study'),
        ParamSpec('drive_margin', 0.9, 'programs: share of the motor current and voltage limits '
                  'a planned program may use (the feed is lowered where it would need more)', '',
                  range=(0.1, 1.0)),
        ParamSpec('drive_friction', False, 'programs: include the joint friction in the drive '
                  'check (as the controller compensates it)'),
        ParamSpec('start_from', 'auto', 'where the setpoints start: estimate (the machine\'s '
                  'measured pose: no setpoint until a pose_estimate is accepted, then the motion '
                  'begins there at rest; the real-time graph), start_pose (the start_pose '
                  'parameter; a simulation whose plant starts there), auto (estimate in real '
                  'time, start_pose with use_sim_time)', choices=START_FROM,
                  read_only=True),
        ParamSpec('start_timeout', 10.0, 'start_from estimate: waiting longer than this for an '
                  'acceptable pose_estimate is reported as an ERROR (START_TIMEOUT, log and '
                  '/diagnostics); the wait goes on and the first acceptable estimate still starts '
                  'the node (wall clock)', 's', range=(0.1, 86400.0), read_only=True),
        ParamSpec('start_max_age', 0.5, 'start_from estimate: a pose_estimate stamped more than '
                  'this before the node\'s clock is not the machine\'s pose now (refused as '
                  'ESTIMATE_STALE)', 's', range=(0.001, 60.0), read_only=True),
        ParamSpec('start_pose', lambda model: model.home_pose.tolist(),
                  'start_from start_pose: the initial setpoint [X, Y, Z, phi, theta, psi] '
                  '(default: the machine home pose); estimate: only the reference of the Euler '
                  'angles until the estimate comes', 'm, rad', read_only=True, length=6),
        *STAMP_PARAMS,
    )

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        c = self.contract
        p = self.p
        self.pose_names = c.joints('setpoint_cartesian')
        self.strut_names = c.joints('setpoint_struts')
        start = np.array(p.start_pose, float)
        violations = kin.check_pose(self.model, start)
        if violations:
            raise ParameterError('start_pose', f'{start.tolist()} is not reachable: '
                                 f'{violations[0].message}')
        self.sim_time = self.get_parameter('use_sim_time').value
        wait = waits_for_estimate(p.start_from, self.sim_time)
        self.exec = Executive(self.model, start, p.control_period, TargetLimits.from_params(p),
                              p.sample_block, *self.program_config(p), wait_for_start=wait)
        # start_from estimate: the gate that accepts the machine's pose (core rule)
        self.start_gate = (StartGate(self.model, p.start_timeout, p.start_max_age,
                                     p.max_stamp_lead, time.monotonic()) if wait else None)
        self.servo = ServoTicks(p.control_period, self.sim_time)
        self.last_msgs = None                 # the setpoint messages of the last advancing tick
        self.late = LateTicks(p.control_period)      # real-time timer ticks
        self.target_guard = self.stamp_guard(allow_zero=True)
        self.planner = None if self.sim_time else BackgroundPlanner(self.exec)

        frame = p.world_frame
        self.w_cart = cdr.TrajectoryWriter(self.pose_names, frame)      # serialized once per tick
        self.w_struts = cdr.TrajectoryWriter(self.strut_names)
        self.w_pose = cdr.PoseStampedWriter(frame)
        self.pub_cart = self.publisher('setpoint_cartesian')
        self.pub_struts = self.publisher('setpoint_struts')
        self.pub_pose = self.publisher('setpoint_pose')
        self.pub_status = self.publisher('motion_status')
        self.subscription('pose_target', self.on_target)
        self.subscription('program', self.on_program)
        self.subscription('feed_override', self.on_override)
        self.service('program_hold', self.on_hold)
        self.service('program_resume', self.on_resume)
        self.service('program_abort', self.on_abort)
        self.sub_estimate = (self.subscription('pose_estimate', self.on_estimate)
                             if wait else None)
        if not self.sim_time:
            self.exec.warm_up()           # the planner's first calls paid before the servo loop
        if self.sim_time:
            self.subscription('clock', self.on_clock)
        else:
            self.servo_timer(p.control_period, self.on_timer, p.timer_phase)
        self.steady_timer(p.status_period, self.on_status_timer)
        self.publish_status(self.exec.status)
        where = ('waiting for the machine\'s pose (pose_estimate) before the first setpoint'
                 if wait else f'start pose {np.round(start, 6).tolist()}')
        self.get_logger().info(
            f'ready: {where}, ticks from '
            f'{"/clock (sim time)" if self.sim_time else f"a {p.control_period * 1e3:g} ms timer"}')

    def program_config(self, p):
        """(setup, motion limits, drive check) of the executive from the parameters."""
        from ..toolpath import SetupError
        try:
            return program_config(self.model, p)
        except SetupError as e:
            raise ParameterError('setup_file', str(e)) from None

    def params_changed(self, params, names):
        self.exec.limits = TargetLimits.from_params(params)
        _setup, self.exec.motion_limits, self.exec.drive_check = self.program_config(params)

    # ------------------------------------------------------------- start --
    def on_estimate(self, msg):
        """start_from estimate: a pose_estimate offered to the StartGate; the
        first accepted one starts the executive there, at rest."""
        if self.exec.started:
            return
        q = cv.pose_from_msg(msg, self.p.world_frame, reference=self.exec.hold,
                             tolerance=self.p.quaternion_tolerance, bounds=self.bounds.pose)
        refused = self.start_gate.offer(q, cv.header_stamp_ns(msg), self.now_ns())
        if refused is not None:
            self.reject('pose_estimate', *refused)
            return
        self.report(self.exec.start_at(self.start_gate.pose), 'start')
        waited = time.monotonic() - self.start_gate.t0
        self.get_logger().info(f'started at the measured pose '
                               f'{np.round(self.start_gate.pose, 6).tolist()} (pose_estimate '
                               f'stamped {cv.header_stamp_ns(msg) * 1e-9:.6f} s, after '
                               f'{waited:.2f} s)')
        self.diag.soon()

    def check_start(self):
        """While waiting for the machine's pose (steady timer): the timeout is an
        ERROR, logged when it begins and whenever the reason changes.  Once
        started, the estimate subscription goes (not from its own callback)."""
        if self.start_gate is None:
            return
        if self.exec.started:
            if self.sub_estimate is not None:
                self.destroy_subscription(self.sub_estimate)
                self.sub_estimate = None
            return
        fault = self.start_gate.timeout_report(time.monotonic())
        if fault is not None:
            self.get_logger().error(fault)
            self.diag.soon()

    # ------------------------------------------------------------ requests --
    def on_target(self, msg):
        goal = cv.pose_from_msg(msg, self.p.world_frame, reference=self.exec.queue_start(),
                                tolerance=self.p.quaternion_tolerance, bounds=self.bounds.pose)
        stamp = cv.header_stamp_ns(msg)
        self.target_guard.take(stamp, self.now_ns())
        if self.sim_time:                     # lockstep: planned now, deterministic
            self.report(self.exec.submit_target(goal, stamp), 'pose_target')
        else:                                 # real time: planned by the planner thread
            self.report(self.exec.offer_target(goal, stamp), 'pose_target')

    def on_program(self, msg):
        text = msg.data
        if len(text) > MAX_PROGRAM_BYTES:
            self.report(self.exec.refuse_program(text, PROGRAM_TOO_LARGE, f'{len(text)} characters '
                                                 f'(at most {MAX_PROGRAM_BYTES})'), 'program')
            return
        self.get_logger().info(f'program {program_id(text)} received ({text.count(chr(10)) + 1} lines)')
        refused = self.exec.begin_program(text)
        if refused is not None:
            self.report(refused, 'program')
        elif self.sim_time:                   # lockstep: the loop waits, deterministic
            self.report(self.exec.finish_program(self.exec.prepare_program(text)), 'program')
        else:
            # real time: the servo ticks go on (holding) while another thread
            # plans; the tick that finds the plan ready starts it
            self.planner.submit_program(text)

    def poll_planning(self):
        """Real time, after a tick: put the planner thread's results in place."""
        for topic, status, err in self.planner.poll():
            if err is not None:
                self.fault(topic, err)
            if status is not None:
                self.report(status, topic)

    def on_override(self, msg):
        refused = self.exec.set_override(msg.data)
        if refused is not None:
            self.reject('feed_override', refused.reason, refused.text)
        else:
            self.get_logger().info(f'feed override {self.exec.override:g}')

    def _trigger(self, fn, response):
        response.success, response.message = fn()
        self.publish_events()
        return response

    def on_hold(self, request, response):
        return self._trigger(self.exec.hold_program, response)

    def on_resume(self, request, response):
        return self._trigger(self.exec.resume_program, response)

    def on_abort(self, request, response):
        return self._trigger(self.exec.abort_program, response)

    def report(self, status, topic):
        """Publish the events of a request; a rejection is also counted and logged."""
        if status.state == REJECTED:
            where = f' at {status.line}:{status.col}' if status.line else ''
            self.reject(topic, status.reason, status.text + ('' if status.text.startswith(
                f'{status.line}:') else where))
        self.publish_events()

    # -------------------------------------------------------------- ticks --
    def on_clock(self, msg):
        self.tick(cv.clock_from_msg(msg))
        self.diag.after_cycle()

    def on_timer(self):
        self.late.tick()
        self.exec.prefetch()
        self.tick(self.get_clock().now().nanoseconds)
        self.poll_planning()
        self.diag.after_cycle()

    def destroy_node(self):
        if self.planner is not None:
            self.planner.close()
        return super().destroy_node()

    def tick(self, t_ns: int):
        """One servo tick at time t_ns: the motion advances by the clock's increment
        (nothing before the executive started: no setpoint yet)."""
        if not self.exec.started:
            return
        servo = self.servo
        kind = servo.step(t_ns, repeatable=self.last_msgs is not None)
        if kind == REFUSED:                 # a stray or bogus tick: nothing moves, nothing sent
            self.reject('clock', cv.STAMP_BACKWARDS if servo.backwards else cv.STAMP_AHEAD,
                        f'{servo.guard.reason}; motion time held')
            return
        if kind != ADVANCE:
            self.publish(self.last_msgs)          # same tick again: same setpoint
            return
        q, qd, qdd, l, ld, ldd = self.exec.advance(servo.dt_ns)
        cart = self.w_cart.encode(t_ns, q, qd, qdd)
        self.pub_cart.publish(cart)             # the loop's input first, the rest after it
        pose = None
        if servo.pose_due(self.p.pose_decimation):
            pose = cv.pose_stamped_bytes(self.w_pose, q, t_ns)
        self.last_msgs = (cart, self.w_struts.encode(t_ns, l, ld, ldd), pose)
        self.publish(self.last_msgs, cart=False)
        if self.exec.events:
            self.publish_events()

    def publish(self, msgs, cart=True):
        if cart:
            self.pub_cart.publish(msgs[0])
        self.pub_struts.publish(msgs[1])
        if msgs[2] is not None:
            self.pub_pose.publish(msgs[2])

    # ------------------------------------------------------------- status --
    def on_status_timer(self):
        self.check_start()
        st = self.exec.status
        if st.state in (MOVING, QUEUED, RUNNING) or (self.exec.program is not None):
            self.publish_status(self.exec.refresh())      # refresh the progress values

    def publish_events(self):
        for st in self.exec.take_events():
            self.publish_status(st)

    def publish_status(self, st):
        """motion_status of one event (accepted, queued, running, done, rejected ...)."""
        level = WARN if st.level_warn else OK
        self.pub_status.publish(cv.diagnostic_status(
            f'{self.get_fully_qualified_name()}/motion', level, st.text, self.model.name,
            st.values()))

    def diagnostic_status(self):
        ex = self.exec
        state = ex.status.state
        level = OK
        msg = f'{state}'
        gate = self.start_gate
        if not ex.started:
            t = time.monotonic()
            level = ERROR if gate.timed_out(t) else WARN
            msg = gate.message(t)
        elif self.servo.last_ns is None:
            level, msg = WARN, 'no servo tick yet' + (' (waiting for /clock)' if self.sim_time else '')
        start = {'start_from': 'start_pose'} if gate is None else {
            'start_from': 'estimate', 'started': ex.started,
            'start_estimates_refused': gate.refused}
        vals = {'state': state, 'ticks': self.servo.count, 'targets': ex.seq, **start,
                **({} if self.sim_time else {'late_ticks': self.late.count}),
                'targets_rejected': ex.rejected,
                'remaining_s': ex.remaining(),
                'feed_override': ex.override,
                'program': ex.program.pid if ex.program is not None else '',
                'setpoint': np.round(ex.goal(), 9).tolist() if ex.started else [],
                'last_tick_s': (self.servo.last_ns or 0) * 1e-9}
        return level, msg, vals


def main(args=None):
    return run(IkNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
