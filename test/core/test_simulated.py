"""The simulated machine behind plant_node (hexapod_control.simulated), no process:
encoders, substeps, brakes and the drive watchdog, the actuator-force output."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import brakes as br
from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control import plant
from hexapod_control import simulated as sim

from _helpers import random_states


def _hold_voltage(model, m):
    """The voltages that hold the machine at rest where it stands (v = R i_hold)."""
    return model.motor.resistance * m.state.i


# ---------------------------------------------------------------------------
# encoders
# ---------------------------------------------------------------------------

def test_encoder_quantises_to_its_resolution():
    rng = np.random.default_rng(3)
    l = 3.0 + rng.uniform(-0.5, 0.5, (1000, 6))
    ld = rng.uniform(-0.2, 0.2, (1000, 6))
    res = 1e-6
    lm, ldm = sim.Encoder(resolution=res).measure(l, ld)
    k = lm / res
    assert_allclose(k, np.round(k), rtol=0, atol=1e-6)                   # whole quanta
    assert np.max(np.abs(lm - l)) <= 0.5 * res * (1 + 1e-9)               # the nearest one
    assert np.max(np.abs(lm - l)) > 0.45 * res                            # and it does round
    assert np.array_equal(ldm, ld)                                        # rates untouched
    lm0, _ = sim.Encoder(resolution=0.0).measure(l, ld)                   # ideal
    assert np.array_equal(lm0, l)


def test_encoder_noise_statistics_and_seed():
    n, sigma, sigma_v = 20000, 2e-6, 1e-4
    l, ld = np.full((n, 6), 3.0), np.zeros((n, 6))
    lm, ldm = sim.Encoder(0.0, sigma, sigma_v, seed=7).measure(l, ld)
    for e, s in ((lm - l, sigma), (ldm - ld, sigma_v)):
        assert np.all(np.abs(e.mean(0)) < 5 * s / np.sqrt(n))           # unbiased
        assert_allclose(e.std(0), s, rtol=0.05)
        assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.05           # independent struts
    assert abs(np.corrcoef((lm - l)[:, 0], ldm[:, 0])[0, 1]) < 0.05      # position vs rate
    # reproducible with the seed, different with another
    again = sim.Encoder(0.0, sigma, sigma_v, seed=7).measure(l, ld)
    other = sim.Encoder(0.0, sigma, sigma_v, seed=8).measure(l, ld)
    assert np.array_equal(again[0], lm) and np.array_equal(again[1], ldm)
    assert not np.array_equal(other[0], lm)


def test_encoder_draws_position_then_rate_from_one_generator():
    """Reading by reading, the stream of default_rng(seed): six position draws,
    then six rate draws (the order plant_node's runs are reproducible with)."""
    enc = sim.Encoder(0.0, 1e-6, 1e-3, seed=11)
    rng = np.random.default_rng(11)
    l, ld = np.full(6, 3.0), np.full(6, 0.1)
    for _ in range(3):
        lm, ldm = enc.measure(l, ld)
        assert np.array_equal(lm, l + rng.normal(0.0, 1e-6, 6))
        assert np.array_equal(ldm, ld + rng.normal(0.0, 1e-3, 6))
    # the noise is added before the rounding: the reading is still on the grid
    lm, _ = sim.Encoder(1e-8, 1e-6, seed=1).measure(l, ld)
    assert_allclose(lm / 1e-8, np.round(lm / 1e-8), rtol=0, atol=1e-4)
    assert np.max(np.abs(lm - l)) > 1e-8


# ---------------------------------------------------------------------------
# the control period: substeps
# ---------------------------------------------------------------------------

def test_substeps_of_a_period():
    assert sim.substeps(1e-3, 1e-3) == 1
    assert sim.substeps(1e-3, 2.5e-4) == 4
    assert sim.substeps(0.01, 1e-4) == 100
    for period, step in ((1e-3, 3e-4), (1e-4, 1e-3)):
        with pytest.raises(ValueError, match='whole multiple'):
            sim.substeps(period, step)


@pytest.mark.parametrize('integrator', sim.INTEGRATORS)
def test_substeps_equal_repeated_single_steps(model, integrator):
    """One period of n substeps is n steps of the integrator, bit for bit, and
    n one-substep periods of the machine."""
    q0 = model.home_pose + np.array([0.01, -0.02, 0.015, 0.02, -0.01, 0.01])
    dt, n = 2.5e-4, 4
    m = sim.SimulatedMachine(model, q0, dt, n, integrator, hold_at_start=False)
    m1 = sim.SimulatedMachine(model, q0, dt, 1, integrator, hold_at_start=False)
    s0 = m.state
    ref = plant.FrozenPlant(model, s0, dt) if integrator == 'frozen' else None
    s = s0
    rng = np.random.default_rng(5)
    for k in range(6):                                    # 6 ms: across frozen windows
        v = model.motor.resistance * s0.i + rng.uniform(-20, 20, 6)
        m.step(v)
        for _ in range(n):
            s = ref.step(v) if ref is not None else plant.step(model, s, v, dt)
            m1.step(v)
        for a in ('t', 'q', 'qd', 'i'):
            assert np.array_equal(getattr(m.state, a), getattr(s, a)), (k, a)
            assert np.array_equal(getattr(m1.state, a), getattr(s, a)), (k, a)
    assert m.steps == 6 and m1.steps == 6 * n
    assert np.max(np.abs(m.state.q - q0)) > 1e-6          # it did move


def test_friction_uses_rk4(model):
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, 1, 'frozen', friction=True)
    assert model.friction.enabled and m.friction and m.integrator == 'rk4' and m.fast is None
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, 1, 'frozen', friction=False)
    assert not m.friction and m.integrator == 'frozen' and m.fast is not None
    for bad in (dict(integrator='euler'), dict(effort='torque'), dict(n_substeps=0)):
        with pytest.raises(ValueError):
            sim.SimulatedMachine(model, model.home_pose, 1e-3, **bad)


