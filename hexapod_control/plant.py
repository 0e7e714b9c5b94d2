"""The simulated machine: voltage in, motion out (docs/equations.md §8, Fig. 7), numpy only.

State x = (q, q̇, i): pose [X, Y, Z, φ, θ, ψ] in W [m, rad], its Euler-angle
rates [m/s, rad/s] and the six motor currents [A].  The third-order vector ODE

    q̇ = q̇
    M_c(q) q̈ = τ_m − N_c(q, q̇) − G_c(q),   τ_m = K_t i          (90), (94)
    L di/dt  = v − R i − K_b θ̇_m,   θ̇_m = (2π n / p) J⁻¹(q) q̇     (95), (96)

is integrated by the classic fourth-order Runge-Kutta method at a fixed step
(``step``; ``simulate`` loops it).  It is simulated in Cartesian space (no
forward kinematics needed).

Forward dynamics.  (90) with M_c = K_a JᵀM + M_a J⁻¹ and
N_c + G_c = K_a Jᵀ h + (V_a J⁻¹ + M_a dJ⁻¹/dt) q̇ (h = N + G) is premultiplied
by J⁻ᵀ = (J⁻¹)ᵀ, which removes J altogether:

    (K_a M + M_a J⁻ᵀJ⁻¹) q̈ = J⁻ᵀ(τ_m − N_c − G_c)

The matrix on the left is symmetric positive definite (a sum of two SPD
matrices); N_c + G_c is the motor torque of ``dynamics.inverse_dynamics`` at
q̈ = 0 (82), one fused call.  No matrix is ever inverted.  The literal route
through ``dynamics.drive_cartesian`` is :func:`forward_dynamics_cartesian`;
the tests hold both to the inverse dynamics.

Amplifier model.  Voltages are clipped to ±motor.voltage_limit before use; a
non-finite voltage raises ValueError.  The current limit is a saturation of
the amplifier's current loop: after each step every |iᵢ| is clipped to
motor.current_limit (the energy the clip removes is not accounted for — it
is a limiter, not a physical element).  With the shipped machine the
electrical pole pair sits near −250 ± 355j rad/s (|λ|·dt ≈ 0.43 at 1 kHz),
well inside the RK4 stability region (|λ|·dt < 2.8).

Energy.  With K_t = K_b the model conserves energy:
dE/dt = vᵀi − R|i|² − (V_a/K_a)|l̇|² with E = ½q̇ᵀMq̇ + ½(M_a/K_a)|l̇|² (rotors)
+ V_g(q) + ½L|i|²; see ``plant_energy`` and ``plant_power``.

Fast plant.  :class:`FrozenPlant` (``simulate(mode='frozen')``) keeps the
configuration-dependent coefficients of this model frozen over a window of a
few ms, evaluated at the predicted window midpoint, and integrates each step
of the then linear system exactly (matrix exponential): much cheaper than
the RK4 step, for real-time simulation; the RK4 ``step`` stays the reference.

Friction.  ``friction=True`` switches on the joint friction of §10 through
``dynamics.inverse_dynamics(friction=True)``: forward dynamics solves the
implicit (90) + (107) by a fixed point on q̈ (``_friction_fixed_point``); in a
'fast' step stages 2–4 take one pass each (their defect correction).  It is
slow (an iterated inverse dynamics per evaluation): a hook, not the hot path.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import dynamics as dyn
from . import kinematics as kin
from ._linalg import expm as _expm, solve_batch as _gusolve

__all__ = ['forward_dynamics', 'forward_dynamics_cartesian', 'actuator_forces', 'PlantState',
           'initial_state', 'step', 'simulate', 'SimulationResult', 'Energy', 'plant_energy', 'potential_energy',
           'plant_power', 'state_derivative', 'STEP_MODES', 'SIMULATE_MODES', 'FRICTION_TOL',
           'FRICTION_MAX_ITER', 'FrozenPlant', 'FROZEN_WINDOW']


# ---------------------------------------------------------------------------
# forward dynamics
# ---------------------------------------------------------------------------

def _solve(A, b):
    """Solve A x = b, A (..., 6, 6) (SPD here; LU is as fast as Cholesky at
    this size in numpy), b (..., 6)."""
    return np.linalg.solve(A, b[..., None])[..., 0]


def _mv(A, x):
    """A (..., 6, 6) times x (..., 6)."""
    if A.ndim == 2 and x.ndim == 1:
        return A @ x                          # single state: skip einsum's parsing
    return np.einsum('...ij,...j->...i', A, x)


def forward_dynamics(model, q, qd, motor_torques, friction=False):
    """Platform acceleration from motor torques, (90) solved for q̈.

    q, qd : (..., 6) pose [m, rad] and Euler-angle rates [m/s, rad/s] in W.
    motor_torques : (..., 6) τ_m [N·m], strut order.
    friction : joint friction on (needs dynamics' friction support) / off.
    Returns q̈ : (..., 6) [m/s², rad/s²].

    Solves (K_a M + M_a J⁻ᵀJ⁻¹) q̈ = J⁻ᵀ(τ_m − N_c − G_c), i.e. (90)
    premultiplied by J⁻ᵀ (module docstring), with N_c + G_c the motor torques
    of ``inverse_dynamics`` at q̈ = 0.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    return _accel(model, q, qd, np.asarray(motor_torques, dtype=float), friction)[0]


def _accel(model, q, qd, tau_m, friction=False):
    """(q̈, l̇, A, J⁻ᵀ) at (q, q̇) under motor torques τ_m; the core of the plant.

    One inverse-dynamics call at q̈ = 0 gives N_c + G_c = M_a J̇⁻¹q̇ + V_a l̇
    + K_a F(q, q̇, 0) (its motor torques, (82) = (92) + (93)) and l̇; with
    A = J⁻ᵀM_c = K_a M + M_a J⁻ᵀJ⁻¹ (91), SPD, q̈ = A⁻¹ J⁻ᵀ(τ_m − N_c − G_c).
    """
    d = model.drive
    zero = np.zeros(np.broadcast_shapes(q.shape, qd.shape))
    r0 = dyn.inverse_dynamics(model, q, qd, zero, friction=False, terms=False)
    Ji = kin.inverse_jacobian(model, q)                                  # (15)
    JiT = np.swapaxes(Ji, -1, -2)
    A = d.K_a * dyn.mass_matrix(model, q) + d.M_a * (JiT @ Ji)           # J⁻ᵀ M_c, (91)
    qdd = _solve(A, _mv(JiT, tau_m - r0.motor_torques))                  # (90)
    if friction:
        qdd = _friction_fixed_point(model, q, qd, tau_m, qdd, A, JiT)
    return qdd, r0.ld, A, JiT


def _accel_corrected(model, q, qd, tau_m, guess, A, JiT, friction=False):
    """(q̈, l̇) by one defect correction: r = τ_m − τ_m^ID(q, q̇, guess) is the
    exact residual of (90) at the guess (friction included when on), and
    q̈ = guess + A_ref⁻¹J⁻ᵀ_ref r with A_ref, J⁻ᵀ_ref from a nearby state.
    Exact when they belong to (q, q̇) (τ^ID is affine in q̈ without
    friction); otherwise the error is (I − A_ref⁻¹J⁻ᵀ_ref M_c)(q̈ − guess),
    the product of two small differences."""
    r = dyn.inverse_dynamics(model, q, qd, guess, friction=bool(friction), terms=False)
    return guess + _solve(A, _mv(JiT, tau_m - r.motor_torques)), r.ld


def actuator_forces(model, q, qd, i, friction=False):
    """Force of the screw on the nut F (..., 6) [N] at a plant state: (82)
    solved for F, K_a F = τ_m − M_a l̈ − V_a l̇, with τ_m = K_t i (94) and l̈
    from the plant's own forward dynamics (90) (what a load cell on the nut
    would read).

    q, qd : (..., 6) pose [m, rad] and Euler-angle rates [m/s, rad/s] in W;
    i : (..., 6) motor currents [A]; friction as for :func:`forward_dynamics`.
    :meth:`FrozenPlant.actuator_forces` is the cheap window-model version.
    """
    d = model.drive
    tau_m = model.motor.torque_constant * np.asarray(i, dtype=float)                  # (94)
    qdd = forward_dynamics(model, q, qd, tau_m, friction=friction)                    # (90)
    ld = kin.strut_rates(model, q, qd)                                                # (15)
    ldd = kin.strut_accelerations(model, q, qd, qdd)                                  # (23)
    return (tau_m - d.M_a * ldd - d.V_a * ld) / d.K_a                                 # (82)


def forward_dynamics_cartesian(model, q, qd, motor_torques):
    """(90) literally: M_c q̈ = τ_m − N_c − G_c with ``dynamics.drive_cartesian``
    (general LU solve).  Same arguments and result as :func:`forward_dynamics`
    without friction; kept as the reference the fast route is tested against."""
    M_c, N_c, G_c = dyn.drive_cartesian(model, q, qd)
    rhs = np.asarray(motor_torques, dtype=float) - N_c - G_c
    return np.linalg.solve(M_c, rhs[..., None])[..., 0]


FRICTION_TOL = 1e-10      # m/s², rad/s²: fixed-point tolerance on q̈ with friction
FRICTION_MAX_ITER = 20


def _friction_fixed_point(model, q, qd, tau_m, qdd, A, JiT):
    """Friction hook: solve (90) + (107) for q̈ by the fixed point
    q̈ ← q̈ + A⁻¹J⁻ᵀ(τ_m − τ_m^ID(q, q̇, q̈; friction on)), from the
    frictionless q̈.  The friction torques depend on q̈ only through the joint
    reactions (weakly, μ r ≪ 1), so it converges in a few passes; raises
    RuntimeError if it does not within FRICTION_MAX_ITER."""
    for _ in range(FRICTION_MAX_ITER):
        r = dyn.inverse_dynamics(model, q, qd, qdd, friction=True, terms=False).motor_torques
        dq = _solve(A, _mv(JiT, tau_m - r))
        qdd = qdd + dq
        if np.max(np.abs(dq)) <= FRICTION_TOL * (1.0 + np.max(np.abs(qdd))):
            return qdd
    raise RuntimeError('forward dynamics with friction: fixed point did not converge')


# ---------------------------------------------------------------------------
# state and step
# ---------------------------------------------------------------------------

def _vec6(name, x):
    a = np.array(x, dtype=float)          # a copy: the state owns its arrays
    if a.shape != (6,):
        raise ValueError(f'{name} must have shape (6,), got {a.shape}')
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PlantState:
    """One plant state (immutable; arrays read-only copies).

    t : time [s]; q : (6,) pose [X, Y, Z, φ, θ, ψ] in W [m, rad];
    qd : (6,) Euler-angle rates [m/s, rad/s]; i : (6,) motor currents [A].
    """
    t: float
    q: np.ndarray
    qd: np.ndarray
    i: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, 't', float(self.t))
        for k in ('q', 'qd', 'i'):
            object.__setattr__(self, k, _vec6(k, getattr(self, k)))


