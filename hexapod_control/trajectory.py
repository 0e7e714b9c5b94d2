"""Reference trajectories for the platform (docs/equations.md §1, §9), numpy only.

Every trajectory object has ``duration`` [s], ``sample(t) -> (q, qd, qdd)``
and ``jerk(t) -> qddd``, vectorised over ``t`` (any shape ``T``): q is
``(*T, 6)`` = [X, Y, Z, φ, θ, ψ] (pₒ in W [m], z-x-z Euler angles [rad]) and
q̇, q̈, q⃛ are its exact first three time derivatives (Euler-angle *rates*, not
ω).  Before t = 0 a trajectory rests at its start, after ``duration`` at its
end.

Velocity profiles are trapezoidal (the paper's §9.1): constant acceleration,
cruise, constant deceleration.  Their jerk is zero inside each phase and a
Dirac impulse at the four corners; ``jerk`` returns the piecewise (regular)
part only.  A motor voltage computed from a trapezoidal profile therefore has
finite jumps at the corners (di/dt of a current step is not representable):
see ``drives.feedforward_voltages``.

Euler-angle conventions (kinematics): ω = E(φ, θ)·ė (4), α = E·ë + Ė·ė (5),
so ė = E⁻¹ω, ë = E⁻¹(α − Ė ė) and, one step further,
e⃛ = E⁻¹(α̇ − 2Ė ë − Ë ė) with Ë = dĖ/dt.
"""
from __future__ import annotations

import math

import numpy as np

from .kinematics import euler_rate_matrix_dot, euler_zxz_from_rotation, rotation_zxz, so3_exp

__all__ = [
    'TrapezoidalProfile', 'LinearMove', 'CirclePath', 'circle_path', 'so3_log',
    'euler_rates_from_angular', 'euler_rate_matrix_ddot', 'euler_derivatives',
    'CIRCLE_RADIUS', 'CIRCLE_FEED', 'CIRCLE_ACCEL', 'CIRCLE_TILT', 'CIRCLE_CENTER',
    'CIRCLE_ORIENTATION',
]

# §9.1 study defaults.  The paper gives radius and feed only.
CIRCLE_RADIUS = 0.40            # m (paper)
CIRCLE_FEED = 0.2               # m/s = 12 m/min (paper)
CIRCLE_ACCEL = 1.0              # m/s², ≈ 0.1 g: our choice (paper gives none); 0.2 s ramps
CIRCLE_TILT = math.radians(30.0)   # rad from the horizontal X-Z plane about X: our choice
CIRCLE_CENTER = (0.0, 0.3, 0.0)    # m in W: the shipped home position; the whole 0.40 m
#                                    circle is reachable there for any tilt 0-60°
CIRCLE_ORIENTATION = (0.0, -math.pi / 2, 0.0)   # rad: horizontal platform (home)


def _positive(name, x):
    x = float(x)
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f'{name} must be finite and > 0 (got {x})')
    return x


# ---------------------------------------------------------------------------
# trapezoidal profile
# ---------------------------------------------------------------------------

