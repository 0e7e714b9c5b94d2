"""The servo law (control.py): PD+I on the strut error and the DC-motor voltage (82), (94)-(96)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from hexapod_control import control


GAINS = (1.7e7, 3.4e4, 3.4e8, 2000.0)       # the shipped defaults' size: kp, kd, ki, integral_limit
T = 0.001


def _inputs(rng, n, scale=1.0):
    """n steps of (ff, l_set, ld_set, l, ld), each (n, 4, 6): four independent loops."""
    sh = (n, 4, 6)
    l = 3.0 + 0.1 * rng.standard_normal(sh)
    return (2000.0 * rng.standard_normal(sh),                 # ff [N]
            l + scale * 2e-5 * rng.standard_normal(sh),       # l_set: errors of ~20 µm
            0.2 * rng.standard_normal(sh),                    # ld_set [m/s]
            l,
            0.2 * rng.standard_normal(sh))


@pytest.mark.parametrize('induct', [True, False])
def test_joint_servo_equals_the_vectorised_law(model, induct):
    """JointServo (floats, stateful) and servo_voltages (numpy over a batch of
    loops, state passed in and out) step four loops alike for 300 cycles,
    through saturation of the rail and of the integrator, and a reset."""
    rng = np.random.default_rng(3)
    ff, ls, lds, l, ld = _inputs(rng, 300, scale=30.0)     # errors up to ~2 mm: rail and windup
    servos = [control.JointServo(model, *GAINS, T, induct) for _ in range(4)]
    integral, i_prev = np.zeros((4, 6)), None
    clamps = 0
    for k in range(300):
        if k == 150:
            for s in servos:
                s.reset()
            integral, i_prev = np.zeros((4, 6)), None
        v, integral, i_prev = control.servo_voltages(model, GAINS, T, ff[k], ls[k], lds[k], l[k],
                                                     ld[k], integral, i_prev, induct)
        for j, s in enumerate(servos):
            vj, clamped = s.step(ff[k, j], ls[k, j], lds[k, j], l[k, j], ld[k, j])
            assert_array_equal(vj, v[j])
            assert_array_equal(s.integral, integral[j])
            assert clamped == bool(np.any(np.abs(v[j]) == model.motor.voltage_limit))
            clamps += clamped
    lim = GAINS[3] / GAINS[2]
    assert 0 < clamps < 1200 and np.any(np.abs(integral) == lim)    # both saturations were crossed


def test_servo_law_by_hand(model):
    """Constant error e on a strut at rest: the integral grows by e·T per cycle
    up to integral_limit / Ki, and v = R K_a (f_ff + Kp e + Ki ∫e) / K_t
    (no back-emf at l̇_set = 0, no L di/dt at constant current); the first
    cycle after a change of f_ff adds L Δi / T."""
    mo, K_a = model.motor, model.drive.K_a
    kp, kd, ki, ilim = GAINS
    s = control.JointServo(model, *GAINS, T)
    e = np.array([1e-6, -1e-6, 2e-6, 0.0, 5e-6, -3e-6])
    z, l = np.zeros(6), np.full(6, 3.0)
    f = np.full(6, 400.0)
    e = (l + e) - l                          # the error as the law sees it (rounded at 3 m)
    for n in range(1, 6):
        v, _ = s.step(f, l + e, z, l, z)
    integ = 5 * e * T
    i = K_a * (f + kp * e + ki * integ) / mo.torque_constant
    assert_allclose(s.integral, integ, rtol=1e-12)
    assert_allclose(v, mo.resistance * i + mo.inductance * (ki * e * T) * K_a / mo.torque_constant / T,
                    rtol=1e-9)              # the current still ramps by Ki e T per cycle
    v2, _ = s.step(f + 100.0, l + e, z, l, z)
    i2 = K_a * (f + 100.0 + kp * e + ki * 6 * e * T) / mo.torque_constant
    assert_allclose(v2, mo.resistance * i2 + mo.inductance * (i2 - i) / T, rtol=1e-9)
    # the integrator's bound: Ki ∫e never beyond integral_limit
    for _ in range(2000):
        s.step(f, l + 1e-3, z, l, z)
    assert_allclose(s.integral_force(), np.full(6, ilim), rtol=1e-12)
    # back-emf of the setpoint rate, none of the measured one
    s.reset()
    v3, _ = s.step(z, l, np.full(6, 0.1), l, np.full(6, 0.1))
    assert_allclose(v3, mo.back_emf_constant * model.drive.motor_rate_per_strut_rate * 0.1,
                    rtol=1e-12)


def test_non_finite_voltage_raises_and_keeps_the_state(model):
    s = control.JointServo(model, *GAINS, T)
    z, l = np.zeros(6), np.full(6, 3.0)
    s.step(np.full(6, 100.0), l + 1e-5, z, l, z)
    before = (list(s.integral), list(s.i_prev))
    ff = np.full(6, 100.0)
    ff[2] = np.nan                           # e.g. a singular pose's inverse dynamics
    with pytest.raises(FloatingPointError, match='strut_3'):
        s.step(ff, l + 1e-5, z, l, z)
    assert (s.integral, s.i_prev) == before
    v, _ = s.step(np.full(6, 100.0), l + 1e-5, z, l, z)
    assert np.all(np.isfinite(v))