def _state(t, q, qd, i):
    """Build a PlantState from fresh (6,) float arrays without re-validation."""
    s = object.__new__(PlantState)
    for a in (q, qd, i):
        a.setflags(write=False)
    object.__setattr__(s, 't', t)
    object.__setattr__(s, 'q', q)
    object.__setattr__(s, 'qd', qd)
    object.__setattr__(s, 'i', i)
    return s


def initial_state(model, q, qd=None, i=None, t=0.0, hold=True):
    """A :class:`PlantState` at pose q (6,), rates qd (default 0).

    i : (6,) currents [A]; default (``hold``) the currents whose torques give
    the motion q̈ = 0 at (q, q̇) — i = τ_m/K_t of the inverse dynamics, i.e.
    the platform held against gravity — else zero.  Raises ValueError on a
    bad shape or a non-finite value.
    """
    qd = np.zeros(6) if qd is None else qd
    if i is None:
        if hold:
            tau = dyn.inverse_dynamics(model, np.asarray(q, float), np.asarray(qd, float), np.zeros(6),
                                       friction=False, terms=False).motor_torques
            i = tau / model.motor.torque_constant
        else:
            i = np.zeros(6)
    s = PlantState(t, q, qd, i)
    if not (math.isfinite(s.t) and np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.qd))
            and np.all(np.isfinite(s.i))):
        raise ValueError('initial state must be finite')
    return s


