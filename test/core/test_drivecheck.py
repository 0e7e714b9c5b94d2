"""The drive-aware check of a planned trajectory (drivecheck, issue 13 §4)."""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from _helpers import make_model, random_poses
from hexapod_control import control
from hexapod_control import drivecheck as dc
from hexapod_control import drives
from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control import trajectory as tr

DT = 1e-3
OFFSET = 0.37e-3            # sample phase: no sample on a profile corner
GOAL = np.array([0.2, 0.1, -0.15, 0.1, 0.1, -0.1])   # a move from home with all six axes


def move(model, scale=1.0, v=0.6, a=8.0, w=2.0, al=20.0):
    """The LinearMove from home by GOAL, its timing stretched by ``scale``."""
    return tr.LinearMove(model.home_pose, model.home_pose + GOAL, v / scale, a / scale ** 2,
                         w / scale, al / scale ** 2)


def circle(scale=1.0, feed=0.5, accel=6.0):
    return tr.circle_path(feed=feed / scale, accel=accel / scale ** 2, turns=0.3)


def samples(traj, t):
    q, qd, qdd = traj.sample(t)
    return q, qd, qdd, traj.jerk(t)


def times(traj, scale=1.0):
    """Sample times of the (unstretched) traj, mapped onto it stretched by scale."""
    return scale * (np.arange(0.0, traj.duration, DT) + OFFSET)


def peak_fraction(model, rep, rows=slice(None)):
    """Largest fraction of its limit that any |i| or |v| of rep[rows] uses."""
    return max(np.max(np.abs(rep.current[rows])) / model.motor.current_limit,
               np.max(np.abs(rep.voltage[rows])) / model.motor.voltage_limit)


# ---------------------------------------------------------------------------
# drive_report: the feedforward's currents and voltages
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('friction', [False, True])
def test_report_is_what_the_servo_loop_commands(model, friction):
    """feedforward_node's chain at zero following error: inverse dynamics ->
    ff = τ_m/K_a -> JointServo (di/dt over one period) gives the same i and v.
    """
    traj = move(model, scale=2.5)
    t = np.arange(0.0, traj.duration, DT) + OFFSET
    q, qd, qdd, _ = samples(traj, t)
    rep = dc.drive_report(model, q, qd, qdd, friction=friction, dt=DT)
    assert rep.within(1.0)                                      # no rail clamping below
    servo = control.JointServo(model, 1e6, 1e3, 1e5, 100.0, DT)
    v_node, i_node = [], []
    for k in range(len(t)):
        res = dyn.inverse_dynamics(model, q[k], qd[k], qdd[k], friction=friction, terms=False)
        ff = res.motor_torques / model.drive.K_a
        l = kin.strut_lengths(model, q[k])
        v, clamped = servo.step(ff, l, res.ld, l, res.ld)
        assert not clamped
        v_node.append(v)
        i_node.append(servo.i_prev)
    assert_allclose(rep.voltage, v_node, rtol=1e-9, atol=1e-9)
    assert_allclose(rep.current, i_node, rtol=1e-9, atol=1e-12)
    if friction:                                                # the friction term is in there
        plain = dc.drive_report(model, q, qd, qdd, friction=False, dt=DT)
        assert np.max(np.abs(plain.current - rep.current)) > 1e-4


