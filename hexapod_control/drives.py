"""Ballscrew drives and DC motors (docs/equations.md §8, (82)–(85), (94)–(96)), numpy only.

Per strut, one brush DC motor turns the ballscrew through an n:1 reduction:

    M_a l̈ + V_a l̇ + K_a F = τ_m          (82)   (motor torque, N·m)
    τ_m = K_t i                           (94)
    L di/dt + R i + K_b θ̇_m = v           (95)
    θ̇_m = (2π n / p) l̇                    (96)

Arrays are per strut, shape (..., 6), in strut order 1-6: l̇ [m/s], F [N],
τ_m [N·m], i [A], v [V], θ̇_m [rad/s].  Every function broadcasts over the
leading batch dimensions.

The feedforward of a trajectory (``feedforward_voltages``) inverts this chain:
τ_m from ``dynamics.inverse_dynamics``, i = τ_m/K_t, and for the L di/dt term
dτ_m/dt by a central *directional* difference of the inverse dynamics along
the trajectory, (τ_m(q + h q̇, q̇ + h q̈, q̈ + h q⃛) − τ_m(q − h q̇, …))/(2h),
which is the exact time derivative dτ_m/dt = ∂τ/∂q·q̇ + ∂τ/∂q̇·q̈ + ∂τ/∂q̈·q⃛
up to O(h²) (h = 1e-5 s by default: truncation ≈ 1e-10, round-off ≈ 1e-11
relative).  It needs q⃛: the trajectory classes provide it (``jerk``); with
``qddd=None`` the jerk is taken as zero, which is right only where q̈ is
constant (pass it whenever known: on the circle at constant speed q⃛ ≠ 0).
Sampled as a zero-order hold, evaluate the feedforward at mid-step
(t + dt/2), not at the step start: the start value lags by dt/2 (on a
0.1 m move at 1 kHz the open-loop error drops from 0.10 mm to 0.017 mm).
At the corners of a
trapezoidal profile q̈ jumps, so i jumps and L di/dt is a Dirac impulse that
no sampled voltage can represent: the feedforward there uses the regular part
of the jerk only, and the current lags the step by about L/R.
"""
from __future__ import annotations

import numpy as np

__all__ = ['motor_rates', 'back_emf', 'motor_current_from_torque', 'motor_torque_from_current',
           'motor_voltage', 'clamp_voltage', 'clamp_current', 'feedforward_voltages',
           'trajectory_feedforward', 'FD_STEP']

FD_STEP = 1e-5      # s, time step of the directional difference in feedforward_voltages


def motor_rates(model, ld):
    """(96) motor speeds θ̇_m = (2π n / p) l̇: (..., 6) [rad/s] from strut rates l̇ (..., 6) [m/s]."""
    return model.drive.motor_rate_per_strut_rate * np.asarray(ld, dtype=float)


def back_emf(model, ld):
    """Back-emf K_b θ̇_m (95): (..., 6) [V] from strut rates l̇ (..., 6) [m/s]."""
    return model.motor.back_emf_constant * motor_rates(model, ld)


def motor_current_from_torque(model, tau_m):
    """(94) i = τ_m / K_t: (..., 6) [A] from motor torques (..., 6) [N·m]."""
    return np.asarray(tau_m, dtype=float) / model.motor.torque_constant


def motor_torque_from_current(model, i):
    """(94) τ_m = K_t i: (..., 6) [N·m] from currents (..., 6) [A]."""
    return model.motor.torque_constant * np.asarray(i, dtype=float)


def motor_voltage(model, i, di_dt, ld):
    """(95) v = L di/dt + R i + K_b θ̇_m: (..., 6) [V].

    i (..., 6) [A], di_dt (..., 6) [A/s], ld (..., 6) strut rates [m/s].
    """
    m = model.motor
    return (m.inductance * np.asarray(di_dt, dtype=float) + m.resistance * np.asarray(i, dtype=float)
            + back_emf(model, ld))


def clamp_voltage(model, v):
    """Voltage v (..., 6) [V] clipped to ±motor.voltage_limit (the amplifier rail)."""
    lim = model.motor.voltage_limit
    return np.clip(np.asarray(v, dtype=float), -lim, lim)


def clamp_current(model, i):
    """Current i (..., 6) [A] clipped to ±motor.current_limit (the amplifier's current limit)."""
    lim = model.motor.current_limit
    return np.clip(np.asarray(i, dtype=float), -lim, lim)


def feedforward_voltages(model, q, qd, qdd, qddd=None, friction=None, h=FD_STEP):
    """Motor voltages, currents and torques that produce a motion (inverse of Fig. 7).

    q, qd, qdd, qddd : (..., 6) pose [X, Y, Z, φ, θ, ψ] in W [m, rad] and its
        first three time derivatives (Euler-angle rates) along the trajectory;
        qddd None means zero jerk.
    friction : passed to ``dynamics.inverse_dynamics`` (None: its default).
    h : [s] step of the central directional difference for dτ_m/dt.

    Returns (v, i, tau_m), each (..., 6): voltages [V] (95), currents [A]
    (94) and motor torques [N·m] (82).  Voltages are not clamped (see
    ``clamp_voltage``): a feedforward beyond the rail says the trajectory
    is too demanding.
    """
    from . import dynamics as dyn   # local: dynamics is a sibling core module
    from .kinematics import strut_rates

    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    shape = np.broadcast_shapes(q.shape, qd.shape, qdd.shape)
    q, qd, qdd = (np.broadcast_to(a, shape) for a in (q, qd, qdd))
    qddd = np.zeros(shape) if qddd is None else np.broadcast_to(np.asarray(qddd, dtype=float), shape)
    # one batched call: nominal, forward and backward points along (q̇, q̈, q⃛)
    Q = np.stack((q, q + h * qd, q - h * qd))
    QD = np.stack((qd, qd + h * qdd, qd - h * qdd))
    QDD = np.stack((qdd, qdd + h * qddd, qdd - h * qddd))
    tau = dyn.inverse_dynamics(model, Q, QD, QDD, friction=friction, terms=False).motor_torques
    tau_m = tau[0]                                                   # (82)
    dtau_dt = (tau[1] - tau[2]) / (2.0 * h)
    i = motor_current_from_torque(model, tau_m)                      # (94)
    di_dt = motor_current_from_torque(model, dtau_dt)
    v = motor_voltage(model, i, di_dt, strut_rates(model, q, qd))    # (95), (96)
    return v, i, tau_m


def trajectory_feedforward(model, traj, t, friction=None, h=FD_STEP):
    """``feedforward_voltages`` along a trajectory object at times t (shape T) [s].

    traj : any object with ``sample(t) -> (q, qd, qdd)`` and, optionally,
    ``jerk(t) -> qddd`` (trajectory.LinearMove, CirclePath).
    Returns (v, i, tau_m), each (*T, 6).
    """
    q, qd, qdd = traj.sample(t)
    qddd = traj.jerk(t) if hasattr(traj, 'jerk') else None
    return feedforward_voltages(model, q, qd, qdd, qddd, friction=friction, h=h)
