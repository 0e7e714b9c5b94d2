"""The joint-space servo law of the computed-torque controller, numpy only.

Per strut, from the feedforward force f_ff [N] (the inverse dynamics' motor
torque over K_a: what the drive must deliver, (82)) and the strut error
e = l_set − l, ė = l̇_set − l̇:

    F_fb = Kp e + Kd ė + Ki ∫e           (∫e by the forward sum of e·T,
                                           clamped: |Ki ∫e| ≤ integral_limit)
    τ_m  = K_a (f_ff + F_fb)              (82)
    i    = τ_m / K_t                      (94)
    v    = L di/dt + R i + K_b θ̇_m(l̇_set)  (95), (96)
           di/dt = (i − i_prev)/T (inductance compensation; 0 on the first
           cycle after a reset), v clamped to ±motor.voltage_limit.

:class:`JointServo` holds the law's state (∫e, i_prev) for one machine and
steps it once per control period.  It computes on Python floats (six struts:
one numpy call per input and one for the output, against ~25 small numpy
calls for the same law written with ``drives``' functions, whose per-call
overhead dominates a cache-cold servo cycle); ``test_control`` holds it to
that vectorised formulation.  :func:`servo_voltages` is the same law for
(..., 6) batches of independent loops, stateless (state in, state out).
"""
from __future__ import annotations

import math

import numpy as np

from . import drives

__all__ = ['JointServo', 'servo_voltages']


def servo_voltages(model, gains, period, ff, l_set, ld_set, l, ld, integral, i_prev=None,
                   inductance_compensation=True):
    """One step of the servo law for (..., 6) batches (vectorised, stateless).

    Parameters
    ----------
    model : HexapodModel (its motor and drive).
    gains : (kp, kd, ki, integral_limit) [N/m, N·s/m, N/(m·s), N].
    period : control period T [s].
    ff : (..., 6) feedforward force per strut, τ_m/K_a of the inverse dynamics [N].
    l_set, ld_set : (..., 6) strut setpoint length [m] and rate [m/s].
    l, ld : (..., 6) measured strut length [m] and rate [m/s].
    integral : (..., 6) ∫e before this step [m·s].
    i_prev : (..., 6) the previous step's current [A], or None (no di/dt term).

    Returns
    -------
    (v, integral, i): the voltages (..., 6) [V] clamped to the rail, ∫e after
    the step [m·s] and the commanded current (..., 6) [A] (the next step's
    ``i_prev``).
    """
    kp, kd, ki, ilim = gains
    e = np.asarray(l_set, dtype=float) - l
    integral = np.asarray(integral, dtype=float)
    if ki > 0:
        lim = ilim / ki
        integral = np.clip(integral + e * period, -lim, lim)
    F_fb = kp * e + kd * (np.asarray(ld_set, dtype=float) - ld) + ki * integral
    tau_m = model.drive.K_a * (np.asarray(ff, dtype=float) + F_fb)         # (82)
    i = drives.motor_current_from_torque(model, tau_m)                     # (94)
    di = (i - i_prev) / period if (inductance_compensation and i_prev is not None) \
        else np.zeros_like(i)
    v = drives.motor_voltage(model, i, di, ld_set)                         # (95), (96)
    return drives.clamp_voltage(model, v), integral, i


class JointServo:
    """The servo law with its state, for one machine (six struts).

    ``step(ff, l_set, ld_set, l, ld)`` with (6,) arrays (or sequences) in the
    units of :func:`servo_voltages` returns ``(v, clamped)``: the voltages
    (6,) [V] within ±motor.voltage_limit and whether the rail clipped any.
    A non-finite result raises FloatingPointError and leaves the state as it
    was (the caller decides what to send instead).  ``reset()`` zeroes ∫e and
    drops i_prev (the next step has no di/dt term); gains are attributes
    (``set_gains``), read at every step.
    """

    __slots__ = ('kp', 'kd', 'ki', 'integral_limit', 'period', 'inductance_compensation',
                 'integral', 'i_prev', '_K_a', '_K_t', '_R', '_L', '_K_b', '_rate', '_vlim')

    def __init__(self, model, kp, kd, ki, integral_limit, period, inductance_compensation=True):
        mo, dr = model.motor, model.drive
        self._K_a, self._K_t = float(dr.K_a), float(mo.torque_constant)
        self._R, self._L = float(mo.resistance), float(mo.inductance)
        self._K_b, self._rate = float(mo.back_emf_constant), float(dr.motor_rate_per_strut_rate)
        self._vlim = float(mo.voltage_limit)
        self.period = float(period)
        self.inductance_compensation = bool(inductance_compensation)
        self.set_gains(kp, kd, ki, integral_limit)
        self.integral = [0.0] * 6
        self.i_prev = None

    def set_gains(self, kp, kd, ki, integral_limit) -> None:
        self.kp, self.kd, self.ki = float(kp), float(kd), float(ki)
        self.integral_limit = float(integral_limit)

    def reset(self) -> None:
        self.integral = [0.0] * 6
        self.i_prev = None

    def integral_force(self) -> list:
        """Ki ∫e per strut [N] (bounded by ±integral_limit)."""
        return [self.ki * s for s in self.integral]

    def step(self, ff, l_set, ld_set, l, ld):
        ff, l_set, ld_set, l, ld = (a.tolist() if isinstance(a, np.ndarray) else list(a)
                                    for a in (ff, l_set, ld_set, l, ld))
        kp, kd, ki, T = self.kp, self.kd, self.ki, self.period
        K_a, K_t, R, L, K_b, rate = self._K_a, self._K_t, self._R, self._L, self._K_b, self._rate
        vlim = self._vlim
        lim = self.integral_limit / ki if ki > 0 else 0.0
        i_prev = self.i_prev if self.inductance_compensation else None
        integral, currents, v = [], [], []
        clamped = False
        for k in range(6):
            e = l_set[k] - l[k]
            s = self.integral[k]
            if ki > 0:
                s = min(max(s + e * T, -lim), lim)
            F_fb = kp * e + kd * (ld_set[k] - ld[k]) + ki * s
            i = K_a * (ff[k] + F_fb) / K_t                                    # (82), (94)
            di = (i - i_prev[k]) / T if i_prev is not None else 0.0
            vk = L * di + R * i + K_b * (rate * ld_set[k])                    # (95), (96)
            if not math.isfinite(vk):
                raise FloatingPointError(f'non-finite voltage on strut_{k + 1} (f_ff {ff[k]!r} N, '
                                         f'e {e!r} m, current {i!r} A)')
            if vk > vlim:
                vk, clamped = vlim, True
            elif vk < -vlim:
                vk, clamped = -vlim, True
            integral.append(s)
            currents.append(i)
            v.append(vk)
        self.integral = integral
        self.i_prev = currents
        return np.array(v), clamped