# ---------------------------------------------------------------------------
# brakes and the drive watchdog
# ---------------------------------------------------------------------------

def test_braked_machine_does_not_move(model):
    q0 = model.home_pose + np.array([0.02, 0.0, -0.01, 0.0, 0.01, 0.0])
    m = sim.SimulatedMachine(model, q0, 1e-3, 2, hold_at_start=True)
    start = m.state
    assert m.braked and m.brakes.reason == br.STARTUP
    for v in (np.zeros(6), np.full(6, 40.0), -np.full(6, 40.0)):
        assert m.step(v) is start
    assert m.steps == 0 and m.state is start
    # the zero voltage of a stopped controller releases nothing
    cmd = m.command(np.zeros(6))
    assert m.braked and cmd.released == '' and not cmd.clamped and m.commands == 1
    # a command that holds the weight does, from the holding currents
    v = _hold_voltage(model, m)
    assert m.command(v).released == br.STARTUP and not m.braked
    for _ in range(20):
        m.step(v)
    assert m.steps == 20
    assert_allclose(m.state.q, q0, atol=1e-10)             # held, and now it is the drives
    # moving, then drive_enable false: standing where it is, at rest
    for _ in range(5):
        m.step(v + 10.0)
    moved = m.state
    assert np.max(np.abs(moved.qd)) > 1e-4
    assert m.drive_enable(False) == 'engaged' and m.brakes.reason == br.DRIVE_DISABLED
    assert m.drive_enable(False) is None
    assert np.array_equal(m.state.q, moved.q) and np.array_equal(m.state.qd, np.zeros(6))
    stood = m.state
    m.step(v + 10.0)
    assert m.state is stood and m.steps == 25
    # latched: a command that takes the weight without the re-enable releases nothing ...
    v2 = _hold_voltage(model, m)
    assert m.command(v2).released == '' and m.braked
    assert m.drive_enable(True) is None and m.brakes.enabled_since_stop
    assert m.command(np.zeros(6)).released == '' and m.braked          # ... nor zero voltage
    assert m.command(v2).released == br.DRIVE_DISABLED and not m.braked
    assert np.array_equal(m.state.q, stood.q)


def test_clamp_at_the_rail(model):
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, hold_at_start=False)
    lim = model.motor.voltage_limit
    v = np.array([2 * lim, -3 * lim, 0.5 * lim, 0.0, -lim, lim])
    cmd = m.command(v)
    assert cmd.clamped and m.clamped == 1
    assert np.array_equal(cmd.v, np.clip(v, -lim, lim)) and np.array_equal(m.v, cmd.v)
    assert not m.command(np.clip(v, -lim, lim)).clamped and m.clamped == 1 and m.commands == 2


def test_watchdog_stop_engages_the_brakes_once(model):
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, hold_at_start=False,
                             brake_on_timeout=True)
    m.command(_hold_voltage(model, m))
    assert m.tick(False) is None and m.repeated == 0
    assert m.tick(False) is None and m.repeated == 1             # no fresh command this period
    m.step(m.v + 5.0)
    assert m.tick(True) == 'engaged' and m.braked and m.brakes.reason == br.COMMAND_TIMEOUT
    assert np.array_equal(m.state.qd, np.zeros(6))                # at rest where it stood
    assert m.tick(True) is None and m.braked and not m.coasting
    assert m.brakes.stops == 1
    m.drive_enable(True)
    assert m.command(_hold_voltage(model, m)).released == br.COMMAND_TIMEOUT


def test_watchdog_coast_holds_zero_voltage(model):
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, hold_at_start=False,
                             brake_on_timeout=False, coasting=True)
    assert m.tick(True) is None and m.coasting                    # coasting from the start
    m.command(_hold_voltage(model, m))
    assert not m.coasting
    assert m.tick(True) == 'coasting' and m.coasting and np.array_equal(m.v, np.zeros(6))
    assert m.tick(True) is None and not m.braked
    m.step(m.v)
    assert m.state.qd[1] < 0                                     # it sinks under gravity (Y up)
    # standing at start-up, the watchdog neither coasts nor counts
    h = sim.SimulatedMachine(model, model.home_pose, 1e-3, hold_at_start=True,
                             brake_on_timeout=False)
    assert h.tick(True) is None and h.braked and not h.coasting and h.repeated == 0


