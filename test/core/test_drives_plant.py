"""Drives (82)–(96) and the voltage-driven plant (90), (94)–(96), Fig. 7."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import _linalg
from hexapod_control import drives
from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control import plant
from hexapod_control import trajectory as tr

from _helpers import make_model, random_states

# A lossless mechanism: no viscous drive damping, no joint friction.
LOSSLESS = dict(drive={'screw_damping': 0.0, 'motor_damping': 0.0}, friction={'coefficient': 0.0})
# A weakly coupled motor (R/L = 100 /s, back-emf braking ≈ 0.04 /s) so that a
# free motion lasts the whole 10 s instead of being braked in milliseconds.
SLOW_MOTOR = {'resistance': 1.0e4, 'inductance': 100.0, 'voltage_limit': 1.0e6}


def cumulative_simpson(f, dt):
    """∫₀ᵗ f dt at the even samples of f (n+1,) (composite Simpson, O(dt⁴)); NaN at odd ones."""
    c = np.full(len(f), np.nan)
    c[0] = 0.0
    c[2::2] = np.cumsum(dt / 3.0 * (f[0:-2:2] + 4.0 * f[1:-1:2] + f[2::2]))
    return c


def energies(model, res):
    return np.array([plant.plant_energy(model, plant.PlantState(t, q, qd, i)).total
                     for t, q, qd, i in zip(res.t, res.q, res.qd, res.i)])


# ---------------------------------------------------------------------------
# drives
# ---------------------------------------------------------------------------

def test_motor_relations(model):
    rng = np.random.default_rng(10)
    ld, i, di = rng.normal(size=(3, 4, 6))
    p, n = model.drive.screw_pitch, model.drive.gear_ratio
    assert_allclose(drives.motor_rates(model, ld), 2 * math.pi * n / p * ld, rtol=1e-15)      # (96)
    assert_allclose(2 * math.pi * n / p, 1256.6370614359173, rtol=1e-15)                      # shipped 10 mm, 2:1
    m = model.motor
    assert_allclose(drives.back_emf(model, ld), m.back_emf_constant * 2 * math.pi * n / p * ld, rtol=1e-15)
    assert_allclose(drives.motor_voltage(model, i, di, ld),
                    m.inductance * di + m.resistance * i + drives.back_emf(model, ld), rtol=1e-15)  # (95)
    tau = drives.motor_torque_from_current(model, i)
    assert_allclose(tau, m.torque_constant * i, rtol=1e-15)                                    # (94)
    assert_allclose(drives.motor_current_from_torque(model, tau), i, rtol=1e-15)


def test_clamps(model):
    lim_v, lim_i = model.motor.voltage_limit, model.motor.current_limit
    v = np.array([-1e3, -lim_v, -1.0, 0.0, lim_v * 0.5, 1e9])
    assert_allclose(drives.clamp_voltage(model, v), [-lim_v, -lim_v, -1.0, 0.0, lim_v * 0.5, lim_v])
    i = np.array([-1e3, -lim_i, -1.0, 0.0, lim_i * 0.5, 1e9])
    assert_allclose(drives.clamp_current(model, i), [-lim_i, -lim_i, -1.0, 0.0, lim_i * 0.5, lim_i])


def test_static_feedforward_is_a_static_force_balance(model):
    """At rest the feedforward is v = R i with K_a F = K_t i and (J⁻¹)ᵀF = ∂V_g/∂q
    (virtual work), V_g the potential energy — independent of the Newton-Euler code."""
    q = random_states(model, 5, seed=11)[0]
    z = np.zeros_like(q)
    v, i, tau = drives.feedforward_voltages(model, q, z, z, friction=False)
    h = 1e-5
    dV = np.stack([(plant.potential_energy(model, q + h * e) - plant.potential_energy(model, q - h * e))
                   / (2 * h) for e in np.eye(6)], -1)
    F = tau / model.drive.K_a                                                   # (82) at rest
    JinvT_F = np.einsum('...ij,...i->...j', kin.inverse_jacobian(model, q), F)   # (74)
    assert_allclose(JinvT_F, dV, rtol=1e-7, atol=1e-6 * np.abs(dV).max())
    assert_allclose(v, model.motor.resistance * i, rtol=1e-12)
    assert_allclose(i, tau / model.motor.torque_constant, rtol=1e-15)


def test_feedforward_current_rate_is_the_time_derivative():
    """di/dt implied by the voltage, (v − R i − K_b θ̇)/L, equals the central
    time difference of i(t) along the trajectory (circle and a rotating move)."""
    model = make_model()
    mv = tr.LinearMove(model.home_pose, model.home_pose + np.array([0.1, 0.05, -0.1, 0.2, 0.15, -0.2]),
                       v_lin=0.2, a_lin=1.0, v_ang=0.3, a_ang=1.5)
    for traj in (tr.circle_path(), mv):
        bp = traj.profile.breakpoints
        t = np.linspace(0.05, traj.duration - 0.05, 37)
        t = t[np.min(np.abs(t[:, None] - bp), axis=1) > 1e-3]
        v, i, tau = drives.trajectory_feedforward(model, traj, t, friction=False)
        q, qd, _ = traj.sample(t)
        m = model.motor
        di = (v - m.resistance * i - drives.back_emf(model, kin.strut_rates(model, q, qd))) / m.inductance
        h = 1e-4
        i_p = drives.trajectory_feedforward(model, traj, t + h, friction=False)[1]
        i_m = drives.trajectory_feedforward(model, traj, t - h, friction=False)[1]
        assert_allclose(di, (i_p - i_m) / (2 * h), atol=1e-5 * (1 + np.abs(di).max()))


def test_feedforward_shapes(model):
    c = tr.circle_path()
    v, i, tau = drives.trajectory_feedforward(model, c, np.linspace(0, 1, 12).reshape(3, 4), friction=False)
    assert v.shape == i.shape == tau.shape == (3, 4, 6)
    v1, i1, t1 = drives.trajectory_feedforward(model, c, 0.5, friction=False)
    assert v1.shape == (6,)
    assert_allclose(v1, drives.trajectory_feedforward(model, c, np.array([0.5]), friction=False)[0][0],
                    rtol=1e-12)


# ---------------------------------------------------------------------------
# forward dynamics
# ---------------------------------------------------------------------------

def test_forward_dynamics_inverts_inverse_dynamics(layout_model):
    q, qd, qdd = random_states(layout_model, 30, seed=12)
    tau = dyn.inverse_dynamics(layout_model, q, qd, qdd, friction=False, terms=False).motor_torques
    assert_allclose(plant.forward_dynamics(layout_model, q, qd, tau), qdd, atol=1e-9)          # batch
    for k in range(5):                                                                          # single
        assert_allclose(plant.forward_dynamics(layout_model, q[k], qd[k], tau[k]), qdd[k], atol=1e-9)
    assert_allclose(plant.forward_dynamics_cartesian(layout_model, q, qd, tau), qdd, atol=1e-9)


def test_forward_dynamics_with_friction_inverts_inverse_dynamics(model):
    q, qd, qdd = random_states(model, 3, seed=13)
    tau = dyn.inverse_dynamics(model, q, qd, qdd, friction=True, terms=False).motor_torques
    tau0 = dyn.inverse_dynamics(model, q, qd, qdd, friction=False, terms=False).motor_torques
    assert np.max(np.abs(tau - tau0)) > 1e-3                   # friction matters here
    assert_allclose(plant.forward_dynamics(model, q, qd, tau, friction=True), qdd, atol=1e-8)
    assert np.max(np.abs(plant.forward_dynamics(model, q, qd, tau, friction=False) - qdd)) > 1e-4


def test_rotor_energy_coefficient(model):
    d = model.drive
    assert_allclose(d.M_a / d.K_a, (2 * math.pi / d.screw_pitch) ** 2
                    * (d.screw_inertia + d.gear_ratio ** 2 * d.motor_inertia), rtol=1e-14)


def test_potential_energy_gradient_is_gravity_forces(layout_model):
    q = random_states(layout_model, 6, seed=14)[0]
    h = 1e-5
    dV = np.stack([(plant.potential_energy(layout_model, q + h * e) - plant.potential_energy(layout_model, q - h * e))
                   / (2 * h) for e in np.eye(6)], -1)
    G = dyn.gravity_forces(layout_model, q)
    assert_allclose(dV, G, atol=1e-6 * np.abs(G).max())


# ---------------------------------------------------------------------------
# plant step: validation, clamps, hold
# ---------------------------------------------------------------------------

def test_state_is_immutable_and_validated(model):
    s = plant.initial_state(model, model.home_pose)
    with pytest.raises(AttributeError):
        s.t = 1.0
    with pytest.raises(ValueError):
        s.q[0] = 1.0
    with pytest.raises(ValueError):
        plant.PlantState(0.0, np.zeros(5), np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError):
        plant.initial_state(model, model.home_pose, qd=[math.nan] * 6)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_voltage_is_rejected(model, bad):
    s = plant.initial_state(model, model.home_pose)
    v = np.zeros(6)
    v[3] = bad
    with pytest.raises(ValueError):
        plant.step(model, s, v, 1e-3)
    with pytest.raises(ValueError):
        plant.step(model, s, lambda t: v, 1e-3)
    with pytest.raises(ValueError):
        plant.step(model, s, np.zeros(5), 1e-3)
    with pytest.raises(ValueError):
        plant.step(model, s, np.zeros(6), 0.0)


def test_voltage_clamp_acts(model):
    s = plant.initial_state(model, model.home_pose)
    lim = model.motor.voltage_limit
    v_big = np.array([1e4, -1e4, 3e3, -3e3, 1e5, -1e5])
    a = plant.step(model, s, v_big, 1e-4)
    b = plant.step(model, s, np.sign(v_big) * lim, 1e-4)
    assert np.array_equal(a.i, b.i) and np.array_equal(a.qd, b.qd)
    c = plant.step(model, s, np.sign(v_big) * lim * 0.9, 1e-4)
    assert not np.array_equal(a.i, c.i)


def test_current_clamp_acts(model):
    s = plant.initial_state(model, model.home_pose)
    lim = model.motor.current_limit
    v = np.full(6, model.motor.voltage_limit) * np.array([1, -1, 1, -1, 1, -1])
    for _ in range(20):                     # 150 V / 1 Ω would drive 150 A within ~ 2 ms
        s = plant.step(model, s, v, 1e-4)
    assert np.all(np.abs(s.i) <= lim)
    assert_allclose(np.abs(s.i), lim, rtol=1e-12)


def test_hold_currents_keep_the_platform_still(model):
    """initial_state's default currents with v = R i hold the platform: q̈ = 0
    and di/dt = 0, so it stays put."""
    q0 = random_states(model, 1, seed=15)[0][0]
    s = plant.initial_state(model, q0)
    res = plant.simulate(model, s, model.motor.resistance * s.i, 1e-3, 100)
    assert np.max(np.abs(res.q - q0)) < 1e-12
    assert np.max(np.abs(res.qd)) < 1e-10


# ---------------------------------------------------------------------------
# energy
# ---------------------------------------------------------------------------

def _free_start(model):
    q0 = model.home_pose + np.array([0.02, -0.01, 0.03, 0.02, 0.01, -0.02])
    qd0 = np.array([0.01, 0.005, -0.008, 0.01, -0.005, 0.008])
    return q0, qd0


def test_energy_is_conserved_with_zero_voltage():
    """No gravity, no damping, v = 0, 10 s at dt = 1 ms: E(t) + ∫R|i|² = E(0)."""
    model = make_model(gravity=[0.0, 0.0, 0.0], motor=SLOW_MOTOR, **LOSSLESS)
    q0, qd0 = _free_start(model)
    s = plant.initial_state(model, q0, qd0, i=np.zeros(6))
    dt, n = 1e-3, 10000
    res = plant.simulate(model, s, np.zeros(6), dt, n)
    assert np.all(kin.reachable(model, res.q))
    E = energies(model, res)
    D = cumulative_simpson(model.motor.resistance * np.sum(res.i ** 2, 1), dt)
    even = slice(0, None, 2)
    assert 0.2 < D[-1] / E[0] < 0.9                       # a real exchange, not a trivial one
    drift = np.max(np.abs(E[even] + D[even] - E[0])) / E[0]
    assert drift < 1e-6, drift


def test_energy_balance_shipped_motor_strong_braking():
    """The shipped motor brakes a free motion within ~ 20 ms: all the kinetic
    energy ends in the resistors (dt = 0.1 ms, 0.1 s, both step modes)."""
    model = make_model(gravity=[0.0, 0.0, 0.0], **LOSSLESS)
    q0, qd0 = _free_start(model)
    s = plant.initial_state(model, q0, qd0, i=np.zeros(6))
    dt = 1e-4
    for mode in plant.STEP_MODES:
        res = plant.simulate(model, s, np.zeros(6), dt, 1000, mode=mode)
        E = energies(model, res)
        D = cumulative_simpson(model.motor.resistance * np.sum(res.i ** 2, 1), dt)
        assert E[-1] < 1e-6 * E[0]
        assert np.max(np.abs(E[::2] + D[::2] - E[0])) / E[0] < 1e-6


def test_energy_balance_with_gravity_and_holding_voltage():
    """Gravity on, constant holding voltages: E(t) + ∫R|i|² − ∫vᵀi = E(0), the
    potential energy (platform and both strut parts) included."""
    model = make_model(motor=SLOW_MOTOR, **LOSSLESS)
    q0, qd0 = _free_start(model)
    i_hold = plant.initial_state(model, q0).i
    v = model.motor.resistance * i_hold
    s = plant.initial_state(model, q0, qd0, i=i_hold)
    dt, n = 1e-3, 2000
    res = plant.simulate(model, s, v, dt, n)
    assert np.all(kin.reachable(model, res.q))
    E = energies(model, res)
    p_in = res.i @ v
    D = cumulative_simpson(model.motor.resistance * np.sum(res.i ** 2, 1) - p_in, dt)
    scale = np.sum(np.abs(p_in)) * dt                      # energy that flowed in
    V = plant.potential_energy(model, res.q)
    assert np.ptp(V) > 1.0                                 # the potential energy does change
    assert np.max(np.abs(E[::2] + D[::2] - E[0])) / scale < 1e-6


def test_plant_power_matches_energy_rate():
    """plant_power's balance vᵀi − R|i|² − (V_a/K_a)|l̇|² is dE/dt (with damping)."""
    model = make_model(friction={'coefficient': 0.0})
    q, qd, _ = random_states(model, 1, seed=16)
    s = plant.initial_state(model, q[0], qd[0] * 0.1, i=np.linspace(-2, 2, 6))
    v = np.array([5.0, -3.0, 2.0, 0.5, -1.0, 4.0])
    dt = 1e-6
    a = plant.step(model, s, v, dt, mode='exact')
    b = plant.step(model, a, v, dt, mode='exact')
    dE = (plant.plant_energy(model, b).total - plant.plant_energy(model, s).total) / (2 * dt)
    p_in, p_r, p_d = plant.plant_power(model, a, v)
    assert p_d > 0
    assert_allclose(dE, p_in - p_r - p_d, rtol=1e-6, atol=1e-6 * (abs(p_in) + p_r + p_d))