def state_derivative(model, q, qd, i, v, friction=False):
    """Right-hand side of Fig. 7: (q̇, q̈, di/dt), each (..., 6).

    q, qd (..., 6) [m, rad; /s]; i (..., 6) [A]; v (..., 6) [V] (used as is,
    no clamping).  di/dt = (v − R i − K_b θ̇_m)/L (95), θ̇_m = (2πn/p) J⁻¹q̇ (96).
    """
    m = model.motor
    i = np.asarray(i, dtype=float)
    qdd, ld = _accel(model, np.asarray(q, dtype=float), np.asarray(qd, dtype=float),
                     m.torque_constant * i, friction)[:2]                              # (90), (94)
    return qd, qdd, _di_dt(model, i, v, ld)


def _di_dt(model, i, v, ld):
    """(95), (96): di/dt = (v − R i − K_b (2πn/p) l̇)/L [A/s]."""
    m = model.motor
    return (v - m.resistance * i - m.back_emf_constant * model.drive.motor_rate_per_strut_rate * ld) \
        / m.inductance


def _stage_voltages(model, voltages, t, dt):
    """(v(t), v(t + dt/2), v(t + dt)) clamped, from a (6,) hold value, a (3, 6)
    array of those three values, or a callable v(t) -> (6,)."""
    if callable(voltages):
        v = np.array([voltages(t), voltages(t + 0.5 * dt), voltages(t + dt)], dtype=float)
    else:
        v = np.asarray(voltages, dtype=float)
        if v.shape == (6,):
            v = np.broadcast_to(v, (3, 6))
        elif v.shape != (3, 6):
            raise ValueError(f'voltages must have shape (6,) or (3, 6) or be callable, got {v.shape}')
    if v.shape != (3, 6):
        raise ValueError(f'voltages(t) must return shape (6,), got {v.shape[1:]}')
    if not np.all(np.isfinite(v)):
        raise ValueError('non-finite motor voltage')
    lim = model.motor.voltage_limit
    return np.clip(v, -lim, lim)


STEP_MODES = ('fast', 'exact')


