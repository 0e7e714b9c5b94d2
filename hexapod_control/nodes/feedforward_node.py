"""feedforward_node: computed torque + joint-space PD(+I) -> motor voltages.

Inputs: ``setpoint/cartesian`` (q, q̇, q̈ at the servo rate) and
``strut_feedback`` (l, l̇).  Outputs: ``motor_voltages`` (v [V]),
``feedforward/joint_forces`` (effort = actuator force fᵢ (70) of the enabled
rigid-body terms [N]; position/velocity = the strut setpoint),
``feedforward/terms/<term>`` (motor torque / K_a [N], every
``terms_decimation``-th cycle) and ``drive_enable``.

One cycle — inverse dynamics with the terms enabled by ``enable_<term>``,
PD+I on the strut error, the DC motor model (82)–(96) — and its rules —
the setpoint gate, ``sync`` (``stamp``: one cycle per stamp that feedback
and setpoint both carry, the lockstep loop; ``latest``: every setpoint with
the newest feedback, real time; ``auto``: stamp with use_sim_time), the hold
after a numeric failure, the following-error trip (``following_error_limit``,
cleared by the ``reset_fault`` service) and ``drive_enable`` — are
:mod:`hexapod_control.supervision`'s ``FeedforwardController``: this node
parses, calls it and publishes.  Voltages wait until the voltage topic has a
subscriber (never lost to discovery).
"""
from __future__ import annotations

import math
import time

from .common import (ERROR, friction_report, HexapodNode, OK, ParamSpec, RawInput, run,
                     STAMP_PARAMS, WARN, Watchdog, WindowSamples, WindowStats)
from .. import cdr
from .. import control
from .. import conversions as cv
from .. import dynamics as dyn
from .. import supervision as sv
from ..control import default_gains, DESIGN_PERIOD
from ..supervision import MAX_GAP_PERIODS, NUMERIC_FAILURE, SETPOINT_JUMP

NODE_NAME = 'feedforward_node'


