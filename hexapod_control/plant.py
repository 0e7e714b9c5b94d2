"""The simulated machine: voltage in, motion out (EQUATIONS.md §8, Fig. 7), numpy only.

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

Friction.  ``friction=True`` switches on the joint friction of §10 through
``dynamics.inverse_dynamics(friction=True)``: forward dynamics solves the
implicit (90) + (107) by a fixed point on q̈ (``_friction_fixed_point``); in a
'fast' step stages 2–4 take one pass each (their defect correction).  It is
slow (≈ 3 ms per friction inverse-dynamics call): a hook, not the hot path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import dynamics as dyn
from . import kinematics as kin

__all__ = ['forward_dynamics', 'forward_dynamics_cartesian', 'PlantState', 'initial_state', 'step',
           'simulate', 'SimulationResult', 'Energy', 'plant_energy', 'potential_energy',
           'plant_power', 'state_derivative', 'STEP_MODES', 'FRICTION_TOL', 'FRICTION_MAX_ITER']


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


@dataclass(frozen=True)
class SimulationResult:
    """Samples of a simulation: t (n+1,) [s]; q, qd, i (n+1, 6); final : PlantState."""
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    i: np.ndarray
    final: PlantState


def simulate(model, state: PlantState, voltages, dt: float, n_steps: int,
             friction: bool = False, mode: str = 'fast') -> SimulationResult:
    """n_steps RK4 steps of dt [s] from ``state``, recording every state.

    voltages : a callable v(t) -> (6,) [V] (evaluated at the RK4 stage
    times); or an array: (6,) constant, (n_steps, 6) one hold value per step,
    or (n_steps, 3, 6) values at t, t + dt/2, t + dt of every step.
    friction, mode : as for :func:`step`.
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