def step(model, state: PlantState, voltages, dt: float, friction: bool = False,
         mode: str = 'fast') -> PlantState:
    """Advance the plant by one classic RK4 step of dt [s]; returns a new state.

    voltages : motor voltages [V], either (6,) held constant over the step
        (zero-order hold, what a sampled amplifier does), or (3, 6) the
        values at t, t + dt/2, t + dt, or a callable v(t) -> (6,) (these two
        keep RK4's order for a smooth input).  Clipped to ±voltage_limit;
        non-finite values raise ValueError.
    friction : joint friction hook (see :func:`forward_dynamics`).
    mode : 'exact' — every RK4 stage solves (90) with M, J⁻¹ of that stage
        (4 mass matrices per step); 'fast' (default) — M_c is assembled
        once, at the first stage, and stages 2–4 solve (90) by one defect
        correction from the previous stage's q̈ (``_accel_corrected``): the
        residual is exact (one inverse-dynamics call), only the correction
        uses the step-start M_c.  Its extra error is the product of two O(dt)
        differences, O(dt²) in q̈ and O(dt³) per step with a tiny constant
        (tests bound it against 'exact'); it saves three mass matrices.
    After the step the currents are clipped to ±current_limit (amplifier
    current-loop saturation).  A non-finite result (a singular pose, a
    divergent step) raises FloatingPointError.
    """
    dt = float(dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f'dt must be finite and > 0 (got {dt})')
    if mode not in STEP_MODES:
        raise ValueError(f'mode must be one of {STEP_MODES} (got {mode!r})')
    v0, vh, v1 = _stage_voltages(model, voltages, state.t, dt)
    q, qd, i = state.q, state.qd, state.i
    Kt = model.motor.torque_constant
    h2 = 0.5 * dt
    qdd1, ld, A, JiT = _accel(model, q, qd, Kt * i, friction)
    k1 = (qd, qdd1, _di_dt(model, i, v0, ld))
    guess = qdd1
    ks = [k1]
    for c, v in ((h2, vh), (h2, vh), (dt, v1)):
        kp = ks[-1]
        qs, qds, is_ = q + c * kp[0], qd + c * kp[1], i + c * kp[2]
        if mode == 'fast':
            qdd, ld = _accel_corrected(model, qs, qds, Kt * is_, guess, A, JiT, friction)
        else:
            qdd, ld = _accel(model, qs, qds, Kt * is_, friction)[:2]
        guess = qdd
        ks.append((qds, qdd, _di_dt(model, is_, v, ld)))
    k1, k2, k3, k4 = ks
    w = dt / 6.0
    qn = q + w * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    qdn = qd + w * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    i_n = i + w * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    lim = model.motor.current_limit
    np.clip(i_n, -lim, lim, out=i_n)                      # amplifier current limit
    if not (np.all(np.isfinite(qn)) and np.all(np.isfinite(qdn))):
        raise FloatingPointError(f'plant state became non-finite at t = {state.t + dt:.6g} s '
                                 '(singular pose or divergent step)')
    return _state(state.t + dt, qn, qdn, i_n)


# ---------------------------------------------------------------------------
# the fast plant: coefficients frozen over a short window, exact LTI steps
# ---------------------------------------------------------------------------

FROZEN_WINDOW = 4e-3      # s, default coefficient window of FrozenPlant (refresh period)


@functools.lru_cache(maxsize=16)
def _gravity_consts(model):
    p1, p2 = model.strut.moving_part, model.strut.fixed_part
    return (model.platform.mass, tuple(model.platform.center_of_mass.tolist()),
            [tuple(r) for r in model.platform_points.tolist()],
            [tuple(r) for r in model.base_points.tolist()],
            p1.mass, p2.mass * p2.com_distance - p1.mass * p1.com_distance)


def _gravity_forces_single(model, q, g):
    """G(q) (76) = ∂V_g/∂q [N, N·m] for one pose q (6,) under gravity g (3,) [m/s²],
    on Python floats (a short, closed form; ``dynamics.gravity_forces`` runs the whole
    Newton-Euler).  From V_g = −Σ m g·r (``potential_energy``) with δr = δx + δϕ × Rr
    (δϕ = E δe) and δn = (I − nnᵀ)δa/l for the strut parts at a − l₁n and b + l₂n:

        G = −[Σ u ; Eᵀ Σ ρ × u],  u = m_p g (ρ = r̄),  m₁g + (m₂l₂ − m₁l₁)(g − (g·n)n)/l (ρ = Rᵢ).
    """
    mp, (px, py, pz), Pa, B, m1, k2 = _gravity_consts(model)
    X, Y, Zq, phi, theta, psi = q
    gx, gy, gz = g
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R00, R01, R02 = cf * cp - ct * sp * sf, -cf * sp - ct * cp * sf, sf * st        # (3)
    R10, R11, R12 = cp * sf + cf * ct * sp, cf * ct * cp - sf * sp, -cf * st
    R20, R21, R22 = st * sp, cp * st, ct
    rx = R00 * px + R01 * py + R02 * pz                                           # r̄ (66)
    ry = R10 * px + R11 * py + R12 * pz
    rz = R20 * px + R21 * py + R22 * pz
    fx, fy, fz = mp * gx, mp * gy, mp * gz
    mx, my, mz = ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx
    for (ax, ay, az), (bx, by, bz) in zip(Pa, B):
        Rx = R00 * ax + R01 * ay + R02 * az                                       # Rᵢ = W_R_P ᴾaᵢ
        Ry = R10 * ax + R11 * ay + R12 * az
        Rz = R20 * ax + R21 * ay + R22 * az
        Lx, Ly, Lz = X + Rx - bx, Y + Ry - by, Zq + Rz - bz
        il = 1.0 / math.sqrt(Lx * Lx + Ly * Ly + Lz * Lz)
        nx, ny, nz = Lx * il, Ly * il, Lz * il
        gn = gx * nx + gy * ny + gz * nz
        c = k2 * il
        ux, uy, uz = m1 * gx + c * (gx - gn * nx), m1 * gy + c * (gy - gn * ny), m1 * gz + c * (gz - gn * nz)
        fx, fy, fz = fx + ux, fy + uy, fz + uz
        mx, my, mz = mx + Ry * uz - Rz * uy, my + Rz * ux - Rx * uz, mz + Rx * uy - Ry * ux
    # Eᵀ m with the columns of E (4): (0, 0, 1), (cφ, sφ, 0), (sφsθ, −cφsθ, cθ)
    return np.array((-fx, -fy, -fz, -mz, -(cf * mx + sf * my), -(sf * st * mx - cf * st * my + ct * mz)))