# ---------------------------------------------------------------------------
# feedforward reproduces the trajectory
# ---------------------------------------------------------------------------

def _replay(model, traj, t0, T, dt, mode):
    """Feed the plant the feedforward voltages of traj at every RK4 stage time
    from the trajectory's state (and current) at t0; return the max errors of
    q̇ and i over [t0, t0 + T]."""
    n = int(round(T / dt))
    tk = t0 + dt * np.arange(n)
    v = drives.trajectory_feedforward(model, traj, np.stack((tk, tk + dt / 2, tk + dt), 1), friction=False)[0]
    q, qd, _ = traj.sample(t0)
    i0 = drives.trajectory_feedforward(model, traj, t0, friction=False)[1]
    res = plant.simulate(model, plant.PlantState(t0, q, qd, i0), v, dt, n, mode=mode)
    qr, qdr, _ = traj.sample(res.t)
    ir = drives.trajectory_feedforward(model, traj, res.t, friction=False)[1]
    return (np.max(np.abs(res.q - qr)), np.max(np.abs(res.qd - qdr)), np.max(np.abs(res.i - ir)),
            np.max(np.abs(v)))


@pytest.mark.parametrize('mode', plant.STEP_MODES)
def test_feedforward_drives_the_plant_along_the_circle(model, mode):
    """Constant-speed part of the §9.1 circle (smooth input): the error of RK4
    falls ~16× per halving of dt (fourth order); asserted > 8×."""
    c = tr.circle_path()
    t0, T = 1.0, 0.2
    e1 = _replay(model, c, t0, T, 2e-3, mode)
    e2 = _replay(model, c, t0, T, 1e-3, mode)
    assert e1[0] < 1e-10 and e2[0] < 1e-11                 # position [m]
    assert e1[3] < model.motor.voltage_limit               # feasible feedforward
    assert e2[1] < e1[1] / 8, (e1, e2)                     # q̇
    assert e2[2] < e1[2] / 8, (e1, e2)                     # i