def test_report_by_hand_from_the_strut_forces(model):
    """Strut forces, l̇, l̈ of the inverse dynamics -> (82)-(85), (94)-(96) written
    out from the machine file's raw drive and motor data.
    """
    traj = circle(scale=1.2)
    t = np.arange(0.0, traj.duration, DT) + OFFSET
    q, qd, qdd, _ = samples(traj, t)
    res = dyn.inverse_dynamics(model, q, qd, qdd, friction=False)
    d, m = model.drive, model.motor
    p, n = d.screw_pitch, d.gear_ratio
    M_a = 2 * math.pi / (n * p) * (d.screw_inertia + n * n * d.motor_inertia)       # (83)
    V_a = 2 * math.pi / (n * p) * (d.screw_damping + n * n * d.motor_damping)       # (84)
    K_a = p / (2 * math.pi * n)                                                     # (85)
    tau = M_a * res.ldd + V_a * res.ld + K_a * res.strut_forces                     # (82)
    i = tau / m.torque_constant                                                     # (94)
    di = np.vstack((np.zeros((1, 6)), np.diff(i, axis=0) / DT))
    v = m.inductance * di + m.resistance * i + m.back_emf_constant * (2 * math.pi * n / p) * res.ld
    rep = dc.drive_report(model, q, qd, qdd, dt=DT)
    assert_allclose(rep.current, i, rtol=1e-9, atol=1e-12)
    assert_allclose(rep.voltage, v, rtol=1e-9, atol=1e-9)
    # without dt or q⃛: no inductive term
    assert_allclose(dc.drive_report(model, q, qd, qdd).voltage, v - m.inductance * di,
                    rtol=1e-9, atol=1e-9)


def test_report_with_jerk_is_the_exact_time_derivative(model):
    """With qddd given: v = R i + L di/dt + K_b θ̇_m with di/dt the time derivative of
    the current along the trajectory (central difference in time, independent
    of the directional difference); on the circle's cruise q⃛ ≠ 0.
    """
    traj = circle()
    t0 = traj.profile.t_acc
    t = np.linspace(t0 + 0.05, t0 + traj.profile.t_cruise - 0.05, 40)
    q, qd, qdd, qddd = samples(traj, t)
    assert np.max(np.abs(qddd)) > 0.1
    rep = dc.drive_report(model, q, qd, qdd, qddd=qddd)
    v_ff, i_ff, _ = drives.feedforward_voltages(model, q, qd, qdd, qddd, friction=False)
    assert_allclose(rep.voltage, v_ff, rtol=1e-12)
    h = 1e-4
    ip = dc.drive_report(model, *traj.sample(t + h)).current
    im = dc.drive_report(model, *traj.sample(t - h)).current
    di = (ip - im) / (2 * h)
    assert np.max(np.abs(di)) > 1.0
    m = model.motor
    v = m.resistance * rep.current + m.inductance * di + drives.back_emf(model, kin.strut_rates(model, q, qd))
    assert_allclose(rep.voltage, v, rtol=0, atol=1e-6)


def potential_energy(model, q):
    """U(q) [J]: platform, and both parts of every strut, in the gravity field."""
    ip = kin.inverse_position(model, q)
    R = kin.rotation_zxz(q[..., 3:])
    g = model.gravity
    com = q[..., :3] + np.einsum('...ij,j->...i', R, model.platform.center_of_mass)
    a = q[..., None, :3] + ip.Ri                                 # platform joints
    s = model.strut
    p1 = a - s.moving_part.com_distance * ip.n
    p2 = model.base_points + s.fixed_part.com_distance * ip.n
    return -(model.platform.mass * com @ g + s.moving_part.mass * (p1 @ g).sum(-1)
             + s.fixed_part.mass * (p2 @ g).sum(-1))


def test_static_current_is_the_gravity_holding_current(model):
    """At rest i = K_a F / K_t with F the actuator forces of the static balance by
    virtual work, (J⁻¹)ᵀ F = ∂U/∂q (U the potential energy), and v = R i.
    """
    q = random_poses(model, 8, seed=3)
    z = np.zeros_like(q)
    rep = dc.drive_report(model, q, z, z)          # independent poses: no di/dt between them
    h = 1e-6
    E = np.eye(6)
    dU = np.stack([(potential_energy(model, q + h * E[j]) - potential_energy(model, q - h * E[j]))
                   / (2 * h) for j in range(6)], -1)
    F = np.linalg.solve(np.swapaxes(kin.inverse_jacobian(model, q), -1, -2), dU[..., None])[..., 0]
    i = model.drive.K_a * F / model.motor.torque_constant
    assert np.all(np.abs(i) > 0.2)                               # a real load: ~1 A per strut
    assert_allclose(rep.current, i, rtol=1e-7)
    assert_allclose(rep.voltage, model.motor.resistance * i, rtol=1e-7)


