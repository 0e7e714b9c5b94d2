"""plant_node: the simulated machine (voltage in, strut feedback out).

An adapter over :class:`hexapod_control.simulated.SimulatedMachine`, which
holds the machine: the voltage-driven plant of ``hexapod_control.plant``
integrated in steps of ``integration_step`` (``integrator``: ``frozen``,
``plant.FrozenPlant``, the real-time one; ``rk4``, ``plant.step``, the
reference, always used with ``friction``: the node says so), the drives
(voltages beyond the rail are clamped and counted), their holding brakes
(``hexapod_control.brakes``) and the strut encoders (``encoder_resolution``,
Gaussian ``encoder_noise`` and ``velocity_noise``, seeded by
``noise_seed``).  Publishes ``strut_feedback`` (JointState: encoder position
[m], velocity [m/s], effort [N]: the force of the screw on the nut (82),
``effort: motor`` K_t i / K_a), ``plant/true_pose`` (PoseStamped, for
evaluation) and, every ``marker_period`` s of wall time, ``visualization``
(MarkerArray of struts, platform and base).

Modes (``mode``):

* ``realtime`` — a timer at ``control_period`` advances the plant with the
  newest voltage command by the whole periods since its last step (one when
  on time; a late tick steps the ones it missed on the held voltage, as a
  drive holds its last command, up to ``command_timeout``:
  ``hexapod_control.timing.PeriodClock``); feedback is stamped with that
  simulated time, which keeps the node clock's pace.  Until valid commands
  that take the platform's weight have come steadily for
  ``brake_release_delay`` s the machine stands on its brakes, as a real one
  does at power-up (``hold_until_commanded``; otherwise it would sag under
  gravity while the graph comes up).  A drive that released at the first
  command would meet the first hiccup of a stream still being set up on its
  watchdog.  Watchdog: no valid
  command for ``command_timeout`` s → the drive's watchdog stop
  (``on_command_timeout: brake``, the default): the holding brakes engage
  where the struts are, latched, ERROR ``COMMAND_TIMEOUT_STOP`` on
  /diagnostics (IEC 60204-1 stop category 1); ``coast``: zero voltage (the
  platform sinks under gravity, for studies) and a WARN.
* ``lockstep`` — every valid ``motor_voltages`` message advances the plant by
  exactly one ``control_period``; the plant then publishes feedback and true
  pose stamped with the new simulated time and ``/clock`` (the other nodes run
  with ``use_sim_time``).  At start, and whenever no command arrived for
  ``republish_period`` s (or a new subscriber matched), the current feedback
  and clock are published again with the same stamp, so the loop starts and
  late joiners are never stuck.  Time does not advance without a command.

Holding brakes: ``drive_enable`` false (feedforward_node stopped the drives:
a following-error stop, or no feedback) engages them — the struts stop where
they are, at rest, and stay (in lockstep, time still advances per command).
A latched stop releases only after a ``drive_enable`` true that came after
it, once fresh commands that take the platform's weight came steadily for
``brake_release_delay`` s (real time; lockstep: the first one) — a stray
true, or the zero voltage of a stopped controller, releases nothing —
starting from the currents that hold it where it stands.  The rule and its
stop categories: ``hexapod_control.brakes``.

Refused commands (non-finite, wrong length or layout, beyond the plausible
range of ``hexapod_control.plausibility``) are counted, reported and
ignored (realtime: the previous command stays until the watchdog
expires).
"""
from __future__ import annotations

import time

import numpy as np

from .common import (ERROR, friction_report, HexapodNode, LateTicks, OK, ParamSpec,
                     RawInput, run, WARN, Watchdog)
from .. import brakes as br
from .. import cdr
from .. import conversions as cv
from .. import kinematics as kin
from .. import simulated as sim
from ..timing import PeriodClock

NODE_NAME = 'plant_node'
COMMAND_TIMEOUT_STOP = 'COMMAND_TIMEOUT_STOP'     # the diagnostics' code of the watchdog stop


