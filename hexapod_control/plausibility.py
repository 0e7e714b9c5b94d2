"""Plausibility bounds of every numeric input field, derived from the machine.

Finite is not enough: a setpoint rate of 1e300 m/s is finite, overflows the
inverse dynamics and, clamped, rails every motor.  The nodes refuse, before
any computation, every value outside the box of its field
(:class:`InputBounds`), with the code ``IMPLAUSIBLE`` of
:mod:`hexapod_control.conversions`.  The boxes are generous — a value inside
may still be refused by a later, sharper check (the stroke, the step bound,
reachability); a value outside cannot come from this machine.

This is the one place the bounds are written.  With the machine's numbers
(``model``), ``k = PHYSICAL_MARGIN`` (10) and r the smallest distance of a
platform joint from pₒ (|ᴾaᵢ|):

======================  ======================================================
field                   bound
======================  ======================================================
pₒ = (X, Y, Z) [m]      the box of the base points bᵢ widened by
                        l_max + max|ᴾaᵢ| on every side (every reachable pₒ
                        lies inside: |pₒ − bᵢ| ≤ lᵢ + |ᴾaᵢ|)
φ, θ, ψ [rad]           |angle| ≤ 2π (angles come from quaternions, within
                        ±π, or follow a reference branch)
strut length l [m]      [l_min − s/2, l_max + s/2], s = l_max − l_min (the
                        stroke), and > 0
strut rate l̇ [m/s]      k · v₀, v₀ = V_lim p / (K_b 2π n): the no-load speed
                        of a motor at the rail, as a strut speed
strut accel. l̈ [m/s²]   k · a₀, a₀ = K_t I_lim / M_a: the peak current
                        accelerating the motor and screw alone
linear q̇, q̈            the strut bounds k · v₀, k · a₀ (per component)
Euler rates, accel.     k · v₀ / (r · min_sin_theta), k · a₀ / (r ·
                        min_sin_theta) (the platform turning about pₒ at the
                        strut bound, through the z-x-z rates at the
                        formulation margin)
effort (force) [N]      k · K_t max(I_lim, V_lim / R) / K_a: the motor's
                        largest force on the nut
motor voltage [V]       k · V_lim (within it, beyond the rail: clamped and
                        counted by plant_node)
======================  ======================================================

Shipped machine: pₒ within [−6.2, 6.2] × [−1.6, 7.5] × [−5.5, 6.5] m; l in
[2.0, 4.8] m; |l̇| ≤ 4.0 m/s; |l̈| ≤ 225 m/s²; |φ̇| ≤ 124 rad/s; effort
≤ 565 kN; voltages ≤ 1500 V.

numpy only; the check itself (raising the refusal) is
``conversions.check_box``.  :class:`InputError`, the refusal of an input with
a stable code, lives here, below every module that refuses inputs: the
boundary (``conversions``, which re-exports it) and core rules such as
``supervision``'s setpoint gate.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Mapping

import numpy as np

__all__ = ['PHYSICAL_MARGIN', 'ANGLE_BOUND', 'InputError', 'Box', 'InputBounds']

PHYSICAL_MARGIN = 10.0        # k: generous factor on the machine's physical speeds and forces
ANGLE_BOUND = 2 * math.pi     # rad, |φ|, |θ|, |ψ|


class InputError(ValueError):
    """An input was refused: ``code`` (stable, for counting) and a message."""

    def __init__(self, code: str, message: str):
        super().__init__(f'{code}: {message}')
        self.code = code
        self.reason = message


@dataclass(frozen=True)
class Box:
    """Per-element inclusive bounds ``lo`` (n,) ≤ a ≤ ``hi`` (n,) of one field."""

    lo: tuple
    hi: tuple

    @classmethod
    def symmetric(cls, bound, n: int = 6) -> 'Box':
        b = np.broadcast_to(np.asarray(bound, dtype=float), (n,))
        return cls(tuple((-b).tolist()), tuple(b.tolist()))

    @classmethod
    def between(cls, lo, hi, n: int = 6) -> 'Box':
        return cls(tuple(np.broadcast_to(np.asarray(lo, float), (n,)).tolist()),
                   tuple(np.broadcast_to(np.asarray(hi, float), (n,)).tolist()))

    def violation(self, a) -> int | None:
        """Index of the first element of ``a`` (m,), m ≤ n, outside the box's
        first m elements (NaN is outside), or None.  On Python floats: no numpy
        call for a handful of values.
        """
        vals = a.tolist() if isinstance(a, np.ndarray) else list(a)
        for k, (x, lo, hi) in enumerate(zip(vals, self.lo, self.hi)):
            if not lo <= x <= hi:
                return k
        return None


@dataclass(frozen=True, eq=False)
class InputBounds:
    """The plausibility boxes of one machine (see the module docstring).

    pose : q (6,) [X, Y, Z, φ, θ, ψ] in W [m, rad]; pose_rate, pose_acc : q̇,
    q̈ [m/s, rad/s; m/s², rad/s²]; length, strut_rate, strut_acc : l, l̇, l̈
    per strut [m, m/s, m/s²]; effort : strut force [N]; voltage : motor
    voltage [V].  The message views (``cartesian``, ``struts``,
    ``joint_state``, ``voltages``) map message field names to boxes.
    """

    pose: Box
    pose_rate: Box
    pose_acc: Box
    length: Box
    strut_rate: Box
    strut_acc: Box
    effort: Box
    voltage: Box

    @classmethod
    def from_model(cls, model, margin: float = PHYSICAL_MARGIN) -> 'InputBounds':
        b = np.asarray(model.base_points, float)
        radii = np.linalg.norm(np.asarray(model.platform_points, float), axis=1)
        lo_l, hi_l = (float(x) for x in model.strut.length_range)
        reach = hi_l + float(radii.max())
        mo, dr = model.motor, model.drive
        v0 = mo.voltage_limit / (mo.back_emf_constant * dr.motor_rate_per_strut_rate)
        a0 = mo.torque_constant * mo.current_limit / dr.M_a
        f0 = mo.torque_constant * max(mo.current_limit, mo.voltage_limit / mo.resistance) / dr.K_a
        turn = 1.0 / (max(float(radii.min()), 1e-3) * model.limits.min_sin_theta)
        v, a = margin * v0, margin * a0
        stroke = hi_l - lo_l
        return cls(
            pose=Box(tuple((b.min(axis=0) - reach).tolist()) + (-ANGLE_BOUND,) * 3,
                     tuple((b.max(axis=0) + reach).tolist()) + (ANGLE_BOUND,) * 3),
            pose_rate=Box.symmetric([v] * 3 + [v * turn] * 3),
            pose_acc=Box.symmetric([a] * 3 + [a * turn] * 3),
            length=Box.between(max(lo_l - 0.5 * stroke, 0.0), hi_l + 0.5 * stroke),
            strut_rate=Box.symmetric(v),
            strut_acc=Box.symmetric(a),
            effort=Box.symmetric(margin * f0),
            voltage=Box.symmetric(margin * mo.voltage_limit))

    # -- message views: field name -> Box
    @property
    def cartesian(self) -> Mapping[str, Box]:
        """The boxes of setpoint/cartesian, a JointTrajectory point over the pose coordinates."""
        return {'positions': self.pose, 'velocities': self.pose_rate,
                'accelerations': self.pose_acc}

    @property
    def struts(self) -> Mapping[str, Box]:
        """The boxes of setpoint/struts, a JointTrajectory point over the struts."""
        return {'positions': self.length, 'velocities': self.strut_rate,
                'accelerations': self.strut_acc}

    @property
    def joint_state(self) -> Mapping[str, Box]:
        """The boxes of strut_feedback, a JointState of the struts."""
        return {'position': self.length, 'velocity': self.strut_rate, 'effort': self.effort}

    @property
    def voltages(self) -> Mapping[str, Box]:
        """The boxes of motor_voltages, a Float64MultiArray's data."""
        return {'data': self.voltage}
