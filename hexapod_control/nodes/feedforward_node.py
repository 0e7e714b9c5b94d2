"""feedforward_node: computed torque + joint-space PD(+I) -> motor voltages.

Inputs: ``setpoint/cartesian`` (q, q̇, q̈ at the servo rate) and
``strut_feedback`` (l, l̇).  One control cycle:

1. ``dynamics.inverse_dynamics(model, q, q̇, q̈)`` — rigid body, drive
   inertia and damping (82), and joint friction (§10) when the machine file
   has μ > 0 — split into its six terms, each with an ``enable_<term>``
   parameter.  Published: ``feedforward/joint_forces`` (effort = actuator force
   fᵢ (70) of the enabled rigid-body terms [N]; position/velocity = the strut
   setpoint) and ``feedforward/terms/<term>`` (motor torque / K_a [N]).
2. Feedback on the strut error e = l_set − l, ė = l̇_set − l̇:
   F_fb = Kp e + Kd ė + Ki ∫e (∫ clamped: |Ki ∫e| ≤ integral_limit).
3. τ_m = K_a (Σ enabled terms + F_fb); i = τ_m / K_t (94);
   v = R i + K_b θ̇_m(l̇_set) (95), (96) [+ L di/dt with di/dt the change of i
   over one control period, ``inductance_compensation``], clamped to the
   machine's voltage limit, published on ``motor_voltages``.
   Steps 2 and 3 are the core's :class:`hexapod_control.control.JointServo`.

Synchronisation (``sync``): ``stamp`` computes a cycle only when it holds a
feedback message and a setpoint with the *same* stamp (the lockstep loop is
then deterministic whatever order messages arrive in) and computes each stamp
once; ``latest`` computes on every setpoint with the latest feedback (real
time), its length extrapolated by l̇ to the setpoint's stamp (at most two
periods: the plant and ik tick independently); ``auto`` = stamp with
use_sim_time, else latest.  Voltages wait until the voltage topic has a
subscriber (never lost to discovery).

Default gains follow from the drive model (``control.default_gains``).
Safety: refused inputs (non-finite, wrong names or lengths, wrong frame,
values beyond the machine's plausible ranges (``hexapod_control.plausibility``),
stamps going back or outside the stamp window, a setpoint outside the stroke)
are counted and reported and never reach the output, nor advance any state;
a cycle whose computation fails numerically still sends voltages for its
stamp (the hold of the last regulated pose at rest, ``NUMERIC_FAILURE``);
a setpoint that jumps beyond the step bound is counted and reported and the machine is held, under control, at the last
accepted pose (at rest) — for it and for every later setpoint as far from
that pose; no feedback for
``feedback_timeout`` s → zero voltage, integrator reset, ERROR on
/diagnostics; the output is always finite and within ±voltage_limit.

Following-error trip (``following_error_limit``, latched, see
:meth:`FeedforwardNode.supervise`): a strut error |l_set − l| beyond the
limit (a loop that cannot keep up, a stuck or overloaded strut) stops the
machine under control — stage 1, FOLLOWING_ERROR_HOLD: the struts are
regulated to their measured lengths at the trip, at rest, with the
feedforward at rest at the last accepted pose; setpoints are still validated
and taken but drive nothing — and, when even that hold loses the limit,
stage 2, FOLLOWING_ERROR_STOP: zero voltage.  The ``reset_fault`` service
(std_srvs/Trigger, name in the contract) clears it once the setpoint is back
within the limit of the measured lengths.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import cdr
from .. import conversions as cv
from .. import control
from ..control import DESIGN_PERIOD, default_gains
from .. import dynamics as dyn
from .. import kinematics as kin
from .common import (ERROR, OK, STAMP_PARAMS, WARN, HexapodNode, ParamSpec, RawInput, Watchdog,
                     WindowSamples, WindowStats, friction_report, run)

NODE_NAME = 'feedforward_node'

SETPOINT_JUMP = 'SETPOINT_JUMP'
SETPOINT_OUT_OF_RANGE = 'SETPOINT_OUT_OF_RANGE'
# following-error trip stages (the diagnostics' `fault` value; '' when none)
FOLLOWING_ERROR_HOLD = 'FOLLOWING_ERROR_HOLD'      # stage 1: controlled stop at the measured lengths
FOLLOWING_ERROR_STOP = 'FOLLOWING_ERROR_STOP'      # stage 2: the hold failed too, zero voltage
NUMERIC_FAILURE = 'NUMERIC_FAILURE'    # a cycle's computation failed: its stamp got the hold
F_TERMS = ('rigid_inertial', 'coriolis', 'gravity', 'friction')    # parts of fᵢ (70)
MAX_GAP_PERIODS = 10      # the step bound scales with the stamp gap up to this many periods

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
                                         'plant_node\'s friction (both: friction:=true of '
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
                  'voltage and an ERROR on /diagnostics (wall clock)', 's', range=(0.001, 60.0)),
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
        ParamSpec('terms_decimation', 1, 'publish the per-term topics every N-th cycle', '',
                  range=(1, 100000)),
        *STAMP_PARAMS,
    )

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        c = self.contract
        self.pose_names = c.joints('setpoint_cartesian')
        self.strut_names = c.joints('strut_feedback')
        self.terms = c.terms()
        sim = self.get_parameter('use_sim_time').value
        self.sim_time = bool(sim)
        self.sp_age = WindowStats()           # setpoint stamp -> its callback (real time)
        self.cycle_time = WindowStats()       # setpoint callback: parse, cycle, publish
        self.sp_to_v = None if sim else WindowSamples()    # ns, setpoint stamp -> voltages published
        self.stamp_sync = self.p.sync == 'stamp' or (self.p.sync == 'auto' and sim)
        self.sp_guard = self.stamp_guard()
        self.fb_guard = self.stamp_guard()
        self.setpoints = {}                # stamp -> (q, qd, qdd, l)
        self.last_sp = None                # last accepted (q, qd, qdd, l)
        self.fb = None                     # (stamp, l, ld)
        self.done_stamp = None
        self.pending = None                # voltages computed before the plant subscribed
        self.v_matched = False             # the voltage topic has had a subscriber
        self.servo = control.JointServo(self.model, self.p.kp, self.p.kd, self.p.ki,
                                        self.p.integral_limit, self.p.control_period,
                                        self.p.inductance_compensation)    # ∫e, i_prev
        self.watchdog = Watchdog(self.p.feedback_timeout)
        self.cycles = 0
        self.zero_outputs = 0
        self.clamped = 0
        self.last_v = np.zeros(6)
        self.last_output_zero = True
        self.friction_on = False
        # following-error trip (supervise): fault '' / FOLLOWING_ERROR_HOLD / _STOP,
        # the setpoint held while tripped (q at the trip, at rest, the measured l),
        # what tripped (strut index, |e| [m]), the trip count, the largest |e| seen
        self.fault_code = ''
        self.hold_sp = None
        self.fault_at = (0, 0.0)
        self.fe_trips = 0
        self.fe_max = 0.0
        self.last_ok_sp = None             # what the last computed cycle regulated to
        self.sends = 0                     # voltage messages sent (or held back for the plant)
        self.numeric_failures = 0
        self.last_numeric_failure = ''
        self.params_changed(self.p, set())

        self.w_v = cdr.Float64ArrayWriter(6)                 # messages serialized once per cycle
        self.w_js = cdr.JointStateWriter(self.strut_names)
        self.pub_v = self.publisher('motor_voltages')
        self.pub_f = self.publisher('joint_forces')
        self.pub_terms = {t: self.publisher('feedforward_terms', term=t) for t in self.terms}
        self.pub_enable = self.publisher('drive_enable')
        self.drive_enabled = None                 # last published drive_enable
        self.update_drive_enable()
        # raw subscriptions: our writers' layout read by offsets, anything else the
        # general way; every field checked against its plausibility box
        self.in_sp = RawInput.trajectory(self.pose_names, self.p.world_frame,
                                         c.msg_type('setpoint_cartesian'), self.bounds.cartesian)
        self.in_fb = RawInput.joint_state(self.strut_names, c.msg_type('strut_feedback'),
                                          self.bounds.joint_state)
        self.subscription('setpoint_cartesian', self.on_setpoint, raw=True)
        self.subscription('strut_feedback', self.on_feedback, raw=True)
        self.srv_reset = self.service('reset_fault', self.on_reset_fault)
        self.steady_timer(0.02, self.on_watchdog_timer)
        g = default_gains(self.model, self.p.control_period)
        self.get_logger().info(
            f'ready: sync={"stamp" if self.stamp_sync else "latest"}, kp={self.p.kp:.4g} N/m, '
            f'kd={self.p.kd:.4g} N*s/m, ki={self.p.ki:.4g} N/(m*s) (defaults for '
            f'{g["bandwidth_hz"]:g} Hz at {1e3 * self.p.control_period:g} ms; strut mass '
            f'{g["mass"]:.0f} kg, back-emf damping {g["back_emf_damping"]:.3g} N*s/m), '
            f'{friction_report(self.model, self.friction_on, "enable_friction", "compensated")}')

    def params_changed(self, params, names):
        p = params
        self.enabled = {t: bool(getattr(p, f'enable_{t}')) for t in dyn.TERM_KEYS}
        self.friction_on = self.enabled['friction'] and self.model.friction.enabled
        # the solve's own totals are the feedforward when every term it contains is
        # enabled (without friction in the solve, enable_friction does not matter)
        self.all_enabled = all(on for t, on in self.enabled.items()
                               if t != 'friction' or self.friction_on)
        self.watchdog.timeout = p.feedback_timeout
        self.servo.set_gains(p.kp, p.kd, p.ki, p.integral_limit)
        self.servo.inductance_compensation = bool(p.inductance_compensation)

    # -------------------------------------------------------------- inputs --
    def on_setpoint(self, raw):
        t0 = time.perf_counter()
        arrival = time.time_ns()
        try:
            self.take_setpoint(raw, arrival)
        finally:
            self.cycle_time.add(time.perf_counter() - t0)
            self.diag.after_cycle()

    def take_setpoint(self, raw, arrival):
        stamp, (q, qd, qdd) = self.in_sp(raw)
        # not backwards but outside the stamp window: refused before it is compared
        # with anything (a backwards one is refused below, as a jump or as backwards)
        if self.sp_guard.last is None or stamp >= self.sp_guard.last:
            self.sp_guard.check_window(stamp, arrival if not self.sim_time else self.now_ns())
        if not self.sim_time:
            self.sp_age.add((arrival - stamp) * 1e-9)
        jump = None
        if self.last_sp is not None:
            # on floats: six numbers (each numpy call costs µs in a cache-cold cycle)
            d = [abs(a - b) for a, b in zip(q.tolist(), self.last_sp[0].tolist())]
            dx, da = max(d[:3]), max(d[3:])
            # per period of stamp difference (since the last accepted setpoint,
            # whose stamp the guard holds): a best-effort reader that fell behind
            # drops samples of a smooth stream; at most MAX_GAP_PERIODS
            gap = (stamp - self.sp_guard.last) * 1e-9 / self.p.control_period
            k = min(max(1.0, gap), MAX_GAP_PERIODS)
            if dx > k * self.p.max_setpoint_step or da > k * self.p.max_setpoint_rotation:
                jump = (f'setpoint moved {dx:.6f} m / {da:.6f} rad in {gap:.3g} control periods '
                        f'(bounds {self.p.max_setpoint_step} m / {self.p.max_setpoint_rotation} '
                        f'rad per period, for at most {MAX_GAP_PERIODS}); holding the last one')
                if stamp < self.sp_guard.last:
                    raise cv.InputError(SETPOINT_JUMP, jump)    # stale too: nothing to hold for it
        self.sp_guard.check(stamp)
        if jump is None:
            l = kin.strut_lengths(self.model, q)
            lo, hi = self.model.strut.length_range
            if l.min() < lo or l.max() > hi:
                raise cv.InputError(SETPOINT_OUT_OF_RANGE, f'setpoint strut lengths '
                                    f'{np.round(l, 4).tolist()} outside [{lo}, {hi}] m')
            sp = (q, qd, qdd, l)
        else:
            # hold: the last accepted pose at rest, still under control (gravity
            # and the PD keep the machine there), for this cycle and every later
            # setpoint that is as far from it
            z = np.zeros(6)
            sp = (self.last_sp[0], z, z, self.last_sp[3])
        self.sp_guard.accept(stamp)
        self.last_sp = sp
        if self.stamp_sync:
            self.setpoints[stamp] = sp
            if len(self.setpoints) > 64:
                for k in sorted(self.setpoints)[:-64]:
                    del self.setpoints[k]
            self.try_cycle()
        else:
            self.latest_cycle(stamp, sp)
        if jump is not None:
            raise cv.InputError(SETPOINT_JUMP, jump)

    def on_feedback(self, raw):
        stamp, (l, ld) = self.in_fb(raw)
        self.fb_guard.take(stamp, self.now_ns())
        self.fb = (stamp, l, ld)
        if self.watchdog.tripped and self.hold_sp is not None:
            # the feedback is back after a watchdog stop (zero voltage, the drives'
            # brakes): a latched following-error hold holds where the struts
            # stand now, not at lengths from before the stop (taken from
            # feedback that was going stale, extrapolated)
            self.hold_sp = (self.hold_sp[0], self.hold_sp[1], self.hold_sp[2], l.copy())
            self.servo.reset()
        self.watchdog.feed()
        if self.stamp_sync:
            self.try_cycle()
            self.diag.after_cycle()

    # -------------------------------------------------------------- cycles --
    def try_cycle(self):
        """stamp sync: compute once per stamp held by both feedback and setpoint."""
        if self.fb is None:
            return
        t = self.fb[0]
        if t == self.done_stamp:
            self.flush()
            return
        sp = self.setpoints.get(t)
        if sp is None:
            return
        for k in [k for k in self.setpoints if k <= t]:
            del self.setpoints[k]
        self.cycle(t, sp)            # sends voltages for t whatever happens, then t is done

    def latest_cycle(self, stamp, sp):
        if self.fb is None:
            return
        if self.watchdog.expired:
            self.output_zero(stamp)
            return
        self.cycle(stamp, sp)

    def cycle(self, stamp, sp):
        """One control cycle for ``stamp``; it always ends in voltages sent for
        that stamp (and, stamp sync, the stamp marked done): the computed ones
        or, when the computation fails numerically (a non-finite or
        overflowing intermediate, a singular solve), the safe output — the
        hold of the last pose a cycle regulated to, at rest (stop category 2),
        or, if that fails too or there is none, zero voltage."""
        sends = self.sends
        try:
            self.compute_cycle(stamp, sp)
            return
        except (ArithmeticError, ValueError, np.linalg.LinAlgError) as ex:
            if self.sends != sends:
                raise                 # after its voltages went out (the terms): nothing to replace
            self.numeric_failures += 1
            self.last_numeric_failure = f'{type(ex).__name__}: {ex} at stamp {stamp}'
            self.log.error('numeric', f'cycle failed numerically ({self.last_numeric_failure}): '
                           'holding the last regulated pose at rest')
            self.diag.reject('cycle', NUMERIC_FAILURE, self.last_numeric_failure)
        if self.last_ok_sp is not None:
            z = np.zeros(6)
            try:
                self.compute_cycle(stamp, (self.last_ok_sp[0], z, z, self.last_ok_sp[3]))
                return
            except (ArithmeticError, ValueError, np.linalg.LinAlgError) as ex:
                self.log.error('numeric.hold', f'the hold failed too ({type(ex).__name__}: {ex}): '
                               'zero voltage')
        self.output_zero(stamp)

    def compute_cycle(self, stamp, sp):
        """One control cycle: inverse dynamics -> PD+I -> DC motor model -> publish.
        Raises (nothing sent, servo state kept) when a number is not finite
        before the voltages are sent."""
        q, qd, qdd, l_set = sp
        t_fb, l, ld = self.fb
        model, p = self.model, self.p
        if not self.stamp_sync and t_fb != stamp:
            # real time: the newest feedback is from another instant than the
            # setpoint (the plant and ik tick independently); the error is taken
            # at the setpoint's stamp, l extrapolated by l̇ over at most 2 periods
            dt = min(max((stamp - t_fb) * 1e-9, -2.0 * p.control_period), 2.0 * p.control_period)
            l = l + ld * dt
        sp = self.supervise(sp, l)
        if sp is None:
            self.output_zero(stamp)                 # FOLLOWING_ERROR_STOP (latched)
            return
        q, qd, qdd, l_set = sp
        # the term split is a large part of the solve: only when it is published or
        # summed; decimated, it is computed after the voltages went out (its cycle
        # would otherwise be the slow one in ten, the tail of the latency)
        publish_terms = (self.cycles + 1) % p.terms_decimation == 0
        split_now = not self.all_enabled or (publish_terms and p.terms_decimation == 1)
        res = dyn.inverse_dynamics(model, q, qd, qdd, friction=self.friction_on, terms=split_now)
        terms = res.terms
        ld_set = res.ld                                                        # (15)
        if self.all_enabled:
            f = res.strut_forces
            ff = res.motor_torques / model.drive.K_a
        else:
            f = sum(terms[t] for t in F_TERMS if self.enabled[t]) + np.zeros(6)
            ff = sum(terms[t] for t in dyn.TERM_KEYS if self.enabled[t]) + np.zeros(6)
        v, clamped = self.servo.step(ff, l_set, ld_set, l, ld)   # PD+I, (82)-(96); raises: state kept
        if clamped:
            self.clamped += 1
        self.send(v, stamp)
        self.last_ok_sp = sp
        if self.sp_to_v is not None:
            self.sp_to_v.add(time.time_ns() - stamp)       # real time: stamp -> voltages sent
        self.cycles += 1
        self.pub_f.publish(self.w_js.encode(stamp, l_set, ld_set, f))
        if publish_terms:
            if terms is None:
                terms = dyn.inverse_dynamics(model, q, qd, qdd, friction=self.friction_on,
                                             terms=True).terms
            for t, pub in self.pub_terms.items():
                val = terms[t] if self.enabled[t] else np.zeros(6)
                pub.publish(self.w_js.encode(stamp, effort=val))

    def supervise(self, sp, l):
        """Following-error trip, latched: the setpoint this cycle regulates to,
        or None for zero voltage.

        Normal operation: ``sp``, unless max|l_set − l| > following_error_limit
        (0: off).  Then stage 1, FOLLOWING_ERROR_HOLD: from this cycle on the
        struts are regulated to ``l`` — their lengths at the trip — at rest,
        with the feedforward at rest at the last accepted pose, the shape of
        the SETPOINT_JUMP hold, ``(q, 0, 0, l)``; integrator and di/dt
        restart.  Stage 2, FOLLOWING_ERROR_STOP: the struts left the held
        lengths by more than the limit (the controller cannot hold them):
        None from then on.  Only the reset_fault service clears either."""
        lim = self.p.following_error_limit
        if self.hold_sp is None:
            e = np.abs(sp[3] - l)
            emax = float(e.max())
            if emax > self.fe_max:
                self.fe_max = emax
            if lim <= 0 or not emax > lim:
                return sp
            z = np.zeros(6)
            self.hold_sp = (sp[0], z, z, l.copy())
            self.servo.reset()
            self.fe_trips += 1
            self.fault_code = FOLLOWING_ERROR_HOLD
            self.fault_at = (int(np.argmax(e)), emax)
            self.log.error('following_error', self.fault_message())
            self.diag.soon()
            return self.hold_sp
        if self.fault_code == FOLLOWING_ERROR_STOP:
            return None
        e = np.abs(self.hold_sp[3] - l)
        emax = float(e.max())
        if lim > 0 and emax > lim:
            self.fault_code = FOLLOWING_ERROR_STOP
            self.fault_at = (int(np.argmax(e)), emax)
            self.update_drive_enable()
            self.log.error('following_error.stop', self.fault_message())
            self.diag.soon()
            return None
        return self.hold_sp

    def fault_message(self) -> str:
        k, e = self.fault_at
        lim = self.p.following_error_limit
        if self.fault_code == FOLLOWING_ERROR_HOLD:
            what = (f'following error: strut_{k + 1} {e:.6f} m from its setpoint (limit {lim} m): '
                    f'controlled stop, holding the struts at their measured lengths at the trip '
                    f'({FOLLOWING_ERROR_HOLD}, stage 1)')
        else:
            what = (f'following error: strut_{k + 1} {e:.6f} m from its held length (limit {lim} '
                    f'm): the hold failed, zero voltage ({FOLLOWING_ERROR_STOP}, stage 2)')
        return (f'{what}; to reset, publish a pose_target at the estimated pose so that the '
                f'setpoint comes back to the machine, then call {self.srv_reset.service_name} '
                f'(std_srvs/Trigger)')

    def on_reset_fault(self, request, response):
        """reset_fault (std_srvs/Trigger): clear a following-error trip when the
        current setpoint's strut lengths are within the limit of the measured
        ones (resuming would not jump).  Then, or without a fault, while the
        drives may be enabled, it sends drive_enable true again: the
        operator's re-enable of drives that stopped on their own command
        watchdog (plant_node releases them only at a command that holds the
        platform)."""
        if not self.fault_code:
            msg = 'no fault: nothing to reset'
            if self.drive_enabled:
                from std_msgs.msg import Bool
                self.pub_enable.publish(Bool(data=True))
                msg += '; drive_enable true sent again (re-enables drives stopped by their watchdog)'
                self.get_logger().info(msg)
            response.success, response.message = True, msg
            return response
        if self.fb is None or self.watchdog.expired or self.last_sp is None:
            response.success = False
            response.message = (f'{self.fault_code} not reset: no current strut_feedback or '
                                f'setpoint to check the resumption against')
            return response
        e = self.last_sp[3] - self.fb[1]
        k = int(np.argmax(np.abs(e)))
        lim = self.p.following_error_limit
        if lim > 0 and abs(e[k]) > lim:
            response.success = False
            response.message = (
                f'{self.fault_code} not reset: the setpoint of strut_{k + 1} is {e[k]:+.6f} m '
                f'from its measured length (limit {lim} m): resuming would jump.  Publish a '
                f'pose_target at the estimated pose (pose_estimate) so that ik_node brings the '
                f'setpoint back to the machine, then call this service again')
            return response
        fault = self.fault_code
        self.fault_code = ''
        self.hold_sp = None
        self.update_drive_enable()
        self.servo.reset()
        msg = (f'{fault} reset: following setpoints again (largest setpoint - measured strut '
               f'length {abs(e[k]):.6f} m, strut_{k + 1})')
        if self.drive_enabled:
            # the operator's one reset also re-enables drives that latched their own
            # watchdog stop meanwhile (a controller restarted, a link cut)
            from std_msgs.msg import Bool
            self.pub_enable.publish(Bool(data=True))
            msg += '; drive_enable true sent'
        self.get_logger().info(msg)
        self.diag.soon()
        response.success, response.message = True, msg
        return response

    def update_drive_enable(self):
        """drive_enable: false while the drives are stopped — a following-error
        stop (latched until reset_fault) or no strut_feedback within
        feedback_timeout (until it returns) — so that a machine holds on its
        brakes rather than sinking at zero voltage; published on each change."""
        on = not (self.fault_code == FOLLOWING_ERROR_STOP or self.watchdog.expired)
        if on != self.drive_enabled:
            from std_msgs.msg import Bool
            self.drive_enabled = on
            self.pub_enable.publish(Bool(data=on))
            if self.cycles or not on:
                self.get_logger().info(f'drive_enable: {str(on).lower()}')

    def send(self, v, stamp=None):
        """Publish the voltages v (6,) [V] of the cycle for ``stamp`` (stamp
        sync: that stamp is then done, even while they wait for the plant
        to subscribe)."""
        if stamp is not None and self.stamp_sync:
            self.done_stamp = stamp
        self.sends += 1
        self.last_v = v
        self.last_output_zero = not np.any(v)
        msg = self.w_v.encode(v)
        # until the plant has subscribed once, hold the newest command back (never
        # lost to discovery); after that, no matched-count query on the hot path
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

    def output_zero(self, stamp=None):
        self.servo.reset()
        self.zero_outputs += 1
        self.send(np.zeros(6), stamp)

    def on_watchdog_timer(self):
        self.flush()
        self.update_drive_enable()
        if self.watchdog.expired and not self.watchdog.tripped:
            self.watchdog.tripped = True
            self.log.error('watchdog', f'no strut_feedback for {self.watchdog.age():.3f} s '
                           f'(timeout {self.p.feedback_timeout} s): zero voltage')
            if not self.last_output_zero:
                self.output_zero()
            else:
                self.servo.reset()
            self.diag.soon()

    # --------------------------------------------------------- diagnostics --
    def diagnostic_status(self):
        vals = {'sync': 'stamp' if self.stamp_sync else 'latest', 'cycles': self.cycles,
                'zero_outputs': self.zero_outputs, 'clamped_cycles': self.clamped,
                'friction': self.friction_on,
                'feedback_age_s': self.watchdog.age(),
                'last_voltages_V': np.round(self.last_v, 6).tolist(),
                'integral_force_N': [round(x, 6) for x in self.servo.integral_force()],
                'kp': self.p.kp, 'kd': self.p.kd, 'ki': self.p.ki,
                'fault': self.fault_code, 'following_error_trips': self.fe_trips,
                'drive_enable': self.drive_enabled,
                'following_error_max_m': self.fe_max,
                'numeric_failures': self.numeric_failures,
                **self.cycle_time.report('setpoint_callback')}
        if not self.sim_time:
            vals.update(self.sp_age.report('setpoint_age'))
            # over one control period: the plant may step once more on the old command
            vals.update(self.sp_to_v.report('setpoint_to_voltage',
                                            int(round(self.p.control_period * 1e9))))
        if self.fb is not None and self.last_sp is not None:
            vals['strut_error_m'] = (self.last_sp[3] - self.fb[1]).tolist()
        level, msg = OK, 'running'
        if not self.watchdog.fed:
            level, msg = WARN, 'waiting for strut_feedback'
        elif self.watchdog.expired:
            level, msg = ERROR, (f'no strut_feedback for {self.watchdog.age():.3f} s: '
                                 f'zero voltage')
        elif self.last_sp is None:
            level, msg = WARN, 'waiting for setpoint/cartesian'
        if self.fault_code:
            level, msg = ERROR, self.fault_message() + ('' if level < ERROR else f'; {msg}')
        return level, msg, vals


def main(args=None):
    return run(FeedforwardNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