# ---------------------------------------------------------------------------
# the force output
# ---------------------------------------------------------------------------

def test_actuator_forces_are_the_newton_euler_strut_forces(model):
    """(82) solved for F with the plant's forward dynamics = the drive force fᵢ
    (70) of the Newton-Euler inverse dynamics at the acceleration the plant
    has; batched."""
    q, qd, _ = random_states(model, 8, seed=21, vmax=0.2)
    rng = np.random.default_rng(22)
    i = rng.uniform(-5.0, 5.0, (8, 6))
    F = plant.actuator_forces(model, q, qd, i)
    qdd = plant.forward_dynamics(model, q, qd, model.motor.torque_constant * i)
    r = dyn.inverse_dynamics(model, q, qd, qdd, friction=False)
    assert_allclose(F, r.strut_forces, rtol=1e-9, atol=1e-9 * np.max(np.abs(F)))
    assert_allclose(plant.actuator_forces(model, q[3], qd[3], i[3]), F[3], rtol=1e-12, atol=1e-9)
    # with the joint friction (the rk4 plant's): the same balance, friction included
    Ff = plant.actuator_forces(model, q[3], qd[3], i[3], friction=True)
    qdd_f = plant.forward_dynamics(model, q[3], qd[3], model.motor.torque_constant * i[3],
                                   friction=True)
    rf = dyn.inverse_dynamics(model, q[3], qd[3], qdd_f, friction=True)
    assert_allclose(Ff, rf.strut_forces, rtol=1e-7, atol=1e-7 * np.max(np.abs(Ff)))
    assert np.max(np.abs(Ff - F[3])) > 1e-3                             # friction does act


def test_at_rest_the_actuator_forces_hold_the_platform_against_gravity(model):
    """Holding currents at rest: the actuator forces balance gravity by virtual
    work, Fᵀδl = δV_g, i.e. J⁻ᵀF = ∂V_g/∂q — here the numerical gradient of
    ``plant.potential_energy`` (positions of the COMs only, no dynamics); and
    F = K_t i / K_a (no strut motion)."""
    q = random_states(model, 1, seed=31)[0][0]
    m = sim.SimulatedMachine(model, q, 1e-3, 1, 'rk4', effort='actuator')
    F = m.actuator_force()
    h = 1e-6
    E = np.eye(6) * h
    grad = np.array([(plant.potential_energy(model, q + e) - plant.potential_energy(model, q - e))
                     / (2 * h) for e in E])
    Ji = kin.inverse_jacobian(model, q)
    assert_allclose(Ji.T @ F, grad, rtol=1e-6, atol=1e-6 * np.max(np.abs(grad)))
    assert_allclose(F, model.motor.torque_constant * m.state.i / model.drive.K_a, rtol=1e-9)
    assert np.min(np.abs(F)) > 10.0                                   # they carry weight
    motor = sim.SimulatedMachine(model, q, 1e-3, 1, 'rk4', effort='motor')
    assert_allclose(motor.actuator_force(), F, rtol=1e-9)             # at rest the same


def test_frozen_window_force_is_close_to_the_exact_one(model):
    q0 = model.home_pose + np.array([0.01, 0.01, -0.02, 0.0, 0.02, -0.01])
    m = sim.SimulatedMachine(model, q0, 1e-3, 1, 'frozen', hold_at_start=False)
    v = _hold_voltage(model, m) + np.array([15.0, -10.0, 5.0, 0.0, -5.0, 10.0])
    for _ in range(10):
        m.step(v)
    s = m.state
    exact = plant.actuator_forces(model, s.q, s.qd, s.i)
    assert_allclose(m.actuator_force(), exact, rtol=1e-3, atol=1e-3 * np.max(np.abs(exact)))


def test_feedback_is_the_encoders_reading_of_the_state(model):
    q0 = model.home_pose + np.array([0.0, 0.01, 0.0, 0.01, 0.0, 0.0])
    enc = dict(resolution=1e-8, noise=1e-7, velocity_noise=1e-4, seed=4)
    m = sim.SimulatedMachine(model, q0, 1e-3, 1, 'rk4', encoder=sim.Encoder(**enc),
                             hold_at_start=False)
    m.step(_hold_voltage(model, m) + 5.0)
    l, ld, f = m.feedback()
    s = m.state
    lt = kin.strut_lengths(model, s.q)
    ldt = kin.inverse_jacobian(model, s.q) @ s.qd
    want = sim.Encoder(**enc).measure(lt, ldt)
    assert np.array_equal(l, want[0]) and np.array_equal(ld, want[1])
    assert np.array_equal(f, plant.actuator_forces(model, s.q, s.qd, s.i))