class TrapezoidalProfile:
    """Trapezoidal velocity profile from s = 0 to s = ``distance``.

    distance [any unit u, may be negative or 0], v_max [u/s] > 0, a_max
    [u/s²] > 0 (acceleration), d_max [u/s²] > 0 (deceleration, default a_max).
    When |distance| is too short to reach v_max the profile is triangular
    with peak speed v_peak = √(2|D| a d / (a + d)).

    Attributes: duration [s]; v_peak [u/s]; t_acc, t_cruise, t_dec [s] the
    three phase durations; breakpoints (4,) [s] the corner times.
    """

    def __init__(self, distance, v_max, a_max, d_max=None):
        D = float(distance)
        if not math.isfinite(D):
            raise ValueError(f'distance must be finite (got {D})')
        self.distance = D
        self.v_max = _positive('v_max', v_max)
        self.a_max = _positive('a_max', a_max)
        self.d_max = self.a_max if d_max is None else _positive('d_max', d_max)
        a, d, Da = self.a_max, self.d_max, abs(D)
        self._sign = 1.0 if D >= 0 else -1.0
        vp = min(self.v_max, math.sqrt(2.0 * Da * a * d / (a + d)))
        self.v_peak = vp
        if vp > 0:
            self.t_acc, self.t_dec = vp / a, vp / d
            self.t_cruise = max(0.0, (Da - vp * vp / (2 * a) - vp * vp / (2 * d)) / vp)
        else:
            self.t_acc = self.t_dec = self.t_cruise = 0.0
        self._s1 = 0.5 * a * self.t_acc ** 2            # distance at the end of the ramp-up
        self.duration = self.t_acc + self.t_cruise + self.t_dec
        self.breakpoints = np.array([0.0, self.t_acc, self.t_acc + self.t_cruise, self.duration])

    def sample(self, t):
        """(s, ṡ, s̈) at times t (shape T) [s]: three arrays of shape T [u, u/s, u/s²].

        t ≤ 0 gives (0, 0, 0); t ≥ duration gives (distance, 0, 0) exactly.
        """
        t = np.asarray(t, dtype=float)
        a, d, vp = self.a_max, self.d_max, self.v_peak
        t1 = self.t_acc
        t2 = t1 + self.t_cruise
        T = self.duration
        tau = T - t                                               # time left
        acc = (t > 0) & (t < t1)
        cru = (t >= t1) & (t < t2)
        dec = (t >= t2) & (t < T)
        end = t >= T
        Da = abs(self.distance)
        s = np.where(acc, 0.5 * a * t * t,
                     np.where(cru, self._s1 + vp * (t - t1),
                              np.where(dec, Da - 0.5 * d * tau * tau, np.where(end, Da, 0.0))))
        sd = np.where(acc, a * t, np.where(cru, vp, np.where(dec, d * tau, 0.0)))
        sdd = np.where(acc, a, np.where(dec, -d, 0.0))
        g = self._sign
        return g * s, g * sd, g * sdd

    def jerk(self, t):
        """Regular part of d³s/dt³ at t (shape T): zeros (the profile's jerk is
        a Dirac impulse at each breakpoint and zero elsewhere).
        """
        return np.zeros(np.shape(t))

    def __repr__(self):
        return (f'TrapezoidalProfile(distance={self.distance}, v_max={self.v_max}, '
                f'a_max={self.a_max}, d_max={self.d_max}; duration={self.duration:.6g} s)')


# ---------------------------------------------------------------------------
# Euler-angle helpers
# ---------------------------------------------------------------------------

def so3_log(R):
    """Rotation vector r (..., 3) [rad] of R (..., 3, 3), |r| ∈ [0, π]: so3_exp(r) = R.

    Uses the skew part for small and moderate angles and the symmetric part
    near π, where the skew part vanishes.
    """
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    vee = 0.5 * np.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                          R[..., 1, 0] - R[..., 0, 1]), -1)           # sin θ · k
    s = np.sin(th)
    small = th < 1e-6
    f = np.where(small, 1.0 + th ** 2 / 6.0, th / np.where(small, 1.0, s))
    r = f[..., None] * vee
    near_pi = th > math.pi - 1e-3
    if np.any(near_pi):
        # R + I = 2 k kᵀ (at θ = π) ... in general (1 − c) k kᵀ = (R + Rᵀ)/2 − c I
        B = 0.5 * (R + np.swapaxes(R, -1, -2)) - c[..., None, None] * np.eye(3)
        j = np.argmax(np.stack((B[..., 0, 0], B[..., 1, 1], B[..., 2, 2]), -1), axis=-1)
        idx = np.broadcast_to(j[..., None, None], B.shape[:-1] + (1,))
        col = np.take_along_axis(B, idx, axis=-1)[..., 0]          # column j ∝ k
        nrm = np.linalg.norm(col, axis=-1, keepdims=True)
        k = col / np.where(nrm > 0, nrm, 1.0)
        k = np.where(np.sum(k * vee, -1, keepdims=True) < 0, -k, k)   # sign from the skew part
        r = np.where(near_pi[..., None], th[..., None] * k, r)
    return r


def euler_rates_from_angular(euler, w):
    """ė = E(φ, θ)⁻¹ ω in closed form.  euler (..., 3) [rad], ω (..., 3) in W
    [rad/s] -> (..., 3) [rad/s].  Singular at sin θ = 0 (formulation singularity).
    """
    euler = np.asarray(euler, dtype=float)
    w = np.asarray(w, dtype=float)
    cf, sf = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    ct, st = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    td = cf * wx + sf * wy                        # rows 1, 2 of (4)
    pd = (sf * wx - cf * wy) / st
    fd = wz - ct * pd                             # row 3 of (4)
    return np.stack((fd, td, pd), -1)


