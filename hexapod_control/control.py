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

The gains' design: :func:`default_gains` from the drive model for a control
period, :func:`loop_poles` the poles of one strut's sampled loop with them
(docs/design/gains.md).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from . import drives
from . import dynamics as dyn
from . import kinematics as kin
from ._linalg import expm

__all__ = ['JointServo', 'servo_voltages', 'design_bandwidth', 'default_gains', 'loop_poles',
           'DESIGN_BANDWIDTH_HZ', 'DESIGN_PERIOD', 'DESIGN_DAMPING', 'DESIGN_INTEGRAL_RATIO']


def servo_voltages(model, gains, period, ff, l_set, ld_set, l, ld, integral, i_prev=None,
                   inductance_compensation=True):
    """One step of the servo law for (..., 6) batches (vectorised, stateless).

    Parameters
    ----------
    model
        HexapodModel (its motor and drive).
    gains
        (kp, kd, ki, integral_limit) [N/m, N·s/m, N/(m·s), N].
    period
        control period T [s].
    ff
        (..., 6) feedforward force per strut, τ_m/K_a of the inverse dynamics [N].
    l_set, ld_set
        (..., 6) strut setpoint length [m] and rate [m/s].
    l, ld
        (..., 6) measured strut length [m] and rate [m/s].
    integral
        (..., 6) ∫e before this step [m·s].
    i_prev
        (..., 6) the previous step's current [A], or None (no di/dt term).
    inductance_compensation
        add L di/dt with di/dt the change of i over one period (needs i_prev).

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


# Gain design (default_gains): closed-loop bandwidth at the design period, damping
# ratio, integral corner.  At a longer control period the bandwidth scales as
# DESIGN_PERIOD / control_period (see default_gains).
DESIGN_BANDWIDTH_HZ = 25.0
DESIGN_PERIOD = 0.001
DESIGN_DAMPING = 0.8
DESIGN_INTEGRAL_RATIO = 0.125


def design_bandwidth(period: float = DESIGN_PERIOD) -> float:
    """Closed-loop natural frequency [Hz] of the default gains at ``period`` [s]:
    25 Hz up to 1 ms, 25 Hz · (1 ms / period) beyond (ω·T, the phase one
    period of delay costs at ω, kept at its 1 kHz value of 9°).
    """
    return DESIGN_BANDWIDTH_HZ * min(1.0, DESIGN_PERIOD / float(period))


@functools.lru_cache(maxsize=16)
def default_gains(model, period: float = DESIGN_PERIOD) -> dict:
    """PD+I gains [N/m, N·s/m, N/(m·s)] from the drive model, for the control
    ``period`` [s] (feedforward_node: its ``control_period``).

    Per strut the error dynamics are M ë + B ė + Kp e + Ki ∫e = 0 with
    M = mean diag(JᵀMJ) at home (the rigid body seen by one strut, (79)) +
    M_a/K_a (rotor and screw inertia reflected to the strut, (83), (85)):
    about 700 kg for the shipped machine, half of it the rotors.  The voltage's
    back-emf part uses l̇_set, so the motor's own back-emf acts on the error
    rate: the current gains K_b θ̇_m(ė)/R, a force B_e ė with
    B_e = K_t K_b (2πn/p) / (R K_a) ≈ 1.4e5 N·s/m — damping for free.  For a
    natural frequency ω = 2π·f and damping ratio 0.8: Kp = M ω²
    (≈ 1.7e7 N/m at 25 Hz), Kd = max(0, 2ζMω − B_e) (≈ 3.4e4 N·s/m), and the
    integral corner at ω/8: Ki = Kp ω/8 (≈ 3.4e8 N/(m·s)).

    f = :func:`design_bandwidth` (period): 25 Hz at 1 ms keeps the loop below
    the electrical pole R/L = 500 rad/s (80 Hz) and 40× below the 1 kHz servo
    rate.  What limits it is the sampled loop: the zero-order hold and, in real
    time, one period from the feedback to the voltage being applied (the plant
    steps with the newest command at its next tick) cost ω·T·1.5 of phase
    (≈ 13° at 25 Hz, 1 ms).  Keeping ω·T constant (f ∝ 1/T: 12.5 Hz at 2 ms,
    6.25 Hz at 4 ms) keeps that phase cost, and the discrete closed loop of
    :func:`loop_poles` (this M, the motor's R, L, K_b, the PD+I with the
    inductance term, one period of delay) keeps its margins: every gain ×6.8
    or 10 more periods of delay before a pole leaves the unit circle at 1 ms,
    ×8.4 / 18 periods at 2 ms, ×21 / 29 periods at 4 ms — whereas the 1 ms
    gains at 2 ms leave only ×2.9 / 4 periods (×1.6 / 2 at 4 ms), too little
    for a real-time loop whose feedback and setpoint stamps differ by a
    jittering fraction of a period (every 0.1 ms of it at 0.2 m/s is a 20 µm
    error the feedback acts on, Kp·20 µm ≈ 340 N at 25 Hz).  The price of the
    lower bandwidth is the feedback's own tracking: its lag a/ω² grows as T²
    (≈ 41 µm at 1 m/s², 25 Hz; 160 µm at 12.5 Hz); with the feedforward the
    feedback only corrects the model's residue.  Below ≈ 20 Hz the back-emf
    alone damps more than ζ = 0.8 (2ζMω < B_e): Kd = 0 and the loop is
    overdamped (ζ = B_e/(2Mω) ≈ 1.3 at 12.5 Hz).
    """
    d, mo = model.drive, model.motor
    J = np.linalg.inv(kin.inverse_jacobian(model, model.home_pose))
    Mj = J.T @ dyn.mass_matrix(model, model.home_pose) @ J                 # (79)
    M = float(np.mean(np.diag(Mj))) + d.M_a / d.K_a
    B_e = mo.torque_constant * mo.back_emf_constant * d.motor_rate_per_strut_rate / (
        mo.resistance * d.K_a)
    f = design_bandwidth(period)
    w = 2 * math.pi * f
    kp = M * w * w
    return {'kp': float(f'{kp:.4g}'),
            'kd': float(f'{max(0.0, 2 * DESIGN_DAMPING * M * w - B_e):.4g}'),
            'ki': float(f'{kp * w * DESIGN_INTEGRAL_RATIO:.4g}'),
            'mass': M, 'back_emf_damping': B_e, 'bandwidth_hz': f, 'period': float(period)}


def loop_poles(model, kp, kd, ki, period, delay=1, mass=None, inductance_compensation=True):
    """Poles (z-plane) of one strut's sampled servo loop: the strut mass
    ``mass`` (default: :func:`default_gains`' M) driven by the motor current
    through K_t/K_a, the motor's L di/dt = v − R i − K_b θ̇_m, the voltage held
    for each period (exact zero-order-hold discretisation), and
    :class:`JointServo`'s law — F = Kp e + Kd ė + Ki ∫e (∫ by the forward sum of e·T),
    i = K_a F/K_t, v = R i [+ L Δi/T] — applied ``delay`` periods after the
    feedback it was computed from (0: lockstep, the plant waits for it; 1: real
    time, the plant takes it at its next tick).  Regulation about a setpoint
    (the feedforward and the back-emf of l̇_set cancel in the error dynamics);
    mechanical damping left out (it only adds damping).  Stable when every
    |pole| < 1.
    """
    mo, dr = model.motor, model.drive
    M = default_gains(model)['mass'] if mass is None else float(mass)
    T = float(period)
    c = mo.torque_constant / dr.K_a
    kb = mo.back_emf_constant * dr.motor_rate_per_strut_rate
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, c / M],
                  [0.0, -kb / mo.inductance, -mo.resistance / mo.inductance]])
    Z = np.zeros((4, 4))
    Z[:3, :3] = A * T
    Z[2, 3] = T / mo.inductance
    E = expm(Z)                              # the plant's exact step, the same ZOH
    Ad, Bd = E[:3, :3], E[:3, 3]
    # state: x, ẋ, i, ∫e, the previous commanded current, the d voltages in flight
    n = 5 + delay
    I = np.eye(n)
    g = dr.K_a / mo.torque_constant
    ic = g * (-kp * I[0] - kd * I[1] + ki * I[3])              # e = −x
    v = mo.resistance * ic + (mo.inductance / T * (ic - I[4]) if inductance_compensation else 0.0)
    F = np.zeros((n, n))
    F[:3, :3] = Ad
    F[:3] += np.outer(Bd, v if delay == 0 else I[4 + delay])
    F[3, 3], F[3, 0] = 1.0, -T
    F[4] = ic
    if delay:
        F[5] = v
        for j in range(1, delay):
            F[5 + j, 4 + j] = 1.0
    return np.linalg.eigvals(F)