def test_margins_and_worst(model):
    traj = move(model)
    t = np.arange(0.0, traj.duration, DT) + OFFSET
    rep = dc.drive_report(model, *traj.sample(t), dt=DT)
    ilim, vlim = model.motor.current_limit, model.motor.voltage_limit
    assert_allclose(rep.current_margin, np.abs(rep.current).max(0) / ilim, rtol=1e-15)
    assert_allclose(rep.voltage_margin, np.abs(rep.voltage).max(0) / vlim, rtol=1e-15)
    n, j, kind, value, limit = rep.worst
    assert kind == 'voltage' and limit == vlim                    # this fast move: back-emf
    assert value == rep.voltage[n, j]
    assert abs(value) / vlim == pytest.approx(peak_fraction(model, rep), rel=1e-15)
    assert not rep.within(1.0) and rep.within(peak_fraction(model, rep))
    # and a current-bound case
    low = make_model(motor={'current_limit': 2.0})
    rep = dc.drive_report(low, *traj.sample(t), dt=DT)
    n, j, kind, value, limit = rep.worst
    assert (kind, limit) == ('current', 2.0) and value == rep.current[n, j]


# ---------------------------------------------------------------------------
# time_scaling
# ---------------------------------------------------------------------------

CASES = {
    # (model overrides, trajectory, which limit binds)
    'line_voltage': ({}, 'move', 'voltage'),
    'circle_voltage': ({}, 'circle', 'voltage'),
    'line_current': ({'motor': {'current_limit': 2.0, 'voltage_limit': 1000.0}}, 'move', 'current'),
}


def make_traj(model, which, scale=1.0):
    return move(model, scale) if which == 'move' else circle(scale)


@pytest.mark.parametrize('didt', ['dt', 'jerk'])
@pytest.mark.parametrize('case', sorted(CASES))
def test_stretch_by_k_holds_and_is_tight(case, didt):
    """Stretch the whole trajectory by K = max k (the same path, feed/K, accel/K²):
    every sample within margin, the tightest one at margin; at 0.98 K some
    sample is beyond it; and the scaling law predicts the stretched currents
    and voltages exactly.
    """
    overrides, which, binds = CASES[case]
    model = make_model(**overrides)
    margin = 0.9
    traj = make_traj(model, which)
    t = times(traj)
    q, qd, qdd, qddd = samples(traj, t)
    kw = {'dt': DT} if didt == 'dt' else {'qddd': qddd}
    rep = dc.drive_report(model, q, qd, qdd, **kw)
    assert rep.worst[2] == binds and not rep.within(margin)
    k = dc.time_scaling(model, q, qd, qdd, margin=margin, **kw)
    assert k.shape == (len(t),) and np.all(k >= 1) and np.all(np.isfinite(k))
    K = k.max()
    assert K > 1.1

    def stretched(scale):
        tr_s = make_traj(model, which, scale)
        qs, qds, qdds, qddds = samples(tr_s, times(traj, scale))
        assert_allclose(qs, q, rtol=0, atol=1e-12)                 # the same path points
        kws = {'dt': DT * scale} if didt == 'dt' else {'qddd': qddds}
        return dc.drive_report(model, qs, qds, qdds, **kws)

    rep_k = stretched(K)
    assert rep_k.within(margin * (1 + 1e-9))
    assert peak_fraction(model, rep_k) == pytest.approx(margin, rel=1e-7)
    assert rep_k.worst[0] == int(np.argmax(k))
    kb, strut, limit = dc.drive_terms(model, q, qd, qdd, **kw).binding(margin)
    assert_allclose(kb, k, rtol=0)
    n = int(np.argmax(k))
    assert (strut[n], limit[n]) == (rep_k.worst[1], rep_k.worst[2]) and limit[n] == binds
    assert not stretched(0.98 * K).within(margin)
    terms = dc.drive_terms(model, q, qd, qdd, **kw)
    assert_allclose(terms.current(K), rep_k.current, rtol=1e-9, atol=1e-9)
    assert_allclose(terms.voltage(K), rep_k.voltage, rtol=1e-9, atol=1e-7)