def test_fast_and_exact_modes_agree(model):
    """The defect-corrected 'fast' step stays within a tiny fraction of RK4's
    own error of the 'exact' step, over a vigorous run."""
    q0 = random_states(model, 1, seed=17)[0][0]
    s = plant.initial_state(model, q0, np.array([0.05, -0.03, 0.04, 0.05, -0.04, 0.03]))
    rng = np.random.default_rng(18)
    v0 = model.motor.resistance * s.i + drives.back_emf(model, kin.strut_rates(model, s.q, s.qd))
    v = v0 + rng.uniform(-5, 5, (200, 6))
    a = plant.simulate(model, s, v, 1e-3, 200, mode='fast')
    b = plant.simulate(model, s, v, 1e-3, 200, mode='exact')
    ref = plant.simulate(model, s, np.repeat(v, 2, axis=0), 5e-4, 400, mode='exact')
    assert np.max(np.abs(b.i)) < 0.5 * model.motor.current_limit          # no clipping here
    for k in ('q', 'qd', 'i'):
        x_fast, x_exact, x_ref = getattr(a, k), getattr(b, k), getattr(ref, k)[::2]
        err_rk4 = np.max(np.abs(x_exact - x_ref))           # RK4's own error at dt = 1 ms
        diff = np.max(np.abs(x_fast - x_exact))
        assert diff < 0.1 * err_rk4, (k, diff, err_rk4)


