"""ik_node: pose targets -> smooth moves -> Cartesian and strut setpoints.

Subscribes ``pose_target`` (PoseStamped, W frame).  Each target becomes a
``trajectory.LinearMove`` (trapezoidal profile, linear and angular speed and
acceleration limits) from the current setpoint — or, while a move runs, from
that move's end: the target is queued (one slot, the newest wins) and starts
when the running move is done, so the setpoint never jumps in velocity.
Before anything moves, the target is checked: step bound, then the end pose
(``kinematics.check_pose``), then the whole planned path sampled in one
batched ``kinematics.reachable`` call.  A refused target leaves the current
motion untouched and is reported on ``motion_status`` (state ``rejected``
with a reason code) and /diagnostics.

Servo ticks: with ``use_sim_time`` every ``/clock`` message is a tick (the
lockstep loop: the setpoint is stamped with the time it is for; a repeated
clock time re-publishes the same setpoint so late joiners catch up);
otherwise a timer at ``control_period``.  The motion time advances by the
clock's increments (real time: the wall clock's, so after a late tick the
setpoint is where the motion is *now* — the machine moved on meanwhile — and
skips the samples in between; feedforward_node's step bound scales with the
stamp gap) and is sampled on the grid of ``control_period``, in blocks of
``sample_block`` ticks computed in one vectorised call.

Publishes per tick ``setpoint/cartesian`` (q, q̇, q̈), ``setpoint/struts``
(l, l̇, l̈ from (8), (15), (23)) and ``setpoint/pose``.
"""
from __future__ import annotations

import math

import numpy as np

from .. import cdr
from .. import conversions as cv
from .. import kinematics as kin
from ..trajectory import LinearMove
from .common import OK, STAMP_PARAMS, WARN, HexapodNode, LateTicks, ParameterError, ParamSpec, run

NODE_NAME = 'ik_node'

TARGET_STEP_TOO_LARGE = 'TARGET_STEP_TOO_LARGE'
PLAN_FAILED = 'PLAN_FAILED'
PATH_PREFIX = 'PATH_'

IDLE, MOVING, QUEUED, DONE, REJECTED = 'idle', 'moving', 'queued', 'done', 'rejected'


class _Motion:
    """An accepted move: the trajectory, its target's stamp and sequence number."""

    def __init__(self, move: LinearMove, stamp_ns: int, seq: int, goal):
        self.move = move
        self.stamp_ns = stamp_ns
        self.seq = seq
        self.goal = np.asarray(goal, dtype=float)
        self.elapsed_ns = 0
        self.block_k0 = None
        self.block = None


