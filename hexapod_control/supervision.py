"""feedforward_node's rules as plain objects, numpy only: the setpoint gate,
stamp synchronisation, the following-error supervisor, and the controller
that composes them with the inverse dynamics and the servo law.

A setpoint is (q, q̇, q̈, l_set): the pose [X, Y, Z, φ, θ, ψ] in W [m, rad],
its rates and accelerations, each (6,), and the strut lengths l_set (6,) [m]
of (8).  Stamps are integer nanoseconds; lengths l, rates l̇ (6,) [m, m/s].

:class:`SetpointGate` — what a setpoint must pass before it drives anything:
the stamp window and order of a stamp guard (``conversions.StampGuard``),
then the step bound: the largest change of X, Y, Z (``max_step`` [m]) and of
an Euler angle (``max_rotation`` [rad]) per control period of stamp
difference from the last accepted setpoint, the gap counted as at least one
and at most :data:`MAX_GAP_PERIODS` periods (a real-time reader that fell
behind drops samples of a smooth stream).  A jump beyond it is accepted as
the hold of the last accepted pose at rest, ``(q_last, 0, 0, l_last)`` —
the machine stays under control there — and reported (``SETPOINT_JUMP``);
every later setpoint as far from that pose is held the same way.  A jump
stamped before the last accepted one is only refused.  A setpoint whose
strut lengths leave the stroke is refused (``SETPOINT_OUT_OF_RANGE``).  A
refusal changes nothing (neither the guard nor the last setpoint).

:class:`StampSync` — lockstep (``sync: stamp``): a cycle is computed only
for a stamp that both a feedback message and a setpoint carry, once per
stamp, whatever order they arrive in; at most :attr:`StampSync.DEPTH`
setpoints wait for their feedback.

:class:`FollowingErrorSupervisor` — the following-error trip, latched:
max|l_set − l| beyond ``limit`` (0: off) is stage 1, ``FOLLOWING_ERROR_HOLD``:
the struts are regulated to their lengths at the trip, at rest, with the
feedforward at rest at the pose of the trip; if they then leave those
lengths by more than the limit (the hold fails too), stage 2,
``FOLLOWING_ERROR_STOP``: zero voltage, drives disabled.  Only
:meth:`~FollowingErrorSupervisor.reset` clears it, and only once the
setpoint is back within the limit of the measured lengths (resuming would
not jump).

:class:`FeedforwardController` — one control cycle:

1. ``dynamics.inverse_dynamics(model, q, q̇, q̈)`` — rigid body, drive
   inertia and damping (82), and joint friction (§10) when the machine file
   has μ > 0 — with the terms enabled (``set_terms``): their sum is the
   feedforward force (motor torque / K_a [N]), that of the rigid-body terms
   the actuator force fᵢ (70).
2. Feedback on the strut error e = l_set − l, ė = l̇_set − l̇:
   F_fb = Kp e + Kd ė + Ki ∫e (∫ clamped: |Ki ∫e| ≤ integral_limit).
3. τ_m = K_a (Σ enabled terms + F_fb); i = τ_m / K_t (94);
   v = R i + K_b θ̇_m(l̇_set) (95), (96) [+ L di/dt with di/dt the change of i
   over one control period], clamped to the machine's voltage limit.
   Steps 2 and 3 are ``control.JointServo``.

The supervisor decides first what the cycle regulates to.  A cycle whose
computation fails numerically sends the hold of the last regulated pose at
rest instead (``NUMERIC_FAILURE``), or zero voltage if that fails too.  In
real time (``sync: latest``) every setpoint is computed with the newest
feedback, its length extrapolated by l̇ to the setpoint's stamp over at most
two control periods (the plant and ik tick independently); with the
feedback watchdog expired the output is zero.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from . import dynamics as dyn
from . import kinematics as kin
from .plausibility import InputError

__all__ = ['SETPOINT_JUMP', 'SETPOINT_OUT_OF_RANGE', 'FOLLOWING_ERROR_HOLD',
           'FOLLOWING_ERROR_STOP', 'NUMERIC_FAILURE', 'MAX_GAP_PERIODS', 'F_TERMS',
           'FOLLOW', 'TRIP', 'HOLD', 'STOP', 'REPEATED',
           'SetpointGate', 'StampSync', 'FollowingErrorSupervisor', 'Cycle',
           'FeedforwardController']

SETPOINT_JUMP = 'SETPOINT_JUMP'
SETPOINT_OUT_OF_RANGE = 'SETPOINT_OUT_OF_RANGE'
# following-error trip stages (the diagnostics' `fault` value; '' when none)
FOLLOWING_ERROR_HOLD = 'FOLLOWING_ERROR_HOLD'      # stage 1: controlled stop at the lengths
FOLLOWING_ERROR_STOP = 'FOLLOWING_ERROR_STOP'      # stage 2: the hold failed too, zero voltage
NUMERIC_FAILURE = 'NUMERIC_FAILURE'    # a cycle's computation failed: its stamp got the hold
F_TERMS = ('rigid_inertial', 'coriolis', 'gravity', 'friction')    # parts of fᵢ (70)
MAX_GAP_PERIODS = 10      # the step bound scales with the stamp gap up to this many periods

# FollowingErrorSupervisor.step's actions
FOLLOW = 'follow'         # regulate to the setpoint
TRIP = 'trip'             # stage 1 begins this cycle: hold, the servo state restarts
HOLD = 'hold'             # stage 1 goes on: regulate to the held lengths
STOP = 'stop'             # stage 2: zero voltage
# FeedforwardController: the feedback's stamp already had its voltages
REPEATED = 'repeated'

_NUMERIC = (ArithmeticError, ValueError, np.linalg.LinAlgError)


class SetpointGate:
    """The setpoint gate of one controller (see the module docstring).

    ``guard``: the input's stamp guard (``check_window``, ``check``,
    ``accept``, ``last``: a ``conversions.StampGuard``); ``period``: the
    control period [s]; ``max_step`` [m], ``max_rotation`` [rad]: the step
    bound per period (attributes, read at every setpoint); ``age``: None or
    a ``timing.WindowStats`` that gets now − stamp [s] of every setpoint
    inside the stamp window.  ``last``: the last accepted setpoint.
    """

    __slots__ = ('model', 'guard', 'period', 'max_step', 'max_rotation', 'age', 'last')

    def __init__(self, model, guard, period: float, max_step: float, max_rotation: float,
                 age=None):
        self.model, self.guard, self.age = model, guard, age
        self.period = float(period)
        self.max_step, self.max_rotation = float(max_step), float(max_rotation)
        self.last = None

    def take(self, stamp: int, q, qd, qdd, now_ns: int):
        """Pass the setpoint (q, q̇, q̈) (6,) stamped ``stamp`` [ns] at the
        clock reading ``now_ns`` [ns]: ``(sp, jump)`` with ``sp`` the setpoint
        accepted, ``(q, q̇, q̈, l_set)``, or the hold ``(q_last, 0, 0,
        l_last)``, and ``jump`` None or the reason of the hold (to report as
        ``SETPOINT_JUMP`` once the cycle ran).  Raises InputError (the stamp
        guard's codes, SETPOINT_JUMP, SETPOINT_OUT_OF_RANGE) with nothing
        changed.
        """
        guard = self.guard
        # not backwards but outside the stamp window: refused before it is compared
        # with anything (a backwards one is refused below, as a jump or as backwards)
        if guard.last is None or stamp >= guard.last:
            guard.check_window(stamp, now_ns)
        if self.age is not None:
            self.age.add((now_ns - stamp) * 1e-9)
        jump = None
        last = self.last
        if last is not None:
            # on floats: six numbers (each numpy call costs µs in a cache-cold cycle)
            d = [abs(a - b) for a, b in zip(q.tolist(), last[0].tolist())]
            dx, da = max(d[:3]), max(d[3:])
            # per period of stamp difference since the last accepted setpoint (whose
            # stamp the guard holds)
            gap = (stamp - guard.last) * 1e-9 / self.period
            k = min(max(1.0, gap), MAX_GAP_PERIODS)
            if dx > k * self.max_step or da > k * self.max_rotation:
                jump = (f'setpoint moved {dx:.6f} m / {da:.6f} rad in {gap:.3g} control periods '
                        f'(bounds {self.max_step} m / {self.max_rotation} rad per period, for at '
                        f'most {MAX_GAP_PERIODS}); holding the last one')
                if stamp < guard.last:
                    raise InputError(SETPOINT_JUMP, jump)    # stale too: nothing to hold for it
        guard.check(stamp)
        if jump is None:
            l = kin.strut_lengths(self.model, q)
            lo, hi = self.model.strut.length_range
            if l.min() < lo or l.max() > hi:
                raise InputError(SETPOINT_OUT_OF_RANGE, f'setpoint strut lengths '
                                 f'{np.round(l, 4).tolist()} outside [{lo}, {hi}] m')
            sp = (q, qd, qdd, l)
        else:
            z = np.zeros(6)
            sp = (last[0], z, z, last[3])
        guard.accept(stamp)
        self.last = sp
        return sp, jump


class StampSync:
    """Setpoints waiting for the feedback of their stamp (stamp sync).

    ``add(stamp, sp)`` keeps the newest :attr:`DEPTH`; :meth:`due` pairs
    them with a feedback stamp.  ``done``: the stamp whose voltages were
    sent last (set by the controller).
    """

    DEPTH = 64
    __slots__ = ('setpoints', 'done')

    def __init__(self):
        self.setpoints = {}                # stamp -> setpoint
        self.done = None

    def add(self, stamp: int, sp) -> None:
        self.setpoints[stamp] = sp
        if len(self.setpoints) > self.DEPTH:
            for k in sorted(self.setpoints)[:-self.DEPTH]:
                del self.setpoints[k]

    def due(self, t: int):
        """The setpoint to compute for the feedback of stamp ``t`` (dropping
        every one up to ``t``), REPEATED when ``t`` is done, else None.
        """
        if t == self.done:
            return REPEATED
        sp = self.setpoints.get(t)
        if sp is None:
            return None
        for k in [k for k in self.setpoints if k <= t]:
            del self.setpoints[k]
        return sp


class FollowingErrorSupervisor:
    """The following-error trip (see the module docstring), latched.

    ``limit`` [m] (0: off; an attribute, read at every step).  State:
    ``fault`` ('' / FOLLOWING_ERROR_HOLD / FOLLOWING_ERROR_STOP), ``hold``
    (the held lengths (6,) [m], None when not tripped), ``at`` (strut index,
    |e| [m] of the last transition), ``trips`` (count) and ``max_error``
    (largest max|l_set − l| seen while following [m]).
    """

    __slots__ = ('limit', 'fault', 'hold', 'at', 'trips', 'max_error')

    def __init__(self, limit: float):
        self.limit = float(limit)
        self.fault = ''
        self.hold = None
        self.at = (0, 0.0)
        self.trips = 0
        self.max_error = 0.0

    def step(self, l_set, l) -> str:
        """One cycle with the setpoint lengths ``l_set`` and the measured ``l``
        (6,) [m]: FOLLOW, TRIP (stage 1 from this cycle: ``hold`` = ``l``),
        HOLD (regulate to ``hold``) or STOP (zero voltage, from this cycle
        on: ``fault`` becomes FOLLOWING_ERROR_STOP).
        """
        lim = self.limit
        if self.hold is None:
            e = np.abs(l_set - l)
            emax = float(e.max())
            if emax > self.max_error:
                self.max_error = emax
            if lim <= 0 or not emax > lim:
                return FOLLOW
            self.hold = l.copy()
            self.trips += 1
            self.fault = FOLLOWING_ERROR_HOLD
            self.at = (int(np.argmax(e)), emax)
            return TRIP
        if self.fault == FOLLOWING_ERROR_STOP:
            return STOP
        e = np.abs(self.hold - l)
        emax = float(e.max())
        if lim > 0 and emax > lim:
            self.fault = FOLLOWING_ERROR_STOP
            self.at = (int(np.argmax(e)), emax)
            return STOP
        return HOLD

    def reseat(self, l) -> bool:
        """A latched hold holds ``l`` (6,) [m] from now on (the feedback is
        back after a watchdog stop: where the struts stand now, not lengths
        from feedback that was going stale).  False when not holding.
        """
        if self.hold is None:
            return False
        self.hold = l.copy()
        return True

    def reset(self, l_set, l) -> tuple[bool, str]:
        """Clear the fault when the setpoint lengths ``l_set`` are within
        ``limit`` of the measured ``l`` (6,) [m]: ``(ok, message)``.
        """
        if not self.fault:
            return True, 'no fault: nothing to reset'
        e = l_set - l
        k = int(np.argmax(np.abs(e)))
        lim = self.limit
        if lim > 0 and abs(e[k]) > lim:
            return False, (
                f'{self.fault} not reset: the setpoint of strut_{k + 1} is {e[k]:+.6f} m from its '
                f'measured length (limit {lim} m): resuming would jump.  Publish a pose_target at '
                f'the estimated pose (pose_estimate) so that ik_node brings the setpoint back to '
                f'the machine, then call this service again')
        fault, self.fault, self.hold = self.fault, '', None
        return True, (f'{fault} reset: following setpoints again (largest setpoint - measured '
                      f'strut length {abs(e[k]):.6f} m, strut_{k + 1})')

    def message(self, reset_service: str) -> str:
        """What tripped and how to reset it (``reset_service``: its name)."""
        k, e = self.at
        lim = self.limit
        if self.fault == FOLLOWING_ERROR_HOLD:
            what = (f'following error: strut_{k + 1} {e:.6f} m from its setpoint (limit {lim} m): '
                    f'controlled stop, holding the struts at their measured lengths at the trip '
                    f'({FOLLOWING_ERROR_HOLD}, stage 1)')
        else:
            what = (f'following error: strut_{k + 1} {e:.6f} m from its held length (limit {lim} '
                    f'm): the hold failed, zero voltage ({FOLLOWING_ERROR_STOP}, stage 2)')
        return (f'{what}; to reset, publish a pose_target at the estimated pose so that the '
                f'setpoint comes back to the machine, then call {reset_service} '
                f'(std_srvs/Trigger)')


class Cycle:
    """What one cycle sends for ``stamp``: the voltages ``v`` (6,) [V]; for a
    computed cycle (``sp`` not None: zero voltage otherwise) the setpoint it
    regulated to ``sp`` = (q, q̇, q̈, l_set), l̇_set ``ld_set`` (6,) [m/s],
    the actuator force of the enabled rigid-body terms ``f`` (6,) [N] (70),
    the terms of the solve ``terms`` (dict, or None when it did not split
    them) and whether they are due for publishing ``publish_terms``.
    ``failure`` / ``hold_failure``: '' or why the computation / its hold
    failed numerically; ``fault_changed``: the following-error stage changed.
    """

    __slots__ = ('stamp', 'v', 'sp', 'ld_set', 'f', 'terms', 'publish_terms', 'failure',
                 'hold_failure', 'fault_changed')

    def __init__(self, stamp):
        self.stamp = stamp
        self.v = self.sp = self.ld_set = self.f = self.terms = None
        self.publish_terms = self.fault_changed = False
        self.failure = self.hold_failure = ''


class FeedforwardController:
    """The control of feedforward_node, without ROS (see the module docstring).

    Composes a :class:`SetpointGate`, a ``control.JointServo`` (``servo``),
    a :class:`FollowingErrorSupervisor` and the feedback ``watchdog`` (a
    ``timing.Watchdog``; its ``tripped`` is latched by the owner when it
    stopped on it).  ``stamp_sync``: lockstep pairing (:class:`StampSync`,
    ``sync``) or, False, real time.  ``set_terms(enabled)`` selects the
    feedforward terms (``dynamics.TERM_KEYS`` -> bool); ``terms_decimation``:
    the split terms are due every N-th cycle.

    :meth:`setpoint` and :meth:`feedback` return the :class:`Cycle` to send,
    None (nothing to send) or REPEATED (stamp sync: the feedback's stamp
    already had its voltages — the plant re-published it).
    """

    def __init__(self, model, gate: SetpointGate, servo, supervisor: FollowingErrorSupervisor,
                 watchdog, stamp_sync: bool, enabled: Mapping[str, bool] | None = None,
                 terms_decimation: int = 1):
        self.model, self.gate, self.servo = model, gate, servo
        self.supervisor, self.watchdog = supervisor, watchdog
        self.stamp_sync = bool(stamp_sync)
        self.sync = StampSync() if stamp_sync else None
        self.period = gate.period
        self.terms_decimation = int(terms_decimation)
        self.fb = None                     # (stamp, l, ld)
        self.hold_q = None                 # the pose of a following-error hold
        self.last_ok_sp = None             # what the last computed cycle regulated to
        self.cycles = 0
        self.zero_outputs = 0
        self.clamped = 0
        self.numeric_failures = 0
        self.last_v = np.zeros(6)          # the voltages of the last cycle [V]
        self.last_zero = True              # ... all zero
        self.set_terms(enabled or {})

    def set_terms(self, enabled: Mapping[str, bool]) -> None:
        """The enabled terms (missing: on, except friction)."""
        self.enabled = {t: bool(enabled.get(t, t != 'friction')) for t in dyn.TERM_KEYS}
        self._off = [t for t, on in self.enabled.items() if not on]
        self.friction_on = self.enabled['friction'] and self.model.friction.enabled
        # the solve's own totals are the feedforward when every term it contains is
        # enabled (without friction in the solve, enable_friction does not matter)
        self.all_enabled = all(on for t, on in self.enabled.items()
                               if t != 'friction' or self.friction_on)

    @property
    def drives_on(self) -> bool:
        """The drive_enable decision: off in a following-error stop or with the feedback
        watchdog expired (the drives then hold on their brakes).
        """
        return not (self.supervisor.fault == FOLLOWING_ERROR_STOP or self.watchdog.expired)

    # -- inputs
    def setpoint(self, stamp: int, q, qd, qdd, now_ns: int):
        """A setpoint through the gate (raises its InputError), then the
        cycle it makes: ``(cycle, jump)``, ``jump`` as :meth:`SetpointGate.take`.
        """
        sp, jump = self.gate.take(stamp, q, qd, qdd, now_ns)
        if self.sync is not None:
            self.sync.add(stamp, sp)
            if self.fb is None:
                return None, jump
            t = self.fb[0]
            due = self.sync.due(t)
            return (due if due is None or due is REPEATED else self.cycle(t, due)), jump
        if self.fb is None:
            return None, jump
        if self.watchdog.expired:
            return self.zero(stamp), jump
        return self.cycle(stamp, sp), jump

    def feedback(self, stamp: int, l, ld):
        """A feedback message (l, l̇) (6,) [m, m/s] that passed its checks."""
        self.fb = (stamp, l, ld)
        if self.watchdog.tripped and self.supervisor.reseat(l):
            self.servo.reset()
        self.watchdog.feed()
        if self.sync is None:
            return None
        due = self.sync.due(stamp)
        return due if due is None or due is REPEATED else self.cycle(stamp, due)

    # -- cycles
    def cycle(self, stamp: int, sp) -> Cycle:
        """One control cycle for ``stamp`` regulating to the setpoint ``sp``;
        it always gives voltages: the computed ones or, when the computation
        fails numerically (a non-finite or overflowing intermediate, a
        singular solve), the hold of the last pose a cycle regulated to, at
        rest (stop category 2), or, if that fails too or there is none,
        zero voltage.
        """
        c = Cycle(stamp)
        fault = self.supervisor.fault
        try:
            self._compute(c, sp)
        except _NUMERIC as ex:
            self.numeric_failures += 1
            c.failure = f'{type(ex).__name__}: {ex} at stamp {stamp}'
            done = False
            if self.last_ok_sp is not None:
                z = np.zeros(6)
                try:
                    self._compute(c, (self.last_ok_sp[0], z, z, self.last_ok_sp[3]))
                    done = True
                except _NUMERIC as ex2:
                    c.hold_failure = f'{type(ex2).__name__}: {ex2}'
            if not done:
                self._zero(c)
        c.fault_changed = self.supervisor.fault != fault
        if self.sync is not None:
            self.sync.done = stamp
        self.last_v, self.last_zero = c.v, not any(c.v.tolist())     # floats: no numpy call
        return c

    def zero(self, stamp: int | None = None) -> Cycle:
        """Zero voltage (servo state reset), for ``stamp`` or, None, for none."""
        c = self._zero(Cycle(stamp))
        if stamp is not None and self.sync is not None:
            self.sync.done = stamp
        self.last_v, self.last_zero = c.v, True
        return c

    def watchdog_stop(self):
        """The feedback watchdog expired: latch it (``watchdog.tripped``) and
        zero the output — the Cycle to send, or None when the last one was
        zero already (the servo state is reset either way).
        """
        self.watchdog.tripped = True
        if not self.last_zero:
            return self.zero()
        self.servo.reset()
        return None

    def _zero(self, c: Cycle) -> Cycle:
        self.servo.reset()
        self.zero_outputs += 1
        c.v = np.zeros(6)
        return c

    def _compute(self, c: Cycle, sp) -> None:
        """Supervisor -> inverse dynamics -> servo law into ``c``; raises
        before anything of ``c`` is set (servo state kept) when a number is
        not finite.
        """
        stamp = c.stamp
        t_fb, l, ld = self.fb
        if not self.stamp_sync and t_fb != stamp:
            # the error at the setpoint's stamp, l extrapolated by l̇ over at most 2 periods
            T2 = 2.0 * self.period
            l = l + ld * min(max((stamp - t_fb) * 1e-9, -T2), T2)
        action = self.supervisor.step(sp[3], l)
        if action is not FOLLOW:
            if action is STOP:
                self._zero(c)                    # FOLLOWING_ERROR_STOP (latched)
                return
            if action is TRIP:
                self.hold_q = sp[0]
                self.servo.reset()
            z = np.zeros(6)
            sp = (self.hold_q, z, z, self.supervisor.hold)
        q, qd, qdd, l_set = sp
        model = self.model
        # the term split is a large part of the solve: only when it is published or
        # summed; decimated, the caller computes it after the voltages went out (its
        # cycle would otherwise be the slow one in ten, the tail of the latency)
        dec = self.terms_decimation
        publish_terms = (self.cycles + 1) % dec == 0
        split_now = not self.all_enabled or (publish_terms and dec == 1)
        res = dyn.inverse_dynamics(model, q, qd, qdd, friction=self.friction_on, terms=split_now)
        terms = res.terms
        ld_set = res.ld                                                        # (15)
        if self.all_enabled:
            f = res.strut_forces
            ff = res.motor_torques / model.drive.K_a
        else:
            enabled = self.enabled
            f = sum(terms[t] for t in F_TERMS if enabled[t]) + np.zeros(6)
            ff = sum(terms[t] for t in dyn.TERM_KEYS if enabled[t]) + np.zeros(6)
        v, clamped = self.servo.step(ff, l_set, ld_set, l, ld)     # (82)-(96); raises: state kept
        if clamped:
            self.clamped += 1
        self.last_ok_sp = sp
        self.cycles += 1
        c.v, c.sp, c.ld_set, c.f, c.terms, c.publish_terms = v, sp, ld_set, f, terms, publish_terms

    def published_terms(self, c: Cycle) -> dict:
        """The terms of cycle ``c`` as published: term -> (6,) [N] (zero when
        disabled); split now if the cycle's solve did not.
        """
        terms = c.terms
        if terms is None:
            q, qd, qdd = c.sp[:3]
            terms = dyn.inverse_dynamics(self.model, q, qd, qdd, friction=self.friction_on,
                                         terms=True).terms
        if self._off:
            terms = dict(terms)
            for t in self._off:
                terms[t] = np.zeros(6)
        return terms

    # -- operator
    def reset_fault(self) -> tuple[bool, str]:
        """Clear a following-error trip (:meth:`FollowingErrorSupervisor.reset`
        against the last accepted setpoint and the current feedback):
        ``(ok, message)``; refused without a current feedback or setpoint.
        """
        sup = self.supervisor
        if not sup.fault:
            return True, 'no fault: nothing to reset'
        if self.fb is None or self.watchdog.expired or self.gate.last is None:
            return False, (f'{sup.fault} not reset: no current strut_feedback or setpoint to '
                           f'check the resumption against')
        ok, msg = sup.reset(self.gate.last[3], self.fb[1])
        if ok:
            self.servo.reset()
        return ok, msg

    def status(self, reset_service: str) -> tuple[int, str]:
        """The controller's state for diagnostics: ``(level, message)``, level
        0 ok, 1 warn, 2 error (diagnostic_msgs' levels); a following-error
        fault outranks the rest (``reset_service``: the reset's name).
        """
        wd = self.watchdog
        level, msg = 0, 'running'
        if not wd.fed:
            level, msg = 1, 'waiting for strut_feedback'
        elif wd.expired:
            level, msg = 2, f'no strut_feedback for {wd.age():.3f} s: zero voltage'
        elif self.gate.last is None:
            level, msg = 1, 'waiting for setpoint/cartesian'
        if self.supervisor.fault:
            msg = self.supervisor.message(reset_service) + ('' if level < 2 else f'; {msg}')
            level = 2
        return level, msg

    def values(self) -> dict:
        """The counters and state for diagnostics (strut_error_m: l_set − l of
        the last accepted setpoint and feedback [m], once both came).
        """
        sup = self.supervisor
        vals = {'cycles': self.cycles, 'zero_outputs': self.zero_outputs,
                'clamped_cycles': self.clamped, 'friction': self.friction_on,
                'last_voltages_V': np.round(self.last_v, 6).tolist(),
                'integral_force_N': [round(x, 6) for x in self.servo.integral_force()],
                'fault': sup.fault, 'following_error_trips': sup.trips,
                'following_error_max_m': sup.max_error, 'numeric_failures': self.numeric_failures}
        if self.fb is not None and self.gate.last is not None:
            vals['strut_error_m'] = (self.gate.last[3] - self.fb[1]).tolist()
        return vals