class FrozenPlant:
    """The fast plant: the model of :func:`step` (friction off) with its
    configuration-dependent coefficients frozen over a short window, each step
    integrated exactly.  Stateful: it caches the window's matrices.

    model : HexapodModel; state : PlantState (start); dt : fixed step [s];
    window : coefficient refresh period [s] (rounded to whole steps, ≥ 1).
    ``step(voltages)`` advances by dt and returns the new state (``state``).

    Within a window (90), (94)–(96) are linear time-invariant in x = (q, q̇, i)
    (18,):

        q̈ = P (K_t i − (V_a J⁻¹ + D) q̇ − r_m + D q̇_m),  P = A⁻¹J⁻ᵀ,  A = K_a M + M_a J⁻ᵀJ⁻¹
        L di/dt = v − R i − K_b (2πn/p) J⁻¹ q̇

    r(q, q̇) = M_a J̇⁻¹q̇ + K_a F(q, q̇, 0) is the motor-torque bias (gravity,
    Coriolis/centrifugal; ``inverse_dynamics`` at q̈ = 0 less the damping
    V_a l̇, which stays exact).  At fixed q it is exactly quadratic in q̇,
    r = r_G(q) + C(q̇, q̇), with J⁻ᵀr_G = K_a G(q); so it is linearised in q̇
    about q̇_m without error but the C(δq̇, δq̇) term: D = ∂r/∂q̇ = 2C(q̇_m, ·),
    J⁻ᵀr_m = K_a G(q_m) + J⁻ᵀC(q̇_m, q̇_m).

    Where: everything is evaluated at the state predicted for the window's
    midpoint, q_m = q + q̇W/2 + q̈W²/8, q̇_m = q̇ + q̈W/2 (W the window, q̈
    from the last window's model, exact at the start), which cancels the
    first-order error of freezing over the window.  J⁻¹ and G (closed form,
    ``_gravity_forces_single``) every window; the slowly varying M and the
    Coriolis tensor Γ (C(a, b) = Σ aⱼbₖΓⱼₖ, one batched inverse dynamics by
    polarization) every SLOW_PERIODS seconds and, in between, on the line
    through their last two evaluations (O(Δt²) along a smooth motion).

    Step: the exact solution of the frozen system,
    x₁ = e^{hF}x₀ + hφ₁(hF)(g + Bv₀) [+ hφ₂(hF)B(h v̇) + 2hφ₃(hF)B(h²v̈/2)],
    for a constant voltage (a (6,) hold) or the quadratic through v(t),
    v(t + dt/2), v(t + dt) ((3, 6) or a callable), the φ-matrices from one
    exponential of a (25, 25) block matrix per window (Van Loan; (37, 37)
    once a window sees a non-constant voltage) with balanced units: no
    stability limit, no integration error in the fast electrical modes.

    Limits exactly as :func:`step`: voltages clipped to ±voltage_limit before
    use (non-finite: ValueError), currents clipped to ±current_limit after
    every step, a non-finite state or a singular pose raises FloatingPointError.

    Cost: per step two (18,) matrix-vector products; per window one J⁻¹, one
    G, one 6×6 solve and one exponential; M every 2 windows, Γ every 0.1 s.
    Accuracy against the RK4 reference: bounded in test_drives_plant.py.
    """

    def __init__(self, model, state: PlantState, dt: float, window: float = FROZEN_WINDOW):
        dt, window = float(dt), float(window)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f'dt must be finite and > 0 (got {dt})')
        if not (window >= 0 and math.isfinite(window)):
            raise ValueError(f'window must be finite and ≥ 0 (got {window})')
        self.model, self.dt = model, dt
        self.refresh = max(1, int(round(window / dt)))          # steps per window
        m, d = model.motor, model.drive
        self._Kt, self._Va, self._L, self._R = m.torque_constant, d.V_a, m.inductance, m.resistance
        self._Ka, self._Ma = d.K_a, d.M_a
        self._cb = m.back_emf_constant * d.motor_rate_per_strut_rate
        self._vlim, self._ilim = m.voltage_limit, m.current_limit
        self._g = tuple(np.asarray(model.gravity, dtype=float).tolist())
        W = self.refresh * dt
        self._slow_periods = {k: max(1, round(v / W)) * W for k, v in self.SLOW_PERIODS.items()}
        self.refreshes = 0                                      # windows so far (diagnostics)
        self.reset(state)

    def reset(self, state: PlantState):
        """Restart from ``state``; the next step opens a new window."""
        self._t = float(state.t)
        self._x = np.concatenate((state.q, state.qd, state.i))
        self._state = state
        self._k = 0                    # steps taken in the current window
        self._Z = None                 # no window model yet
        self._cache = {}               # slow coefficients: key -> (value, time, rate)

    @property
    def state(self) -> PlantState:
        """The current :class:`PlantState`."""
        return self._state

    SLOW_PERIODS = {'mass': 0.01, 'gamma': 0.1}   # s, re-evaluation of M and Γ (whole windows)
    _GAMMA_EPS = 0.1          # m/s, rad/s: rate of the polarization points (exact for any)

    def _refresh(self):
        """Coefficients at the predicted window midpoint; the window's Van Loan
        matrix and its exponential (φ₀, hφ₁g, hφ₁B)."""
        model, h, x = self.model, self.dt, self._x
        q, qd, i = x[:6], x[6:12], x[12:]
        first = self._Z is None
        if first:                                               # q̈ now: exact at the start,
            qdd = _accel(model, q, qd, self._Kt * i)[0]
        else:                                                   # else the last window's model
            Zq = self._Z[6:12]
            qdd = (Zq[:, 6:12] @ qd + Zq[:, 12:18] @ i * (1.0 / self._sig) + Zq[:, 18]) * (1.0 / h)
        w2 = 0.5 * self.refresh * h
        qm = q + w2 * qd + (0.5 * w2 * w2) * qdd
        qdm = qd + w2 * qdd
        Ji = kin.inverse_jacobian(model, qm)                                        # (15)
        JiT = Ji.T
        tm = self._t + w2                                                           # window midpoint
        M = self._slow('mass', tm, lambda: dyn.mass_matrix(model, qm))
        A = self._Ka * M + self._Ma * (JiT @ Ji)                                    # (91)
        self._gh = gh = self._slow('gamma', tm, lambda: self._coriolis_tensor(qm))   # [Γ | H] (6, 72)
        D = 2.0 * (qdm @ gh[:, :36]).reshape(6, 6).T                                # ∂r/∂q̇ at q̇_m
        self._Ji = Ji
        if first:
            # currents scaled, i = σ ĩ, so that both coupling blocks are equally large
            # (balanced units); σ is kept for the run (the blocks change slowly)
            sig = (self._cb / self._L) * abs(Ji).max() / (self._Kt * abs(np.linalg.solve(A, JiT)).max())
            self._sig = sig = math.sqrt(sig)
            Z = self._Z = np.zeros((25, 25))                                        # Van Loan, scaled
            Z.flat[6:6 * 26:26] = h                                                 # q' = q̇
            Z.flat[12 * 26:18 * 26:26] = -h * self._R / self._L                     # L i' = −R i …
            Z.flat[12 * 25 + 19:18 * 25 + 19:26] = h / (self._L * sig)              # … + v
            self._W = np.zeros((6, 13))
            self._W[:, 6:12] = (h * self._Kt * sig) * np.eye(6)
        Z, sig, W = self._Z, self._sig, self._W
        # q̈ = A⁻¹J⁻ᵀ(K_t i − (V_a J⁻¹ + D) q̇ − r_m + D q̇_m), J⁻ᵀr_m = K_a G + J⁻ᵀC_m, D q̇_m = 2C_m
        np.multiply(Ji, -h * self._Va, out=W[:, :6])
        W[:, :6] -= h * D
        np.multiply(D @ qdm, 0.5 * h, out=W[:, 12])                                 # h C_m
        RHS = JiT @ W
        RHS[:, 12] -= (h * self._Ka) * _gravity_forces_single(model, qm.tolist(), self._g)
        with np.errstate(all='ignore'):
            Zq = _gusolve(A, RHS)
        if not math.isfinite(Zq.sum()):
            raise FloatingPointError(f'plant coefficients non-finite at t = {self._t:.6g} s '
                                     '(singular pose)')
        Z[6:12, 6:19] = Zq
        np.multiply(Ji, -(h * self._cb) / (self._L * sig), out=Z[12:18, 6:12])    # back-emf
        E = _expm(Z)[:18]
        E[:, 12:18] *= 1.0 / sig                                                    # back to amperes
        E[12:18] *= sig
        self._Phi, self._c, self._Bv = E[:, :18], E[:, 18], E[:, 19:25]             # φ₀, hφ₁g, hφ₁B
        self._B23 = None                                                            # on demand
        self._k = 0
        self.refreshes += 1

    def _slow(self, key, t, evaluate):
        """A slowly varying coefficient at time t: ``evaluate()`` (at the current
        window midpoint) once every SLOW_PERIODS[key] seconds, in between the
        straight line through its last two evaluations (error O(Δt²) along a
        smooth motion instead of O(Δt) for a held value)."""
        c = self._cache.get(key)
        if c is None or t - c[1] >= self._slow_periods[key] - 1e-12:
            val = evaluate()
            rate = None if c is None else (val - c[0]) * (1.0 / (t - c[1]))
            self._cache[key] = (val, t, rate)
            return val
        val, t0, rate = c
        return val if rate is None else val + (t - t0) * rate

    def _coriolis_tensor(self, q):
        """[Γ | H] (6, 72) at pose q, rows j of Γ, H (6, 6, 6) flattened, with
        r(q, q̇) = r(q, 0) + Σⱼₖ q̇ⱼq̇ₖ Γⱼₖ (r the motor-torque bias of
        ``inverse_dynamics`` at q̈ = 0 less its damping V_a l̇) and the strut
        acceleration at q̈ = 0, J̇⁻¹q̇ = Σⱼₖ q̇ⱼq̇ₖ Hⱼₖ.  Both are exactly quadratic
        in q̇ at fixed q, so one batched call at q̇ ∈ {0, εeⱼ, ε(eⱼ + eₖ)}
        (22 rates) gives them by polarization."""
        e = self._GAMMA_EPS
        iu = np.triu_indices(6, 1)
        QD = np.zeros((22, 6))
        QD[np.arange(1, 7), np.arange(6)] = e
        QD[7 + np.arange(15), iu[0]] = e
        QD[7 + np.arange(15), iu[1]] = e
        r = dyn.inverse_dynamics(self.model, np.broadcast_to(q, (22, 6)), QD, np.zeros((22, 6)),
                                 friction=False, terms=False)
        rb = np.concatenate((r.motor_torques - self._Va * r.ld, r.ldd), 1)           # (22, 12)
        cjj = rb[1:7] - rb[0]                                                       # ε²Γⱼⱼ
        G = np.empty((6, 6, 12))
        G[np.arange(6), np.arange(6)] = cjj
        cjk = 0.5 * (rb[7:] - rb[0] - cjj[iu[0]] - cjj[iu[1]])                     # ε²Γⱼₖ
        G[iu[0], iu[1]] = cjk
        G[iu[1], iu[0]] = cjk
        G *= 1.0 / (e * e)
        return np.concatenate((G[..., :6].reshape(6, 36), G[..., 6:].reshape(6, 36)), 1)

    def acceleration(self):
        """q̈ (6,) [m/s², rad/s²] at the current state from the current window's
        model (opens a window if none is open)."""
        if self._Z is None:
            self._refresh()
        x, Zq = self._x, self._Z[6:12]
        return (Zq[:, 6:12] @ x[6:12] + Zq[:, 12:18] @ x[12:] * (1.0 / self._sig) + Zq[:, 18]) \
            * (1.0 / self.dt)

    def actuator_forces(self):
        """Force of the screw on the nut F (6,) [N] at the current state, (82)
        solved for F, K_a F = K_t i − M_a l̈ − V_a l̇, from the window's model:
        q̈ (:meth:`acceleration`), l̇ = J⁻¹q̇ and l̈ = J⁻¹q̈ + J̇⁻¹q̇ with the
        window's J⁻¹ and H (no extra dynamics call; the frozen coefficients
        make it differ slightly from the exact value)."""
        qdd = self.acceleration()
        x, Ji = self._x, self._Ji
        qd = x[6:12]
        ld = Ji @ qd
        ldd = Ji @ qdd + qd @ (qd @ self._gh[:, 36:]).reshape(6, 6)                 # (23)
        return (self._Kt * x[12:] - self._Ma * ldd - self._Va * ld) * (1.0 / self._Ka)

    def _quadratic_input(self):
        """[hφ₂B | 2hφ₃B] (18, 12) of the window: the (37, 37) Van Loan matrix."""
        n, sig = 37, self._sig
        Z = np.zeros((n, n))
        Z[:25, :25] = self._Z
        Z.flat[19 * n + 25:31 * n + 25:n + 1] = 1.0                                 # v → v' → v''
        E = _expm(Z)[:18, 25:]
        E[12:18] *= sig
        E[:, 6:] *= 2.0
        return E

    def step(self, voltages) -> PlantState:
        """Advance by dt under ``voltages`` (as for :func:`step`: (6,) held over
        the step, (3, 6) values at t, t + dt/2, t + dt, or a callable v(t));
        returns the new state (also ``self.state``)."""
        if self._k >= self.refresh or self._Z is None:
            self._refresh()
        v = voltages
        if type(v) is np.ndarray and v.shape == (6,) and v.dtype == np.float64:
            if not math.isfinite(v.sum()):
                raise ValueError('non-finite motor voltage')
            lim = self._vlim
            v0 = np.minimum(np.maximum(v, -lim), lim)
            x = self._Phi @ self._x
            x += self._c
            x += self._Bv @ v0
        else:
            v0, vh, v1 = _stage_voltages(self.model, voltages, self._t, self.dt)
            x = self._Phi @ self._x + self._c + self._Bv @ v0
            if not (np.array_equal(v0, vh) and np.array_equal(v0, v1)):
                if self._B23 is None:
                    self._B23 = self._quadratic_input()
                x += self._B23 @ np.concatenate((4.0 * vh - 3.0 * v0 - v1, 2.0 * (v0 + v1) - 4.0 * vh))
        i = x[12:]
        np.minimum(i, self._ilim, out=i)                                            # current limit
        np.maximum(i, -self._ilim, out=i)
        if not math.isfinite(x[:12].sum()):
            raise FloatingPointError(f'plant state became non-finite at t = {self._t + self.dt:.6g} s '
                                     '(singular pose or divergent step)')
        x.setflags(write=False)
        self._x = x
        self._k += 1
        self._t += self.dt
        self._state = s = _state(self._t, x[:6], x[6:12], i)
        return s