def euler_rate_matrix_ddot(euler, euler_rate, euler_acc):
    """Ë = d²E/dt² (..., 3, 3) from e, ė, ë (..., 3).

    E depends on φ, θ only, so Ë = Ė(e, ë) + Σₖₗ ∂²E/∂eₖ∂eₗ ėₖ ėₗ.
    """
    euler = np.asarray(euler, dtype=float)
    ed = np.asarray(euler_rate, dtype=float)
    Edd = euler_rate_matrix_dot(euler, euler_acc)
    cf, sf = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    ct, st = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    f2, ft, t2 = ed[..., 0] ** 2, ed[..., 0] * ed[..., 1], ed[..., 1] ** 2
    Edd[..., 0, 1] += -cf * f2
    Edd[..., 1, 1] += -sf * f2
    Edd[..., 0, 2] += -sf * st * (f2 + t2) + 2 * cf * ct * ft
    Edd[..., 1, 2] += cf * st * (f2 + t2) + 2 * sf * ct * ft
    Edd[..., 2, 2] += -ct * t2
    return Edd


def _mv(A, x):
    return np.einsum('...ij,...j->...i', A, x)


def euler_derivatives(e, w, al, ald=None):
    """(ė, ë, e⃛) from the Euler angles e and ω, α, α̇ (all (..., 3), in W).

    ė = E⁻¹ω; ë = E⁻¹(α − Ė ė) (5); e⃛ = E⁻¹(α̇ − 2Ė ë − Ë ė); ald None -> 0.
    """
    ed = euler_rates_from_angular(e, w)
    Ed = euler_rate_matrix_dot(e, ed)
    edd = euler_rates_from_angular(e, al - _mv(Ed, ed))
    if ald is None:
        ald = np.zeros_like(al)
    Edd = euler_rate_matrix_ddot(e, ed, edd)
    eddd = euler_rates_from_angular(e, ald - 2 * _mv(Ed, edd) - _mv(Edd, ed))
    return ed, edd, eddd


# ---------------------------------------------------------------------------
# straight-line move with a synchronised rotation
# ---------------------------------------------------------------------------