class IkNode(HexapodNode):
    NODE_NAME = NODE_NAME
    PARAMS = (
        ParamSpec('world_frame', 'world', 'frame_id of targets and setpoints (W)', read_only=True),
        ParamSpec('control_period', 0.001, 'servo period: setpoint rate without sim time and the '
                  'sampling grid of the motion', 's', range=(1e-4, 0.1), read_only=True),
        ParamSpec('timer_phase', 0.2, 'real time: where in each control period (fraction, on the '
                  'system clock) the servo timer ticks; 0.2 of a period after plant_node\'s step '
                  '(0.0), so that the setpoint -> voltage chain (~0.5 ms at 1 kHz) ends before '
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
        ParamSpec('start_pose', lambda model: model.home_pose.tolist(),
                  'initial setpoint [X, Y, Z, phi, theta, psi] (default: the machine home pose)',
                  'm, rad', read_only=True, length=6),
        *STAMP_PARAMS,
    )

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        c = self.contract
        self.pose_names = c.joints('setpoint_cartesian')
        self.strut_names = c.joints('setpoint_struts')
        start = np.array(self.p.start_pose, float)
        violations = kin.check_pose(self.model, start)
        if violations:
            raise ParameterError('start_pose', f'{start.tolist()} is not reachable: '
                                 f'{violations[0].message}')
        self.period_ns = int(round(self.p.control_period * 1e9))
        self.set_hold(start)                   # setpoint when no move runs
        self.active: _Motion | None = None
        self.queued: _Motion | None = None
        self.seq = 0
        self.status = (IDLE, '', 0, 0, 'at the start pose')   # state, reason, stamp, seq, text
        self.last_tick_ns = None
        self.last_msgs = None
        self.ticks = 0
        self.late = LateTicks(self.p.control_period)      # real-time timer ticks
        self.rejected_targets = 0
        self.target_guard = self.stamp_guard(allow_zero=True)

        frame = self.p.world_frame
        self.w_cart = cdr.TrajectoryWriter(self.pose_names, frame)      # serialized once per tick
        self.w_struts = cdr.TrajectoryWriter(self.strut_names)
        self.w_pose = cdr.PoseStampedWriter(frame)
        self.pub_cart = self.publisher('setpoint_cartesian')
        self.pub_struts = self.publisher('setpoint_struts')
        self.pub_pose = self.publisher('setpoint_pose')
        self.pub_status = self.publisher('motion_status')
        self.subscription('pose_target', self.on_target)
        self.sim_time = self.get_parameter('use_sim_time').value
        if self.sim_time:
            self.subscription('clock', self.on_clock)
        else:
            self.servo_timer(self.p.control_period, self.on_timer, self.p.timer_phase)
        self.steady_timer(self.p.status_period, self.on_status_timer)
        self.publish_status()
        self.get_logger().info(
            f'ready: start pose {np.round(start, 6).tolist()}, ticks from '
            f'{"/clock (sim time)" if self.sim_time else f"a {self.p.control_period * 1e3:g} ms timer"}')

    # ------------------------------------------------------------ targets --
    def on_target(self, msg):
        start = self.queue_start()
        goal = cv.pose_from_msg(msg, self.p.world_frame, reference=start,
                                tolerance=self.p.quaternion_tolerance, bounds=self.bounds.pose)
        stamp = cv.header_stamp_ns(msg)
        self.target_guard.take(stamp, self.now_ns())
        self.seq += 1
        motion, code, text = self.plan(start, goal, stamp)
        if motion is None:
            self.rejected_targets += 1
            self.reject('pose_target', code, text)
            self.status = (REJECTED, code, stamp, self.seq, text)
            self.publish_status()
            return
        if self.active is None:
            self.active = motion
            self.status = (MOVING, '', stamp, motion.seq,
                           f'moving to {np.round(goal, 6).tolist()} in {motion.move.duration:.3f} s')
        else:
            if self.queued is not None:
                self.get_logger().info(f'target {self.queued.seq} replaced by {motion.seq} in the queue')
            self.queued = motion
            self.status = (QUEUED, '', stamp, motion.seq,
                           f'queued after target {self.active.seq}')
        self.publish_status()

    def queue_start(self):
        """Where a new move starts: the end of the running move, else the hold pose."""
        return self.active.move.q_end if self.active is not None else self.hold

    def plan(self, start, goal, stamp):
        """(motion, '', '') or (None, code, reason): step bound, end pose, whole path."""
        p = self.p
        try:
            move = LinearMove(start, goal, p.linear_speed, p.linear_acceleration,
                              p.angular_speed, p.angular_acceleration)
        except ValueError as e:
            return None, PLAN_FAILED, str(e)
        if move.distance > p.max_target_distance or move.angle > p.max_target_rotation:
            return None, TARGET_STEP_TOO_LARGE, (
                f'target is {move.distance:.4f} m / {move.angle:.4f} rad from the start of its move '
                f'(bounds {p.max_target_distance} m / {p.max_target_rotation} rad)')
        violations = kin.check_pose(self.model, goal)
        if violations:
            return None, violations[0].code, 'target: ' + '; '.join(v.message for v in violations[:3])
        t = np.linspace(0.0, move.duration, p.path_samples)
        Q = move.sample(t)[0]
        ok = kin.reachable(self.model, Q)                      # one batched call
        if not np.all(ok):
            k = int(np.argmin(ok))
            v = kin.check_pose(self.model, Q[k])
            code = v[0].code if v else 'UNREACHABLE'
            return None, PATH_PREFIX + code, (
                f'path leaves the workspace at t = {t[k]:.3f} s of {move.duration:.3f} s: '
                + '; '.join(x.message for x in v[:3]))
        motion = _Motion(move, stamp, self.seq, goal)
        self.sample(motion, 0)          # the first block now, not in a servo tick
        return motion, '', ''

    # -------------------------------------------------------------- ticks --
    def on_clock(self, msg):
        self.tick(cv.clock_from_msg(msg))
        self.diag.after_cycle()

    def on_timer(self):
        self.late.tick()
        self.prefetch()
        self.tick(self.get_clock().now().nanoseconds)
        self.diag.after_cycle()

    def tick(self, t_ns: int):
        """One servo tick at time t_ns: the motion advances by the clock's increment."""
        if self.last_tick_ns is not None:
            dt = t_ns - self.last_tick_ns
            if dt < 0:
                self.reject('clock', cv.STAMP_BACKWARDS,
                            f'clock went back {-dt * 1e-9:.6f} s; motion time held')
                dt = 0
            elif dt == 0 and self.last_msgs is not None:
                self.publish(self.last_msgs)          # same tick again: same setpoint
                return
        else:
            dt = 0
        self.last_tick_ns = t_ns
        self.ticks += 1
        q, qd, qdd, l, ld, ldd = self.advance(dt)
        cart = self.w_cart.encode(t_ns, q, qd, qdd)
        self.pub_cart.publish(cart)             # the loop's input first, the rest after it
        pose = None
        if (self.ticks - 1) % self.p.pose_decimation == 0:                  # the first, then every N-th
            pose = cv.pose_stamped_bytes(self.w_pose, q, t_ns)
        self.last_msgs = (cart, self.w_struts.encode(t_ns, l, ld, ldd), pose)
        self.publish(self.last_msgs, cart=False)

    def prefetch(self):
        """Before a tick takes its stamp: sample the next block of the move when
        this tick leaves the current one, so that the vectorised call (~0.2-0.4
        ms for 256 setpoints) never sits between a tick's stamp and its
        publication (nor, after it, in the feedforward's cycle of that setpoint)."""
        m = self.active
        if m is None or m.block is None:
            return
        k = int(round(m.elapsed_ns / self.period_ns)) + 1
        end = m.block_k0 + len(m.block[0])
        if k >= end and k * self.p.control_period < m.move.duration:
            self.sample(m, k)

    def publish(self, msgs, cart=True):
        if cart:
            self.pub_cart.publish(msgs[0])
        self.pub_struts.publish(msgs[1])
        if msgs[2] is not None:
            self.pub_pose.publish(msgs[2])

    def advance(self, dt_ns: int):
        """Setpoint after the motion time advanced by dt_ns: (q, q̇, q̈, l, l̇, l̈)."""
        m = self.active
        if m is None:
            return self.hold_setpoint
        m.elapsed_ns += dt_ns
        k = int(round(m.elapsed_ns / self.period_ns))
        T = self.p.control_period
        if k * T >= m.move.duration:                            # done
            self.set_hold(m.move.q_end)
            self.active = None
            self.status = (DONE, '', m.stamp_ns, m.seq, f'reached {np.round(self.hold, 6).tolist()}')
            self.publish_status()
            if self.queued is not None:
                self.active, self.queued = self.queued, None
                a = self.active
                self.status = (MOVING, '', a.stamp_ns, a.seq,
                               f'moving to {np.round(a.goal, 6).tolist()} in {a.move.duration:.3f} s')
                self.publish_status()
                return self.advance(0)
            return self.hold_setpoint
        if m.block is None or not m.block_k0 <= k < m.block_k0 + len(m.block[0]):
            self.sample(m, k)
        j = k - m.block_k0
        return tuple(a[j] for a in m.block)

    def sample(self, m: _Motion, k0: int):
        """Setpoints of ticks k0 … k0 + sample_block − 1 of a move, in one vectorised call:
        (q, q̇, q̈) and the strut setpoints l (8), l̇ (15), l̈ (23)."""
        T = self.p.control_period
        ks = k0 + np.arange(self.p.sample_block)
        ks = ks[ks * T < m.move.duration + T]
        q, qd, qdd = m.move.sample(ks * T)
        model = self.model
        m.block_k0 = k0
        m.block = (q, qd, qdd, kin.strut_lengths(model, q), kin.strut_rates(model, q, qd),
                   kin.strut_accelerations(model, q, qd, qdd))

    def set_hold(self, q):
        self.hold = np.array(q, dtype=float)
        z = np.zeros(6)
        self.hold_setpoint = (self.hold, z, z, kin.strut_lengths(self.model, self.hold), z, z)

    # ------------------------------------------------------------- status --
    def on_status_timer(self):
        if self.active is not None and self.status[3] == self.active.seq:
            self.publish_status()           # refresh `remaining` of the running move

    def remaining(self) -> float:
        """Time left of the running move and the queued one [s]."""
        m = self.active
        if m is None:
            return 0.0
        rest = max(0.0, m.move.duration - m.elapsed_ns * 1e-9)
        if self.queued is not None:
            rest += self.queued.move.duration
        return rest

    def publish_status(self):
        """motion_status of the last event (accepted, queued, done, rejected)."""
        state, reason, stamp, seq, text = self.status
        level = WARN if state == REJECTED else OK
        remaining = self.remaining() if state in (MOVING, QUEUED) else 0.0
        self.pub_status.publish(cv.diagnostic_status(
            f'{self.get_fully_qualified_name()}/motion', level, text, self.model.name,
            {'state': state, 'reason': reason, 'target_stamp': f'{stamp * 1e-9:.9f}',
             'target_seq': seq, 'remaining': f'{remaining:.6f}'}))

    def diagnostic_status(self):
        state = self.status[0]
        level = OK
        msg = f'{state}'
        if self.last_tick_ns is None:
            level, msg = WARN, 'no servo tick yet' + (' (waiting for /clock)' if self.sim_time else '')
        vals = {'state': state, 'ticks': self.ticks, 'targets': self.seq,
                **({} if self.sim_time else {'late_ticks': self.late.count}),
                'targets_rejected': self.rejected_targets,
                'remaining_s': self.remaining(),
                'setpoint': np.round(self.active.goal if self.active else self.hold, 9).tolist(),
                'last_tick_s': (self.last_tick_ns or 0) * 1e-9}
        return level, msg, vals


def main(args=None):
    return run(IkNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