@dataclass(frozen=True)
class SimulationResult:
    """Samples of a simulation: t (n+1,) [s]; q, qd, i (n+1, 6); final : PlantState."""
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    i: np.ndarray
    final: PlantState


SIMULATE_MODES = STEP_MODES + ('frozen',)


def simulate(model, state: PlantState, voltages, dt: float, n_steps: int,
             friction: bool = False, mode: str = 'fast',
             window: float = FROZEN_WINDOW) -> SimulationResult:
    """n_steps steps of dt [s] from ``state``, recording every state.

    voltages : a callable v(t) -> (6,) [V] (evaluated at the RK4 stage
    times); or an array: (6,) constant, (n_steps, 6) one hold value per step,
    or (n_steps, 3, 6) values at t, t + dt/2, t + dt of every step.
    friction, mode : as for :func:`step`; or mode 'frozen', a
    :class:`FrozenPlant` with the given ``window`` [s] (no friction).
    """
    n_steps = int(n_steps)
    if not callable(voltages):
        v = np.asarray(voltages, dtype=float)
        if v.shape in ((6,), (3, 6)):
            v = np.broadcast_to(v, (n_steps,) + v.shape)
        if v.shape[:1] != (n_steps,) or v.shape[1:] not in ((6,), (3, 6)):
            raise ValueError(f'voltages array must be (6,), (n_steps, 6) or (n_steps, 3, 6); got {v.shape}')
    out = [state]
    s = state
    if mode == 'frozen':
        if friction:
            raise ValueError("mode 'frozen' has no friction (use 'fast' or 'exact')")
        fp = FrozenPlant(model, state, dt, window=window)
        for k in range(n_steps):
            out.append(fp.step(voltages if callable(voltages) else v[k]))
        s = fp.state
    else:
        for k in range(n_steps):
            s = step(model, s, voltages if callable(voltages) else v[k], dt, friction=friction, mode=mode)
            out.append(s)
    return SimulationResult(t=np.array([x.t for x in out]), q=np.array([x.q for x in out]),
                            qd=np.array([x.qd for x in out]), i=np.array([x.i for x in out]), final=s)