class LinearMove:
    """Straight line from q_start to q_goal with a synchronised rotation.

    Position: x(s) = x₀ + s (x₁ − x₀).  Orientation: R(s) = exp(s r) R₀ with
    r = log(R₁ R₀ᵀ) in W, i.e. a rotation about the fixed axis r/|r| by the
    shortest angle Θ = |r| ≤ π (slerp in SO(3)); ω = r ṡ, α = r s̈.  One
    normalised trapezoidal profile s: 0 → 1 drives both, with
    ṡ_max = min(v_lin/D, v_ang/Θ), s̈_max = min(a_lin/D, a_ang/Θ)
    (D = |x₁ − x₀|), so both finish together and each respects its limits
    (the slower one is at its limit).

    q_start, q_goal: (6,) [X, Y, Z, φ, θ, ψ] [m, rad]; v_lin [m/s], a_lin
    [m/s²], v_ang [rad/s], a_ang [rad/s²] > 0 (deceleration = acceleration).

    The Euler angles follow the continuous branch that starts at q_start's
    angles (each sample is referenced to a precomputed table along the path,
    so ``sample`` stays continuous for any t array); q(duration) is q_goal
    exactly when q_goal lies on that branch (same θ sign, no 2π shift),
    otherwise the same rotation on the start's branch (see ``q_end``).
    A path through |sin θ| ≈ 0 (formulation singularity) has unbounded Euler
    rates: check the poses with ``kinematics.check_pose``.
    """

    _TABLE_STEP = 0.02          # rad of rotation between reference-table entries

    def __init__(self, q_start, q_goal, v_lin, a_lin, v_ang, a_ang):
        q0 = np.array(q_start, dtype=float)
        q1 = np.array(q_goal, dtype=float)
        if q0.shape != (6,) or q1.shape != (6,):
            raise ValueError(f'q_start and q_goal must have shape (6,); got {q0.shape}, {q1.shape}')
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(q1))):
            raise ValueError('q_start and q_goal must be finite')
        self.v_lin, self.a_lin = _positive('v_lin', v_lin), _positive('a_lin', a_lin)
        self.v_ang, self.a_ang = _positive('v_ang', v_ang), _positive('a_ang', a_ang)
        self.q_start = q0
        self.x0, self.dx = q0[:3].copy(), q1[:3] - q0[:3]
        self.distance = float(np.linalg.norm(self.dx))
        self.R0 = rotation_zxz(q0[3:])
        self.r = so3_log(rotation_zxz(q1[3:]) @ self.R0.T)          # rotation vector in W
        self.angle = float(np.linalg.norm(self.r))
        vs = min(self.v_lin / self.distance if self.distance > 0 else math.inf,
                 self.v_ang / self.angle if self.angle > 0 else math.inf)
        as_ = min(self.a_lin / self.distance if self.distance > 0 else math.inf,
                  self.a_ang / self.angle if self.angle > 0 else math.inf)
        if math.isinf(vs):                                  # no motion at all
            vs = as_ = 1.0
        self.profile = TrapezoidalProfile(1.0 if (self.distance > 0 or self.angle > 0) else 0.0, vs, as_)
        self.duration = self.profile.duration
        # reference table for the Euler branch: entries every _TABLE_STEP rad
        K = max(1, int(math.ceil(self.angle / self._TABLE_STEP)))
        ref = np.empty((K + 1, 3))
        ref[0] = q0[3:]
        for k in range(1, K + 1):
            ref[k] = euler_zxz_from_rotation(so3_exp(self.r * (k / K)) @ self.R0, ref[k - 1])
        self._ref, self._K = ref, K
        q_end = np.concatenate((q1[:3], ref[-1]))
        if np.max(np.abs(ref[-1] - q1[3:])) < 1e-9:
            q_end = q1.copy()                                # on the branch: end exactly at the goal
        self.q_end = q_end

    def _orientation(self, s):
        """Euler angles (..., 3) at path parameter s (...)."""
        R = so3_exp(s[..., None] * self.r) @ self.R0
        k = np.clip(np.rint(s * self._K), 0, self._K).astype(int)
        return euler_zxz_from_rotation(R, self._ref[k])

    def _evaluate(self, t, want_jerk):
        t = np.asarray(t, dtype=float)
        s, sd, sdd = self.profile.sample(t)
        x = self.x0 + s[..., None] * self.dx
        xd = sd[..., None] * self.dx
        xdd = sdd[..., None] * self.dx
        e = self._orientation(s)
        w = sd[..., None] * self.r                           # ω = r ṡ
        al = sdd[..., None] * self.r                         # α = r s̈
        ed, edd, eddd = euler_derivatives(e, w, al)         # α̇ = r s⃛ = 0 inside phases
        q = np.concatenate((x, e), -1)
        done = t >= self.duration
        if np.any(done):
            q = np.where(done[..., None], self.q_end, q)
        before = (t <= 0) & ~done
        if np.any(before):
            q = np.where(before[..., None], self.q_start, q)       # exact start
        if want_jerk:
            return np.concatenate((np.zeros_like(x), eddd), -1)
        return q, np.concatenate((xd, ed), -1), np.concatenate((xdd, edd), -1)

    def sample(self, t):
        """(q, q̇, q̈) at times t (shape T) [s]: each (*T, 6) [m, rad; /s; /s²]."""
        return self._evaluate(t, False)

    def jerk(self, t):
        """q⃛ (*T, 6) [m/s³, rad/s³] at t, the regular part (the profile's
        corner impulses are not represented): zero for position, and for the
        angles e⃛ = E⁻¹(−2Ė ë − Ë ė) since α̇ = 0 inside each phase.
        """
        return self._evaluate(t, True)


# ---------------------------------------------------------------------------
# the tilted circle of §9.1
# ---------------------------------------------------------------------------