class PlantNode(HexapodNode):
    NODE_NAME = NODE_NAME
    PARAMS = (
        ParamSpec('mode', 'realtime', 'realtime (wall-clock timer) or lockstep (one control period '
                  'per voltage command, publishes /clock)', choices=('realtime', 'lockstep'),
                  read_only=True),
        ParamSpec('world_frame', 'world', 'frame_id of the true pose and the markers (W)',
                  read_only=True),
        ParamSpec('control_period', 0.001, 'time advanced per control cycle (realtime: timer period; '
                  'lockstep: per voltage command)', 's', range=(1e-4, 0.1), read_only=True),
        ParamSpec('timer_phase', 0.0, 'realtime: where in each control period (fraction, on the '
                  'system clock) the timer ticks (ik_node ticks at 0.2)', '', range=(0.0, 1.0),
                  read_only=True),
        ParamSpec('integration_step', 0.001, 'fixed integration step (RK4 or FrozenPlant); '
                  'control_period must be a whole multiple of it', 's', range=(1e-6, 0.1), read_only=True),
        ParamSpec('initial_pose', lambda model: model.home_pose.tolist(),
                  'pose at start [X, Y, Z, phi, theta, psi], at rest with the currents that hold it '
                  '(default: the machine home pose)', 'm, rad', length=6, read_only=True),
        ParamSpec('friction', False, 'simulate the joint friction of the machine file (when '
                  "friction.coefficient > 0); a much costlier step; feedforward_node's "
                  'enable_friction should agree (both: friction:=true of sim.launch.py / bringup)',
                  read_only=True),
        ParamSpec('effort', 'actuator', 'JointState effort: actuator (force of the screw on the nut '
                  '(82), one more forward-dynamics call) or motor (K_t i / K_a, free)',
                  choices=('actuator', 'motor'), read_only=True),
        ParamSpec('integrator', 'frozen', 'plant integrator: frozen (coefficients frozen per 4 ms '
                  'window, exact steps, far cheaper than RK4; its error against RK4 is bounded in '
                  'the tests) or rk4 '
                  '(plant.step, the reference; always used with friction); '
                  'frozen takes effort: actuator from its window model (no extra dynamics call)',
                  choices=('frozen', 'rk4'), read_only=True),
        ParamSpec('encoder_resolution', 1e-8, 'strut encoder quantum (0: ideal)', 'm',
                  range=(0.0, 1e-3)),
        ParamSpec('encoder_noise', 0.0, 'standard deviation of the encoder position noise', 'm',
                  range=(0.0, 1e-3)),
        ParamSpec('velocity_noise', 0.0, 'standard deviation of the strut velocity noise', 'm/s',
                  range=(0.0, 1.0)),
        ParamSpec('noise_seed', 0, 'seed of the encoder noise', '', range=(0, 2 ** 31 - 1),
                  read_only=True),
        ParamSpec('command_timeout', 0.1, 'watchdog: realtime stops after this long without a '
                  'valid command (on_command_timeout); lockstep reports waiting (wall clock)', 's',
                  range=(0.001, 60.0)),
        ParamSpec('on_command_timeout', 'brake', 'realtime, no valid command for command_timeout: '
                  'brake (the drive watchdog engages the holding brakes, latched until drive_enable '
                  'true and a command that takes the weight; IEC 60204-1 stop category 1) or coast '
                  '(zero voltage: the platform sinks under gravity; for studies)', choices=('brake', 'coast'),
                  read_only=True),
        ParamSpec('hold_until_commanded', True, 'realtime: the machine stands still (its brakes '
                  "hold it) until the first valid motor_voltages command that takes the platform's "
                  'weight; false: it coasts at zero voltage from the start (and sags under gravity '
                  'while the graph comes up)', read_only=True),
        ParamSpec('brake_release_delay', 0.5, 'realtime: the brakes (a start-up hold or a latched '
                  "stop) release once commands that take the platform's weight have come steadily "
                  'this long, none more than command_timeout / 2 apart (0: at the first such '
                  'command); lockstep: at the first', 's', range=(0.0, 10.0), read_only=True),
        ParamSpec('republish_period', 0.25, 'lockstep: publish the current feedback and /clock '
                  'again after this long without a command (wall clock)', 's', range=(0.01, 60.0)),
        ParamSpec('marker_period', 0.1, 'period of the MarkerArray (wall clock; 0: off)', 's',
                  range=(0.0, 60.0), read_only=True),
    )

    def check_params(self, values):
        try:
            sim.substeps(values['control_period'], values['integration_step'])
        except ValueError as e:
            return str(e)
        return None

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = self.p
        c = self.contract
        self.lockstep = p.mode == 'lockstep'
        self.period_ns = int(round(p.control_period * 1e9))
        q0 = np.array(p.initial_pose, dtype=float)
        self.machine = m = sim.SimulatedMachine(
            self.model, q0, p.integration_step, sim.substeps(p.control_period, p.integration_step),
            p.integrator, p.friction, sim.Encoder(p.encoder_resolution, p.encoder_noise,
                                                  p.velocity_noise, p.noise_seed),
            p.effort, hold_at_start=p.hold_until_commanded and not self.lockstep,
            brake_on_timeout=p.on_command_timeout == 'brake', coasting=not self.lockstep,
            release_delay=0.0 if self.lockstep else p.brake_release_delay,
            max_gap=0.5 * p.command_timeout)
        self.release_text = m.brakes.release_rule()
        self.friction_text = friction_report(self.model, m.friction, 'friction', 'simulated')
        self.t_ns = 0 if self.lockstep else self.get_clock().now().nanoseconds
        self.watchdog = Watchdog(p.command_timeout, armed=True)
        self.step_time_max = 0.0
        self.step_time_sum = 0.0
        self.late = LateTicks(p.control_period)     # realtime timer ticks
        # realtime: simulated time on the wall clock; a late tick steps the
        # periods it missed on the held voltage (up to the drive watchdog's time)
        self.sim_clock = PeriodClock(self.period_ns, self.t_ns, max(
            1, int(p.command_timeout / p.control_period)))
        self.last_pub = -np.inf
        self.matched = (0, 0)
        self.last_fb_msg = None                 # serialized JointState of the current state
        self.w_fb = cdr.JointStateWriter(c.joints('strut_feedback'))
        self.w_pose = cdr.PoseStampedWriter(self.p.world_frame)

        self.pub_fb = self.publisher('strut_feedback')
        self.pub_pose = self.publisher('true_pose')
        self.pub_clock = self.publisher('clock') if self.lockstep else None
        self.pub_markers = self.publisher('markers')
        self.in_v = RawInput.float_array(6, c.msg_type('motor_voltages'), self.bounds.voltages)
        self.subscription('motor_voltages', self.on_voltages, raw=True)
        self.stop_message = ''                  # why the brakes are on (a latched stop)
        self.subscription('drive_enable', self.on_drive_enable)
        if self.lockstep:
            self.steady_timer(0.05, self.on_republish_timer)
        else:
            self.servo_timer(p.control_period, self.on_timer, p.timer_phase)
        if p.marker_period > 0:
            self.steady_timer(p.marker_period, self.publish_markers)
        self.publish_state()
        self.get_logger().info(
            f'ready: {p.mode}, {p.control_period * 1e3:g} ms per cycle in {m.n_substeps} '
            f'{m.integrator} step(s)'
            + (' (rk4: friction on)' if m.integrator != p.integrator else '')
            + f', {self.friction_text}, start {np.round(q0, 6).tolist()}')

    def params_changed(self, params, names):
        enc = self.machine.encoder
        enc.resolution, enc.noise = params.encoder_resolution, params.encoder_noise
        enc.velocity_noise = params.velocity_noise

    # ------------------------------------------------------------ commands --
    def on_voltages(self, raw):
        _, (v,) = self.in_v(raw)
        m = self.machine
        cmd = m.command(v, time.monotonic())
        if cmd.clamped:
            self.log.warn('clamp', f'motor_voltages beyond the ±{self.model.motor.voltage_limit} V '
                                   f'rail: clamped ({np.round(v, 3).tolist()})')
        self.watchdog.feed()
        if cmd.released == br.STARTUP:
            self.get_logger().info(f'start-up brakes released: {self.release_text}')
            self.diag.publish()       # a brake transition: reported at once
        elif cmd.released:
            self.log.warn('brakes', f'{cmd.released} cleared: drive_enable true and '
                                    f'{self.release_text}; brakes released')
            self.diag.publish()       # a brake transition: reported at once
        if self.lockstep:
            if not m.braked:
                self.advance(cmd.v)
            self.t_ns += self.period_ns
            self.publish_state()
            self.diag.after_cycle()

    def on_drive_enable(self, msg):
        """drive_enable (the controller's): false engages the holding brakes —
        the struts stop where they are, at rest; true re-enables: the brakes
        release after a steady run of commands that take the platform's weight (the
        drives take over from the holding currents; see hexapod_control.brakes).
        """
        on = bool(msg.data)
        brakes = self.machine.brakes
        if self.machine.drive_enable(on) == 'engaged':
            self.stop_message = 'drive_enable false: standing on the holding brakes'
            self.log.warn('brakes', 'drive_enable false: holding brakes engaged')
            self.diag.publish()       # a brake transition: reported at once
        elif on and brakes.latched:
            self.log.warn('brakes.enable', f'drive_enable true during {brakes.reason}: '
                                           f'the brakes release after {self.release_text}')
            self.diag.soon()

    def on_timer(self):
        self.late.tick()
        m = self.machine
        event = m.tick(self.watchdog.expired)
        if event == 'engaged':
            self.stop_message = (
                f'{COMMAND_TIMEOUT_STOP}: no motor_voltages for {self.watchdog.age():.3f} s '
                f'(command_timeout {self.p.command_timeout} s): the drive watchdog stopped the '
                f'struts on the holding brakes (IEC 60204-1 stop category '
                f'{br.STOP_CATEGORY[br.COMMAND_TIMEOUT]}); latched until drive_enable true and '
                f"a command that takes the platform's weight")
            self.log.warn('command_timeout', self.stop_message)      # (ERROR on /diagnostics)
            self.diag.publish()       # a brake transition: reported at once
        elif event == 'coasting':
            self.log.warn('coast', f'no motor_voltages for {self.watchdog.age():.3f} s: '
                                   'coasting at zero voltage')
            self.diag.publish()       # a brake transition: reported at once
        now = self.get_clock().now().nanoseconds
        if m.braked:
            self.sim_clock.resync(now)                            # braked: time only
            self.t_ns = now
            self.publish_state()
            return
        for _ in range(self.sim_clock.advance(now)):
            self.advance(m.v)
        self.t_ns = self.sim_clock.t_ns
        self.publish_state()
        self.diag.after_cycle()

    def advance(self, v):
        t0 = time.perf_counter()
        self.machine.step(v)
        dt = time.perf_counter() - t0
        self.step_time_sum += dt
        self.step_time_max = max(self.step_time_max, dt)

    # ------------------------------------------------------------- outputs --
    def publish_state(self):
        self.last_fb_msg = self.w_fb.encode(self.t_ns, *self.machine.feedback())
        self.send_state()

    def send_state(self):
        """Feedback, true pose and (lockstep) /clock of the current state."""
        self.pub_fb.publish(self.last_fb_msg)
        # every cycle, matched or not (serialized it costs a few µs; gated on the
        # matched count, recordings missed blocks of true poses the feedback had)
        self.pub_pose.publish(cv.pose_stamped_bytes(self.w_pose, self.machine.state.q, self.t_ns))
        if self.pub_clock is not None:
            self.pub_clock.publish(cv.clock_to_msg(self.t_ns))
        self.last_pub = time.monotonic()

    def on_republish_timer(self):
        """lockstep: publish the current state again when nobody moved the loop on."""
        matched = (self.pub_fb.get_subscription_count(), self.pub_clock.get_subscription_count())
        waited = time.monotonic() - self.last_pub
        if matched != self.matched or waited > self.p.republish_period:
            self.matched = matched
            self.send_state()

    def publish_markers(self):
        ip = kin.inverse_position(self.model, self.machine.state.q)
        self.pub_markers.publish(cv.strut_markers(self.model.base_points, ip.a, self.t_ns,
                                                  self.p.world_frame))

    def diagnostic_status(self):
        m = self.machine
        s, brakes, age = m.state, m.brakes, self.watchdog.age()
        vals = {'mode': self.p.mode, 'time_s': self.t_ns * 1e-9, 'steps': m.steps,
                'commands': m.commands, 'clamped_commands': m.clamped,
                'command_age_s': age, 'command_gap_max_s': self.watchdog.longest_gap,
                'coasting': m.coasting,
                'step_time_mean_ms': 1e3 * self.step_time_sum / max(1, m.steps),
                'step_time_max_ms': 1e3 * self.step_time_max,
                'pose': np.round(s.q, 9).tolist(), 'currents_A': np.round(s.i, 6).tolist(),
                'friction': m.friction, 'integrator': m.integrator,
                'brakes': m.braked, 'stop': brakes.reason,
                'on_command_timeout': self.p.on_command_timeout}
        if m.braked and brakes.release_delay > 0.0:
            vals['steady_commands_s'] = brakes.steady_for(time.monotonic())
        if brakes.reason in br.STOP_CATEGORY:
            vals['stop_category'] = br.STOP_CATEGORY[brakes.reason]
            vals['enabled_since_stop'] = brakes.enabled_since_stop
        level, msg = OK, 'running'
        if self.lockstep:
            if m.commands == 0:
                level, msg = OK, 'waiting for the first motor_voltages'
            elif self.watchdog.expired:
                level, msg = WARN, f'no motor_voltages for {age:.3f} s: time stopped'
        else:
            vals['late_cycles'] = self.late.count
            vals['caught_up_periods'] = self.sim_clock.caught_up
            vals['unsimulated_s'] = self.sim_clock.lost_ns * 1e-9
            # steps taken on the command of the step before (none arrived in the
            # period): the setpoint -> voltage chain missed the step, one period
            # more of delay in the loop
            vals['steps_on_previous_command'] = m.repeated
            if brakes.reason == br.STARTUP:
                level, msg = OK, f'holding (brakes) until {self.release_text}'
            elif m.coasting:
                level, msg = WARN, f'no motor_voltages for {age:.3f} s: coasting at zero voltage'
        releasing = (f'; re-enabled: releasing after {self.release_text}'
                     if brakes.enabled_since_stop else '')
        if brakes.reason == br.DRIVE_DISABLED:               # the controller's stop, either mode
            level, msg = WARN, ('drive_enable false: standing on the holding brakes (the '
                                "controller's stop, IEC 60204-1 category 0)" + releasing)
        elif brakes.reason == br.COMMAND_TIMEOUT:            # the drive's own watchdog stop
            level, msg = ERROR, self.stop_message + releasing
        return level, msg, vals


def main(args=None):
    return run(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