# ---------------------------------------------------------------------------
# energy
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Energy:
    """Energies of the plant [J]: kinetic (platform + struts + rotors),
    potential (gravity), magnetic (motor inductances); total = their sum."""
    kinetic: float
    potential: float
    magnetic: float

    @property
    def total(self) -> float:
        return self.kinetic + self.potential + self.magnetic


def potential_energy(model, q):
    """Gravitational potential V_g = −Σ m g·r [J] of the platform COM and both
    strut-part COMs (part 1 at aᵢ − l₁nᵢ, part 2 at bᵢ + l₂nᵢ).
    q : (..., 6) -> (...).  ∂V_g/∂q = G(q) of (76)."""
    q = np.asarray(q, dtype=float)
    ip = kin.inverse_position(model, q)
    g = model.gravity
    s = model.strut
    r_p = q[..., :3] + ip.R @ model.platform.center_of_mass                    # (66)
    r_1 = ip.a - s.moving_part.com_distance * ip.n
    r_2 = model.base_points + s.fixed_part.com_distance * ip.n
    return -(model.platform.mass * (r_p @ g) + s.moving_part.mass * np.sum(r_1 @ g, -1)
             + s.fixed_part.mass * np.sum(r_2 @ g, -1))


def plant_energy(model, state: PlantState) -> Energy:
    """Kinetic ½q̇ᵀM(q)q̇ + ½(M_a/K_a)|l̇|² (rotors: M_a/K_a = (2π/p)²(J_s + n²J_m)),
    potential (``potential_energy``) and magnetic ½L|i|² energies [J]."""
    M = dyn.mass_matrix(model, state.q)
    ld = kin.strut_rates(model, state.q, state.qd)
    d = model.drive
    kinetic = 0.5 * state.qd @ M @ state.qd + 0.5 * (d.M_a / d.K_a) * (ld @ ld)
    return Energy(kinetic=float(kinetic), potential=float(potential_energy(model, state.q)),
                  magnetic=float(0.5 * model.motor.inductance * (state.i @ state.i)))


def plant_power(model, state: PlantState, voltages):
    """Power flows [W] at a state: (input vᵀi, resistive R|i|², drive damping
    (V_a/K_a)|l̇|²); dE/dt = input − resistive − damping (friction and the
    current clip aside).  voltages (6,) [V] as applied (after clamping)."""
    v = np.asarray(voltages, dtype=float)
    ld = kin.strut_rates(model, state.q, state.qd)
    d = model.drive
    return (float(v @ state.i), float(model.motor.resistance * (state.i @ state.i)),
            float((d.V_a / d.K_a) * (ld @ ld)))