def test_each_sample_k_is_the_smallest_for_that_sample(model):
    """k[n] is the uniform stretch at which sample n itself reaches the margin."""
    margin = 0.85
    traj = move(model)
    t = times(traj)
    q, qd, qdd, _ = samples(traj, t)
    k = dc.time_scaling(model, q, qd, qdd, margin=margin, dt=DT)
    slowed = np.nonzero(k > 1.05)[0]
    assert 10 < len(slowed) < len(t)
    for n in slowed[:: max(1, len(slowed) // 6)]:
        for f, cmp in ((1.0, 'at'), (0.98, 'over'), (1.1, 'under')):
            s = f * k[n]
            tr_s = move(model, s)
            ts = s * t[max(n - 1, 0):n + 1]                          # sample n and the one before
            rep = dc.drive_report(model, *tr_s.sample(ts), dt=DT * s)
            used = peak_fraction(model, rep, rows=-1)
            if cmp == 'at':
                assert used == pytest.approx(margin, rel=1e-7)
            elif cmp == 'over':
                assert used > margin
            else:
                assert used < margin


def test_slow_move_needs_no_stretch(model):
    traj = move(model, scale=4.0)
    t = np.arange(0.0, traj.duration, DT) + OFFSET
    q, qd, qdd, qddd = samples(traj, t)
    assert dc.drive_report(model, q, qd, qdd, dt=DT).within(0.9)
    assert np.all(dc.time_scaling(model, q, qd, qdd, dt=DT) == 1.0)
    rep = dc.drive_report(model, q, qd, qdd, dt=DT)
    k, strut, limit = dc.drive_terms(model, q, qd, qdd, dt=DT).binding()
    n = rep.worst[0]                                   # k = 1: the strut and limit used most
    assert np.all(k == 1.0) and (strut[n], limit[n]) == rep.worst[1:3]
    assert np.all(dc.time_scaling(model, q, qd, qdd, qddd=qddd, friction=True) == 1.0)


@pytest.mark.parametrize('motor', [{'current_limit': 0.5}, {'voltage_limit': 0.5}])
def test_gravity_alone_over_the_limit_is_infinite(motor):
    """Holding the platform needs ≈ 1.2 A (≈ 1.2 V at R = 1 Ω) per strut: with
    a smaller limit no slowdown helps.
    """
    model = make_model(motor=motor)
    traj = move(model, scale=4.0)
    t = np.arange(0.0, traj.duration, DT) + OFFSET
    q, qd, qdd, _ = samples(traj, t)
    assert np.all(np.isinf(dc.time_scaling(model, q, qd, qdd, dt=DT)))
    z = np.zeros_like(q)
    rep = dc.drive_report(model, q, z, z)
    assert not rep.within(0.9)
    kind = 'current' if 'current_limit' in motor else 'voltage'
    assert rep.worst[2] == kind
    k, strut, limit = dc.drive_terms(model, q, qd, qdd, dt=DT).binding()
    assert np.all(np.isinf(k)) and np.all(limit == kind)


def test_partly_infinite_and_monotone(model):
    """A limit between the lightest and the heaviest holding current: inf only
    where gravity alone is over it; finite k holds for every slower stretch.
    """
    q = random_poses(model, 200, seed=5)
    z = np.zeros_like(q)
    ig = np.abs(dc.drive_report(model, q, z, z).current).max(1)
    lim = float(np.median(ig)) / 0.9
    low = make_model(motor={'current_limit': lim})
    rng = np.random.default_rng(6)
    qd, qdd = rng.uniform(-0.3, 0.3, q.shape), rng.uniform(-3, 3, q.shape)
    k = dc.time_scaling(low, q, qd, qdd)
    assert_allclose(np.isinf(k), ig > 0.9 * lim)
    fin = np.isfinite(k)
    q, qd, qdd, k = q[fin], qd[fin], qdd[fin], k[fin]
    terms = dc.drive_terms(low, q, qd, qdd)
    for f in (1.0, 1.5, 3.0, 10.0, 1e3):
        kk = k * f
        rep = dc.drive_report(low, q, qd / kk[:, None], qdd / kk[:, None] ** 2)
        assert_allclose(terms.current(kk), rep.current, rtol=1e-9, atol=1e-12)
        assert_allclose(terms.voltage(kk), rep.voltage, rtol=1e-9, atol=1e-9)
        assert rep.within(0.9 * (1 + 1e-9))


def test_friction_bound_holds(model):
    """With friction: k at least the frictionless one, and the stretched
    trajectory within margin with the friction term in the inverse dynamics.
    """
    traj = move(model)
    t = times(traj)
    q, qd, qdd, _ = samples(traj, t)
    k0 = dc.time_scaling(model, q, qd, qdd, dt=DT)
    k1 = dc.time_scaling(model, q, qd, qdd, dt=DT, friction=True)
    assert np.all(k1 >= k0) and k1.max() > k0.max()
    K = k1.max()
    qs, qds, qdds = move(model, K).sample(times(traj, K))
    assert dc.drive_report(model, qs, qds, qdds, dt=DT * K, friction=True).within(0.9)
    terms = dc.drive_terms(model, q, qd, qdd, friction=True, dt=DT)
    fr = dc.drive_report(model, q, qd, qdd, friction=True).current - terms.current()
    assert np.all(np.abs(fr) <= terms.friction_bound * (1 + 1e-9) + 1e-12)
    assert 1e-3 < terms.friction_bound.max() < 0.05 * np.abs(terms.current()).max()   # μ = 0.1


def test_first_exit_against_a_dense_grid():
    """The root search: x* is the first point where |P| reaches the limit (on a
    grid of 2·10⁴ points), for random cubics, quadratics and lines.
    """
    rng = np.random.default_rng(0)
    M = 600
    p = rng.normal(size=(4, M)) * rng.choice([0.0, 1.0, 10.0], size=(4, M))
    lim = np.abs(rng.normal(size=M)) * 3
    x = dc._first_exit(*p, lim)
    grid = np.linspace(0, 1, 20_001)
    P = ((p[0][:, None] * grid + p[1][:, None]) * grid + p[2][:, None]) * grid + p[3][:, None]
    over = np.abs(P) > lim[:, None]
    first = np.where(over.any(1), grid[np.argmax(over, 1)], np.inf)
    assert_allclose(x == 0, over[:, 0])
    ex = ~over[:, 0] & np.isfinite(first)
    assert ex.sum() > 100
    assert np.all(x[ex] <= first[ex]) and np.all(x[ex] >= first[ex] - 5e-5 - 1e-15)
    assert np.all(x[~over[:, 0] & ~ex] == 1.0)
    Px = ((p[0] * x + p[1]) * x + p[2]) * x + p[3]
    e = ex & (x < 1)
    assert_allclose(np.abs(Px[e]), lim[e], rtol=1e-12)
    nan = dc._first_exit(np.array([np.nan, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2))
    assert nan.tolist() == [0.0, 1.0]


def test_bad_input_is_refused(model):
    q = np.tile(model.home_pose, (4, 1))
    z = np.zeros_like(q)
    with pytest.raises(ValueError, match=r'q must have shape \(N, 6\)'):
        dc.drive_report(model, q[:, :5], z, z)
    with pytest.raises(ValueError, match='qd has 3 samples'):
        dc.drive_report(model, q, z[:3], z)
    bad = z.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match='qdd is not finite at sample 2'):
        dc.time_scaling(model, q, z, bad)
    with pytest.raises(ValueError, match='dt must be finite and > 0'):
        dc.drive_report(model, q, z, z, dt=0.0)
    with pytest.raises(ValueError, match='margin must be in'):
        dc.time_scaling(model, q, z, z, margin=1.5)
    with pytest.raises(ValueError, match='k must be'):
        dc.drive_terms(model, q, z, z).current(0.5)