# ---------------------------------------------------------------------------
# the fast plant: FrozenPlant (coefficients frozen per window, exact LTI steps)
# ---------------------------------------------------------------------------

def test_gravity_closed_form_is_newton_euler(layout_model):
    """FrozenPlant's closed-form G(q) = ∂V_g/∂q equals the Newton-Euler G of (76)."""
    q = random_states(layout_model, 8, seed=20)[0]
    for g in (layout_model.gravity, np.array([0.3, -9.0, 1.2])):
        for k in range(len(q)):
            G = plant._gravity_forces_single(layout_model, q[k].tolist(), tuple(g))
            assert_allclose(G, dyn.gravity_forces(layout_model, q[k], gravity=g),
                            rtol=1e-12, atol=1e-12 * np.abs(G).max())


def test_expm_matches_a_long_series():
    """The degree-8 Taylor/squaring exponential against a 30-term series on
    Z/2¹⁰ squared back, for normal-ish and strongly non-normal matrices."""
    rng = np.random.default_rng(21)

    def reference(Z):
        X = Z / 2.0 ** 10
        E, T = np.eye(len(Z)), np.eye(len(Z))
        for k in range(1, 30):
            T = T @ X / k
            E = E + T
        for _ in range(10):
            E = E @ E
        return E

    for Z in (rng.normal(size=(25, 25)) * 0.05, rng.normal(size=(25, 25)) * 0.5,
              np.triu(rng.normal(size=(18, 18)) * 30.0, 1) - 0.4 * np.eye(18)):
        E = reference(Z)
        assert np.max(np.abs(_linalg.expm(Z) - E)) < 1e-12 * np.max(np.abs(E))