class FeedforwardNode(HexapodNode):
    NODE_NAME = NODE_NAME
    PARAMS = (
        ParamSpec('world_frame', 'world', 'frame_id of the Cartesian setpoint (W)', read_only=True),
        ParamSpec('sync', 'auto', 'cycle trigger: stamp (feedback and setpoint of the same stamp; '
                  'lockstep), latest (every setpoint with the newest feedback; real time), auto '
                  '(stamp with use_sim_time, else latest)', choices=('auto', 'stamp', 'latest'),
                  read_only=True),
        ParamSpec('control_period', 0.001, 'control period: integrator step and the di/dt '
                  'difference', 's', range=(1e-4, 0.1), read_only=True),
        *(ParamSpec(f'enable_{t}', t != 'friction', f'include the {t.replace("_", " ")} term in '
                    'the feedforward' + (' (only when the machine file has friction.coefficient > '
                                         '0): compensate the friction the machine has, as '
                                         "plant_node's friction (both: friction:=true of "
                                         'sim.launch.py / bringup)' if t == 'friction' else ''))
          for t in dyn.TERM_KEYS),
        # the gains' defaults follow the drive model and control_period (declared above)
        ParamSpec('kp', lambda model, period=DESIGN_PERIOD: default_gains(model, period)['kp'],
                  'proportional gain on the strut length error (default from the drive model at '
                  'this control_period: 25 Hz at 1 ms, 25 Hz * 1 ms / control_period beyond; see '
                  'docs/design/gains.md)', 'N/m', range=(0.0, 1e10), uses=('control_period',)),
        ParamSpec('kd', lambda model, period=DESIGN_PERIOD: default_gains(model, period)['kd'],
                  'derivative gain on the strut rate error (on top of the back-emf damping)',
                  'N*s/m', range=(0.0, 1e9), uses=('control_period',)),
        ParamSpec('ki', lambda model, period=DESIGN_PERIOD: default_gains(model, period)['ki'],
                  'integral gain on the strut length error', 'N/(m*s)', range=(0.0, 1e12),
                  uses=('control_period',)),
        ParamSpec('integral_limit', 2000.0, 'anti-windup: bound on Ki times the integral of e, per strut',
                  'N', range=(0.0, 1e6)),
        ParamSpec('inductance_compensation', True, 'add L di/dt, di/dt = change of the commanded '
                  'current over one control period'),
        ParamSpec('feedback_timeout', 0.5, 'watchdog: no strut_feedback for this long -> zero '
                  'voltage and an ERROR on /diagnostics (node clock: on use_sim_time the simulated time, '
                  'which stops with the feedback)', 's', range=(0.001, 60.0)),
        ParamSpec('following_error_limit', 0.005, 'following-error trip: largest strut length error '
                  'abs(l_set - l); beyond it the node holds the struts at their measured lengths, and '
                  'zeroes the voltage if they leave those by as much again (latched until the '
                  'reset_fault service; 0: off)', 'm', range=(0.0, 1.0)),
        ParamSpec('max_setpoint_step', 0.005, 'step bound: largest change of X, Y or Z per '
                  'control period of stamp difference between two setpoints (at most '
                  f'{MAX_GAP_PERIODS} periods: samples a real-time reader dropped)', 'm',
                  range=(0.0, 1.0)),
        ParamSpec('max_setpoint_rotation', 0.02, 'step bound: largest change of an Euler angle '
                  'per control period of stamp difference (as max_setpoint_step)', 'rad',
                  range=(0.0, math.pi)),
        ParamSpec('terms_decimation', 10, 'publish the per-term topics every N-th cycle (they are '
                  'for people, plots and recorders; 1: every cycle)', '',
                  range=(1, 100000)),
        *STAMP_PARAMS,
    )

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        c, p, model = self.contract, self.p, self.model
        self.strut_names = c.joints('strut_feedback')
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        self.sp_age = WindowStats()           # setpoint stamp -> its callback (real time)
        self.cycle_time = WindowStats()       # setpoint callback: parse, cycle, publish
        self.sp_to_v = None if self.sim_time else WindowSamples()   # ns, stamp -> voltages sent
        self.stamp_sync = p.sync == 'stamp' or (p.sync == 'auto' and self.sim_time)
        self.sp_guard = self.stamp_guard()
        self.fb_guard = self.stamp_guard()
        # on simulated time the loop's clock stops with its feedback: a stall of
        # the host is no gap there (a wall-clock watchdog would change the result)
        self.watchdog = Watchdog(p.feedback_timeout, clock=(
            (lambda: self.get_clock().now().nanoseconds * 1e-9) if self.sim_time else None))
        self.ctl = sv.FeedforwardController(
            model, sv.SetpointGate(model, self.sp_guard, p.control_period, p.max_setpoint_step,
                                   p.max_setpoint_rotation, None if self.sim_time else self.sp_age),
            control.JointServo(model, p.kp, p.kd, p.ki, p.integral_limit, p.control_period,
                               p.inductance_compensation),
            sv.FollowingErrorSupervisor(p.following_error_limit), self.watchdog, self.stamp_sync)
        self.pending = None                # voltages computed before the plant subscribed
        self.v_matched = False             # the voltage topic has had a subscriber
        self.params_changed(p, set())

        self.w_v = cdr.Float64ArrayWriter(6)                 # messages serialized once per cycle
        self.w_js = cdr.JointStateWriter(self.strut_names)
        self.pub_v = self.publisher('motor_voltages')
        self.pub_f = self.publisher('joint_forces')
        self.pub_terms = {t: self.publisher('feedforward_terms', term=t) for t in c.terms()}
        self.pub_enable = self.publisher('drive_enable')
        self.drive_enabled = None                 # last published drive_enable
        self.update_drive_enable()
        # raw subscriptions: our writers' layout read by offsets, anything else the
        # general way; every field checked against its plausibility box
        self.in_sp = RawInput.trajectory(c.joints('setpoint_cartesian'), p.world_frame,
                                         c.msg_type('setpoint_cartesian'), self.bounds.cartesian)
        self.in_fb = RawInput.joint_state(self.strut_names, c.msg_type('strut_feedback'),
                                          self.bounds.joint_state)
        self.subscription('setpoint_cartesian', self.on_setpoint, raw=True)
        self.subscription('strut_feedback', self.on_feedback, raw=True)
        self.srv_reset = self.service('reset_fault', self.on_reset_fault)
        self.steady_timer(0.02, self.on_watchdog_timer)
        g = default_gains(model, p.control_period)
        self.get_logger().info(
            f'ready: sync={"stamp" if self.stamp_sync else "latest"}, kp={p.kp:.4g} N/m, '
            f'kd={p.kd:.4g} N*s/m, ki={p.ki:.4g} N/(m*s) (defaults for '
            f'{g["bandwidth_hz"]:g} Hz at {1e3 * p.control_period:g} ms; strut mass '
            f'{g["mass"]:.0f} kg, back-emf damping {g["back_emf_damping"]:.3g} N*s/m), '
            f'{friction_report(model, self.ctl.friction_on, "enable_friction", "compensated")}')

    def params_changed(self, p, names):
        ctl = self.ctl
        ctl.set_terms({t: getattr(p, f'enable_{t}') for t in dyn.TERM_KEYS})
        ctl.terms_decimation = p.terms_decimation
        ctl.gate.max_step, ctl.gate.max_rotation = p.max_setpoint_step, p.max_setpoint_rotation
        ctl.supervisor.limit = p.following_error_limit
        self.watchdog.timeout = p.feedback_timeout
        ctl.servo.set_gains(p.kp, p.kd, p.ki, p.integral_limit)
        ctl.servo.inductance_compensation = bool(p.inductance_compensation)

    # -------------------------------------------------------------- inputs --
    def on_setpoint(self, raw):
        t0 = time.perf_counter()
        arrival = time.time_ns()
        try:
            stamp, (q, qd, qdd) = self.in_sp(raw)
            out, jump = self.ctl.setpoint(stamp, q, qd, qdd,
                                          arrival if not self.sim_time else self.now_ns())
            if out is not None:
                self.emit(out)
            if jump is not None:
                raise cv.InputError(SETPOINT_JUMP, jump)
        finally:
            self.cycle_time.add(time.perf_counter() - t0)
            self.diag.after_cycle()

    def on_feedback(self, raw):
        stamp, (l, ld) = self.in_fb(raw)
        self.fb_guard.take(stamp, self.now_ns())
        out = self.ctl.feedback(stamp, l, ld)             # a cycle only with stamp sync
        if out is not None:
            self.emit(out)
        if self.stamp_sync:
            self.diag.after_cycle()

    # ------------------------------------------------------------- outputs --
    def emit(self, c):
        """Report and publish what a cycle of the controller gave (a
        supervision.Cycle, REPEATED: send what waits for the plant).
        """
        if c is sv.REPEATED:
            self.flush()
            return
        if c.failure:
            self.log.error('numeric', f'cycle failed numerically ({c.failure}): '
                           'holding the last regulated pose at rest')
            self.diag.reject('cycle', NUMERIC_FAILURE, c.failure)
            if c.hold_failure:
                self.log.error('numeric.hold', f'the hold failed too ({c.hold_failure}): '
                               'zero voltage')
        if c.fault_changed:
            stop = self.ctl.supervisor.fault == sv.FOLLOWING_ERROR_STOP
            if stop:
                self.update_drive_enable()
            self.log.error('following_error' + '.stop' * stop, self.fault_message())
            self.diag.soon()
        self.send(c.v)
        if c.sp is None:
            return
        stamp = c.stamp
        if self.sp_to_v is not None:
            self.sp_to_v.add(time.time_ns() - stamp)       # real time: stamp -> voltages sent
        self.pub_f.publish(self.w_js.encode(stamp, c.sp[3], c.ld_set, c.f))
        if c.publish_terms:
            terms = self.ctl.published_terms(c)
            for t, pub in self.pub_terms.items():
                pub.publish(self.w_js.encode(stamp, effort=terms[t]))

    def fault_message(self) -> str:
        return self.ctl.supervisor.message(self.srv_reset.service_name)

    def on_reset_fault(self, request, response):
        """Answer reset_fault (std_srvs/Trigger): clear a following-error trip
        (FeedforwardController.reset_fault).  Then, or without a fault, while
        the drives may be enabled, it sends drive_enable true again: the
        operator's re-enable of drives that stopped on their own command
        watchdog (plant_node releases them only at a command that holds the
        platform).
        """
        fault = self.ctl.supervisor.fault
        response.success, response.message = self.ctl.reset_fault()
        if response.success:
            if fault:
                self.update_drive_enable()
            if self.drive_enabled:
                from std_msgs.msg import Bool
                self.pub_enable.publish(Bool(data=True))
                response.message += ('; drive_enable true sent' if fault else '; drive_enable true '
                                     'sent again (re-enables drives stopped by their watchdog)')
            if fault or self.drive_enabled:
                self.get_logger().info(response.message)
            if fault:
                self.diag.soon()
        return response

    def update_drive_enable(self):
        """Publish drive_enable (FeedforwardController.drives_on) on each change."""
        on = self.ctl.drives_on
        if on != self.drive_enabled:
            from std_msgs.msg import Bool
            self.drive_enabled = on
            self.pub_enable.publish(Bool(data=on))
            if self.ctl.cycles or not on:
                self.get_logger().info(f'drive_enable: {str(on).lower()}')

    def send(self, v):
        """Publish the voltages v (6,) [V]; until the plant has subscribed once,
        hold the newest back (never lost to discovery); after that, no
        matched-count query on the hot path.
        """
        msg = self.w_v.encode(v)
        if not self.v_matched:
            if self.pub_v.get_subscription_count() == 0:
                self.pending = msg                 # sent once the plant has subscribed
                return
            self.v_matched = True
        self.pending = None
        self.pub_v.publish(msg)

    def flush(self):
        if self.pending is not None and self.pub_v.get_subscription_count() > 0:
            msg, self.pending = self.pending, None
            self.v_matched = True
            self.pub_v.publish(msg)

    def on_watchdog_timer(self):
        self.flush()
        self.update_drive_enable()
        if self.watchdog.expired and not self.watchdog.tripped:
            self.log.error('watchdog', f'no strut_feedback for {self.watchdog.age():.3f} s '
                           f'(timeout {self.p.feedback_timeout} s): zero voltage')
            c = self.ctl.watchdog_stop()
            if c is not None:
                self.emit(c)
            self.diag.soon()

    # --------------------------------------------------------- diagnostics --
    def diagnostic_status(self):
        ctl = self.ctl
        vals = {'sync': 'stamp' if self.stamp_sync else 'latest', **ctl.values(),
                'feedback_age_s': self.watchdog.age(), 'drive_enable': self.drive_enabled,
                'kp': self.p.kp, 'kd': self.p.kd, 'ki': self.p.ki,
                **self.cycle_time.report('setpoint_callback')}
        if not self.sim_time:
            vals.update(self.sp_age.report('setpoint_age'))
            # over one control period: the plant may step once more on the old command
            vals.update(self.sp_to_v.report('setpoint_to_voltage',
                                            int(round(self.p.control_period * 1e9))))
        level, msg = ctl.status(self.srv_reset.service_name)
        return (OK, WARN, ERROR)[level], msg, vals


def main(args=None):
    return run(FeedforwardNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