class CirclePath:
    """Circle at constant orientation, trapezoidal speed along the arc (§9.1).

    x(σ) = c + r (cos φ e₁ + sin φ e₂),  φ = start_angle + σ/r, σ the arc
    length from a :class:`TrapezoidalProfile` over turns · 2πr.
    The plane is the horizontal X-Z plane of W (Y is up) rotated about X by
    ``tilt``: e₁ = X = (1, 0, 0), e₂ = Rx(tilt)·Z = (0, −sin tilt, cos tilt),
    unit normal = Rx(tilt)·Y = (0, cos tilt, sin tilt).  The sense of travel
    is from e₁ towards e₂.

    Attributes: center (3,) [m], radius [m], tilt [rad], feed [m/s],
    accel [m/s²], orientation (3,) [rad], start_angle [rad], turns,
    e1, e2, normal (3,), profile, duration [s].
    """

    def __init__(self, center, radius, tilt, feed, accel, orientation, start_angle, turns):
        self.center = np.array(center, dtype=float)
        self.orientation = np.array(orientation, dtype=float)
        if self.center.shape != (3,) or self.orientation.shape != (3,):
            raise ValueError('center and orientation must have shape (3,)')
        if not (np.all(np.isfinite(self.center)) and np.all(np.isfinite(self.orientation))):
            raise ValueError('center and orientation must be finite')
        self.radius = _positive('radius', radius)
        self.feed = _positive('feed', feed)
        self.accel = _positive('accel', accel)
        self.turns = _positive('turns', turns)
        self.tilt = float(tilt)
        self.start_angle = float(start_angle)
        if not (math.isfinite(self.tilt) and math.isfinite(self.start_angle)):
            raise ValueError('tilt and start_angle must be finite')
        ct, st = math.cos(self.tilt), math.sin(self.tilt)
        self.e1 = np.array([1.0, 0.0, 0.0])
        self.e2 = np.array([0.0, -st, ct])
        self.normal = np.array([0.0, ct, st])
        self.length = 2 * math.pi * self.radius * self.turns      # arc length [m]
        self.profile = TrapezoidalProfile(self.length, self.feed, self.accel)
        self.duration = self.profile.duration

    def _frame(self, t):
        t = np.asarray(t, dtype=float)
        s, sd, sdd = self.profile.sample(t)
        ph = self.start_angle + s / self.radius
        c, sn = np.cos(ph)[..., None], np.sin(ph)[..., None]
        radial = c * self.e1 + sn * self.e2               # unit, from the centre
        tangent = -sn * self.e1 + c * self.e2             # unit, direction of travel
        return t, s, sd[..., None], sdd[..., None], radial, tangent

    def _pose_block(self, x):
        return np.concatenate((x, np.broadcast_to(self.orientation, x.shape)), -1)

    def sample(self, t):
        """(q, q̇, q̈) at t (shape T): each (*T, 6).  ẋ = σ̇ t̂,
        ẍ = σ̈ t̂ − (σ̇²/r) r̂; Euler rates and accelerations are zero.
        """
        t, s, sd, sdd, rad, tan = self._frame(t)
        x = self.center + self.radius * rad
        xd = sd * tan
        xdd = sdd * tan - (sd * sd / self.radius) * rad
        z = np.zeros_like(x)
        return self._pose_block(x), np.concatenate((xd, z), -1), np.concatenate((xdd, z), -1)

    def jerk(self, t):
        """q⃛ (*T, 6) at t, regular part: x⃛ = −(3σ̇σ̈/r) r̂ − (σ̇³/r²) t̂ (σ⃛ = 0
        inside each phase; the impulses at the profile corners are not represented).
        """
        t, s, sd, sdd, rad, tan = self._frame(t)
        r = self.radius
        xddd = -(3 * sd * sdd / r) * rad - (sd ** 3 / r ** 2) * tan
        return np.concatenate((xddd, np.zeros_like(xddd)), -1)

    def __repr__(self):
        return (f'CirclePath(center={self.center.tolist()}, radius={self.radius}, tilt={self.tilt:.4f} rad, '
                f'feed={self.feed} m/s, accel={self.accel} m/s²; duration={self.duration:.4g} s)')


def circle_path(center=CIRCLE_CENTER, radius=CIRCLE_RADIUS, tilt=CIRCLE_TILT, feed=CIRCLE_FEED,
                accel=CIRCLE_ACCEL, orientation=CIRCLE_ORIENTATION, start_angle=0.0,
                turns=1.0) -> CirclePath:
    """The tilted circle of the paper's §9.1 as a :class:`CirclePath`.

    center (3,) in W [m]: default (0, 0.3, 0), the shipped home position,
    where the 0.40 m circle is reachable (kinematics.reachable) for any tilt
    from 0 to 60°; radius [m] 0.40 (paper); tilt [rad] from the horizontal
    X-Z plane about X, default 30° (our choice: the paper gives no value);
    feed [m/s] 0.2 = 12 m/min (paper); accel [m/s²] of the ramps, default
    1.0 (our choice); orientation (3,) constant z-x-z angles [rad], default
    horizontal platform (0, −π/2, 0); start_angle [rad] position on the
    circle at t = 0 (0: x = c + r e₁); turns (> 0, may be fractional).
    """
    return CirclePath(center, radius, tilt, feed, accel, orientation, start_angle, turns)