def _vigorous(model):
    """A hard open-loop run: ±5 V random steps every ms about the holding voltage."""
    q0 = random_states(model, 1, seed=17)[0][0]
    s = plant.initial_state(model, q0, np.array([0.05, -0.03, 0.04, 0.05, -0.04, 0.03]))
    rng = np.random.default_rng(18)
    v0 = model.motor.resistance * s.i + drives.back_emf(model, kin.strut_rates(model, s.q, s.qd))
    return s, v0 + rng.uniform(-5, 5, (200, 6))


def test_frozen_plant_vigorous_run_within_rk4_error(model):
    """Random voltage steps (q̈ jumps every ms, 10 mm in 0.2 s): against RK4 at
    dt/4 the frozen plant at dt = 1 ms is about as accurate as RK4 itself at
    1 ms (measured 3.5e-8 m vs 3.2e-8 m in q); asserted within 2× of RK4's
    own error and absolutely: q < 1e-7 m over 0.2 s, i.e. < 0.5 nm per
    control period against the 10 nm encoder quantum."""
    s, v = _vigorous(model)
    fr = plant.simulate(model, s, v, 1e-3, 200, mode='frozen')
    ex = plant.simulate(model, s, v, 1e-3, 200, mode='exact')
    ref = plant.simulate(model, s, np.repeat(v, 4, axis=0), 2.5e-4, 800, mode='exact')
    assert np.max(np.abs(ref.i)) < 0.5 * model.motor.current_limit          # no clipping here
    assert np.ptp(ref.q, 0).max() > 5e-3                                     # it does move
    for k, bound in (('q', 1e-7), ('qd', 2e-5), ('i', 3e-3)):
        err_fr = np.max(np.abs(getattr(fr, k) - getattr(ref, k)[::4]))
        err_rk4 = np.max(np.abs(getattr(ex, k) - getattr(ref, k)[::4]))
        assert err_fr < bound, (k, err_fr)
        assert err_fr < 2.0 * err_rk4, (k, err_fr, err_rk4)


def test_frozen_plant_replays_the_circle_start(model):
    """Feedforward of the §9.1 circle over its first 0.5 s (start and end of
    the acceleration: q̈ jumps twice), held per step at mid-step as the node
    does, against RK4 at dt/4 with the same held voltages.  Bounds (measured
    ×~3): q < 2e-8 m, its error changes by < 5e-9 m per 1 ms step (the
    encoder quantum is 1e-8 m), q̇ < 1e-5 m/s, i < 1e-2 A (a ripple within
    each window from the frozen back-emf Jacobian, ~6e-4 of the current)."""
    c = tr.circle_path()
    dt, n = 1e-3, 500
    tk = dt * np.arange(n)
    v = drives.trajectory_feedforward(model, c, tk + dt / 2, friction=False)[0]
    q, qd, _ = c.sample(0.0)
    s = plant.PlantState(0.0, q, qd, drives.trajectory_feedforward(model, c, 0.0, friction=False)[1])
    fr = plant.simulate(model, s, v, dt, n, mode='frozen')
    ref = plant.simulate(model, s, np.repeat(v, 4, axis=0), dt / 4, 4 * n, mode='exact')
    e = np.max(np.abs(fr.q - ref.q[::4]), 1)
    assert np.max(np.abs(ref.q - c.sample(ref.t)[0])) < 5e-5                 # it follows the circle
    assert e.max() < 2e-8 and np.abs(np.diff(e)).max() < 5e-9, (e.max(), np.abs(np.diff(e)).max())
    assert np.max(np.abs(fr.qd - ref.qd[::4])) < 1e-5
    assert np.max(np.abs(fr.i - ref.i[::4])) < 1e-2
    # q̈ and the actuator force (82) from the window's model, against forward dynamics
    # (measured 2e-3 m/s² and 1.3e-4 of F; bounds ×~3)
    fp = plant.FrozenPlant(model, s, dt)
    d, Kt = model.drive, model.motor.torque_constant
    for k in range(60):
        st = fp.step(v[k])
        qdd = plant.forward_dynamics(model, st.q, st.qd, Kt * st.i)
        F = (Kt * st.i - d.M_a * kin.strut_accelerations(model, st.q, st.qd, qdd)
             - d.V_a * kin.strut_rates(model, st.q, st.qd)) / d.K_a
        assert np.max(np.abs(fp.acceleration() - qdd)) < 6e-3
        assert np.max(np.abs(fp.actuator_forces() - F)) < 5e-4 * np.max(np.abs(F))


def test_frozen_plant_energy_is_conserved_with_zero_voltage():
    """As test_energy_is_conserved_with_zero_voltage (10 s at 1 ms, lossless,
    no gravity): the same 1e-6 bound on E(t) + ∫R|i|² − E(0) (measured 2.7e-7;
    RK4 1.4e-9): freezing the coefficients does not make energy appear."""
    model = make_model(gravity=[0.0, 0.0, 0.0], motor=SLOW_MOTOR, **LOSSLESS)
    q0, qd0 = _free_start(model)
    s = plant.initial_state(model, q0, qd0, i=np.zeros(6))
    dt, n = 1e-3, 10000
    res = plant.simulate(model, s, np.zeros(6), dt, n, mode='frozen')
    E = energies(model, res)
    D = cumulative_simpson(model.motor.resistance * np.sum(res.i ** 2, 1), dt)
    assert 0.2 < D[-1] / E[0] < 0.9
    assert np.max(np.abs(E[::2] + D[::2] - E[0])) / E[0] < 1e-6


def test_frozen_plant_limits_and_validation(model):
    """Voltage rail, current limit, hold and bad input exactly as plant.step."""
    s = plant.initial_state(model, model.home_pose)
    lim_v, lim_i = model.motor.voltage_limit, model.motor.current_limit
    v_big = np.array([1e4, -1e4, 3e3, -3e3, 1e5, -1e5])
    a = plant.FrozenPlant(model, s, 1e-4).step(v_big)
    b = plant.FrozenPlant(model, s, 1e-4).step(np.sign(v_big) * lim_v)
    c = plant.FrozenPlant(model, s, 1e-4).step(np.sign(v_big) * lim_v * 0.9)
    assert np.array_equal(a.i, b.i) and np.array_equal(a.qd, b.qd) and not np.array_equal(a.i, c.i)
    fp = plant.FrozenPlant(model, s, 1e-4)
    v = np.full(6, lim_v) * np.array([1, -1, 1, -1, 1, -1])
    for _ in range(20):
        st = fp.step(v)
    assert np.all(np.abs(st.i) <= lim_i)
    assert_allclose(np.abs(st.i), lim_i, rtol=1e-12)
    ex = s
    for _ in range(20):
        ex = plant.step(model, ex, v, 1e-4, mode='exact')
    assert np.array_equal(np.sign(ex.i), np.sign(st.i))
    # the three input forms agree; constant (3, 6) and callables are the (6,) hold
    v1 = model.motor.resistance * s.i
    x = [plant.FrozenPlant(model, s, 1e-3).step(u) for u in (v1, np.stack([v1] * 3), lambda t: v1)]
    assert np.array_equal(x[0].q, x[1].q) and np.array_equal(x[0].q, x[2].q)
    # hold: q̈ = 0, di/dt = 0
    q0 = random_states(model, 1, seed=15)[0][0]
    s0 = plant.initial_state(model, q0)
    res = plant.simulate(model, s0, model.motor.resistance * s0.i, 1e-3, 100, mode='frozen')
    assert np.max(np.abs(res.q - q0)) < 1e-12 and np.max(np.abs(res.qd)) < 1e-10
    assert res.final.t == pytest.approx(0.1)
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError):
            plant.FrozenPlant(model, s, 1e-3).step(np.full(6, bad))
    with pytest.raises(ValueError):
        plant.FrozenPlant(model, s, 1e-3).step(np.zeros(5))
    with pytest.raises(ValueError):
        plant.FrozenPlant(model, s, 0.0)
    with pytest.raises(ValueError):
        plant.simulate(model, s, np.zeros(6), 1e-3, 2, friction=True, mode='frozen')
