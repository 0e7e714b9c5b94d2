"""Trajectories: trapezoidal profile, straight-line move, the tilted circle of §9.1."""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from _helpers import random_poses
from hexapod_control import kinematics as kin
from hexapod_control import trajectory as tr

H = 1e-5            # central-difference step [s]; error O(H²·q⁽⁴⁾) + O(eps/H) ≈ 1e-10


def central(f, t, h=H):
    """Central difference of f (returning arrays) at times t."""
    return (f(t + h) - f(t - h)) / (2 * h)


def interior_times(traj, n, seed, margin=1e-3):
    """Draw n seeded random times inside (0, duration), at least ``margin`` s away
    from every corner of the velocity profile (where q̈ jumps).
    """
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, traj.duration, 20 * n)
    bp = traj.profile.breakpoints
    keep = np.min(np.abs(t[:, None] - bp[None, :]), axis=1) > margin
    return t[keep][:n]


# ---------------------------------------------------------------------------
# trapezoidal profile
# ---------------------------------------------------------------------------

PROFILES = [  # distance, v_max, a_max, d_max, triangular?
    (1.0, 0.5, 2.0, None, False),
    (0.01, 0.5, 2.0, None, True),
    (2.0, 0.3, 1.0, 0.25, False),
    (0.05, 0.3, 1.0, 0.25, True),
    (-0.7, 0.2, 0.5, None, False),
    (2 * math.pi * 0.4, 0.2, 1.0, None, False),
]


@pytest.mark.parametrize('D, v, a, d, tri', PROFILES)
def test_profile_limits_continuity_and_end(D, v, a, d, tri):
    p = tr.TrapezoidalProfile(D, v, a, d)
    dmax = a if d is None else d
    t = np.linspace(-0.1, p.duration + 0.1, 200001)
    dt = t[1] - t[0]
    s, sd, sdd = p.sample(t)
    assert np.all(np.abs(sd) <= v * (1 + 1e-12))
    assert np.all(np.abs(sdd) <= max(a, dmax) * (1 + 1e-12))
    # continuity of s and ṡ: jumps bounded by the largest slope times the step
    assert np.max(np.abs(np.diff(s))) <= p.v_peak * dt * (1 + 1e-9)
    assert np.max(np.abs(np.diff(sd))) <= max(a, dmax) * dt * (1 + 1e-9)
    # monotone from 0 to distance, exactly at the ends
    assert np.all(np.diff(s) * np.sign(D) >= -1e-15)
    s0, sd0, _ = p.sample(0.0)
    sT, sdT, sddT = p.sample(p.duration)
    assert s0 == 0.0 and sd0 == 0.0
    assert sT == D and sdT == 0.0 and sddT == 0.0
    assert p.sample(p.duration + 5.0)[0] == D
    # peak speed and phase structure
    if tri:
        assert p.t_cruise == 0.0
        assert p.v_peak < v
        assert_allclose(p.v_peak, math.sqrt(2 * abs(D) * a * dmax / (a + dmax)), rtol=1e-12)
    else:
        assert p.v_peak == v
        assert_allclose(p.duration, abs(D) / v + v / (2 * a) + v / (2 * dmax), rtol=1e-12)
    # ṡ is the derivative of s and s̈ of ṡ (central differences off the corners)
    tt = t[(t > 0) & (t < p.duration)][::997]
    tt = tt[np.min(np.abs(tt[:, None] - p.breakpoints), axis=1) > 1e-3]
    assert_allclose(central(lambda x: p.sample(x)[0], tt), p.sample(tt)[1], atol=1e-8)
    assert_allclose(central(lambda x: p.sample(x)[1], tt), p.sample(tt)[2], atol=1e-8)


def test_profile_zero_distance_and_bad_limits():
    p = tr.TrapezoidalProfile(0.0, 1.0, 1.0)
    assert p.duration == 0.0
    s, sd, sdd = p.sample(np.array([0.0, 1.0]))
    assert np.all(s == 0) and np.all(sd == 0) and np.all(sdd == 0)
    for bad in ((1.0, 0.0, 1.0), (1.0, 1.0, -1.0), (math.nan, 1.0, 1.0), (1.0, math.inf, 1.0)):
        with pytest.raises(ValueError):
            tr.TrapezoidalProfile(*bad)


def test_profile_keeps_shape_of_t():
    p = tr.TrapezoidalProfile(1.0, 0.5, 2.0)
    s, sd, sdd = p.sample(np.zeros((3, 4)))
    assert s.shape == sd.shape == sdd.shape == (3, 4)
    assert np.shape(p.sample(0.3)[0]) == ()


# ---------------------------------------------------------------------------
# Euler-angle helpers
# ---------------------------------------------------------------------------

def test_so3_log_roundtrip():
    rng = np.random.default_rng(3)
    k = rng.normal(size=(200, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    th = np.concatenate(([0.0, 1e-9, 1e-5, math.pi - 1e-6, math.pi], rng.uniform(0, math.pi, 195)))
    R = kin.so3_exp(th[:, None] * k)
    r = tr.so3_log(R)
    assert_allclose(kin.so3_exp(r), R, atol=1e-10)
    assert np.all(np.linalg.norm(r, axis=1) <= math.pi + 1e-12)


def test_euler_rate_helpers_against_finite_differences():
    rng = np.random.default_rng(4)
    e0 = np.array([0.3, -1.2, 0.5]) + rng.uniform(-0.3, 0.3, (20, 3))
    ed, edd = rng.uniform(-1, 1, (20, 3)), rng.uniform(-1, 1, (20, 3))

    def e_of(t):
        return e0 + ed * t + 0.5 * edd * t ** 2

    def ed_of(t):
        return ed + edd * t

    w = kin.angular_velocity(e0, ed)
    assert_allclose(tr.euler_rates_from_angular(e0, w), ed, atol=1e-12)
    Edd_fd = (kin.euler_rate_matrix_dot(e_of(H), ed_of(H))
              - kin.euler_rate_matrix_dot(e_of(-H), ed_of(-H))) / (2 * H)
    assert_allclose(tr.euler_rate_matrix_ddot(e0, ed, edd), Edd_fd, atol=1e-8)


# ---------------------------------------------------------------------------
# linear move
# ---------------------------------------------------------------------------

LIMITS = {'v_lin': 0.2, 'a_lin': 1.0, 'v_ang': 0.3, 'a_ang': 1.5}


def random_moves(model, n, seed):
    q = random_poses(model, 2 * n, seed=seed, dx=0.2, da=0.3)
    return [tr.LinearMove(q[2 * k], q[2 * k + 1], **LIMITS) for k in range(n)]


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_linear_move_derivatives_are_exact(model, seed):
    for mv in random_moves(model, 4, seed):
        t = interior_times(mv, 40, seed)
        q, qd, qdd = mv.sample(t)
        assert_allclose(central(lambda x: mv.sample(x)[0], t), qd, atol=1e-8)
        assert_allclose(central(lambda x: mv.sample(x)[1], t), qdd, atol=1e-8)
        assert_allclose(central(lambda x: mv.sample(x)[2], t), mv.jerk(t), atol=1e-7)


@pytest.mark.parametrize('seed', [0, 1])
def test_linear_move_geometry_limits_and_end(model, seed):
    for mv in random_moves(model, 4, seed):
        t = np.linspace(0, mv.duration, 4001)
        q, qd, qdd = mv.sample(t)
        w = kin.angular_velocity(q[:, 3:], qd[:, 3:])
        al = kin.angular_acceleration(q[:, 3:], qd[:, 3:], qdd[:, 3:])
        v_lin = np.linalg.norm(qd[:, :3], axis=1)
        v_ang = np.linalg.norm(w, axis=1)
        a_lin = np.linalg.norm(qdd[:, :3], axis=1)
        a_ang = np.linalg.norm(al, axis=1)
        tol = 1 + 1e-9
        assert v_lin.max() <= LIMITS['v_lin'] * tol and v_ang.max() <= LIMITS['v_ang'] * tol
        assert a_lin.max() <= LIMITS['a_lin'] * tol and a_ang.max() <= LIMITS['a_ang'] * tol
        # the binding limit is reached (time-optimal for the common profile)
        assert max(v_lin.max() / LIMITS['v_lin'], v_ang.max() / LIMITS['v_ang'],
                   a_lin.max() / LIMITS['a_lin'], a_ang.max() / LIMITS['a_ang']) > 0.999
        # straight line, fixed rotation axis, both finish together
        dx = mv.dx / np.linalg.norm(mv.dx)
        rel = q[:, :3] - mv.x0
        assert np.max(np.linalg.norm(rel - (rel @ dx)[:, None] * dx, axis=1)) < 1e-12
        axis = mv.r / np.linalg.norm(mv.r)
        assert np.max(np.linalg.norm(w - (w @ axis)[:, None] * axis, axis=1)) < 1e-9
        R = kin.rotation_zxz(q[:, 3:])
        s = mv.profile.sample(t)[0]
        assert_allclose(R, kin.so3_exp(s[:, None] * mv.r) @ mv.R0, atol=1e-12)
        # continuous angles, exact ends
        assert np.max(np.abs(np.diff(q[:, 3:], axis=0))) < 0.01
        assert np.array_equal(mv.sample(0.0)[0], mv.q_start)
        assert np.array_equal(mv.sample(mv.duration)[0], mv.q_end)
        assert np.all(mv.sample(mv.duration)[1] == 0)


def test_linear_move_ends_exactly_at_goal(model):
    q0 = model.home_pose
    q1 = q0 + np.array([0.1, -0.05, 0.2, 0.1, 0.15, -0.2])
    mv = tr.LinearMove(q0, q1, **LIMITS)
    assert np.array_equal(mv.sample(mv.duration)[0], q1)
    assert np.array_equal(mv.sample(mv.duration + 1.0)[0], q1)


def test_linear_move_angles_stay_continuous_across_pi():
    """φ from 3.0 to −3.0 rad is a 0.28 rad turn through π: the angles must
    not jump by 2π, and the end is the goal's rotation on the start's branch.
    """
    q0 = np.array([0.0, 0.3, 0.0, 3.0, -1.5, 0.0])
    q1 = np.array([0.0, 0.3, 0.0, -3.0, -1.5, 0.0])
    mv = tr.LinearMove(q0, q1, **LIMITS)
    q = mv.sample(np.linspace(0, mv.duration, 2001))[0]
    assert np.max(np.abs(np.diff(q[:, 3:], axis=0))) < 0.01
    assert_allclose(mv.q_end[3], 2 * math.pi - 3.0, atol=1e-9)
    assert_allclose(kin.rotation_zxz(mv.q_end[3:]), kin.rotation_zxz(q1[3:]), atol=1e-12)
    assert mv.angle < 0.3


def test_linear_move_pure_translation_and_no_motion(model):
    q0 = model.home_pose
    mv = tr.LinearMove(q0, q0 + np.array([0.3, 0, 0, 0, 0, 0]), **LIMITS)
    assert_allclose(mv.duration, 0.3 / 0.2 + 0.2 / 1.0, rtol=1e-12)
    assert np.all(mv.sample(np.linspace(0, mv.duration, 50))[1][:, 3:] == 0)
    still = tr.LinearMove(q0, q0, **LIMITS)
    assert still.duration == 0.0
    assert np.array_equal(still.sample(0.5)[0], q0)
    with pytest.raises(ValueError):
        tr.LinearMove(q0, q0, 0.0, 1.0, 1.0, 1.0)


# ---------------------------------------------------------------------------
# circle
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('tilt_deg', [0.0, 30.0, 45.0])
def test_circle_geometry_speed_and_reachability(model, tilt_deg):
    c = tr.circle_path(tilt=math.radians(tilt_deg))
    t = np.linspace(0, c.duration, 5001)
    q, qd, qdd = c.sample(t)
    rel = q[:, :3] - c.center
    assert_allclose(np.linalg.norm(rel, axis=1), 0.40, atol=1e-12)          # radius
    assert np.max(np.abs(rel @ c.normal)) < 1e-12                            # plane
    assert_allclose(np.degrees(math.acos(c.normal @ np.array([0.0, 1.0, 0.0]))), tilt_deg, atol=1e-9)
    assert np.all(q[:, 3:] == np.array(tr.CIRCLE_ORIENTATION))               # constant orientation
    assert np.all(qd[:, 3:] == 0) and np.all(qdd[:, 3:] == 0)
    assert np.all(kin.reachable(model, q))
    speed = np.linalg.norm(qd[:, :3], axis=1)
    cruise = (t > c.profile.t_acc) & (t < c.profile.t_acc + c.profile.t_cruise)
    assert_allclose(speed[cruise], 0.2, rtol=1e-12)                          # 12 m/min
    assert speed.max() <= 0.2 * (1 + 1e-12)
    assert_allclose(c.duration, 2 * math.pi * 0.4 / 0.2 + 0.2 / tr.CIRCLE_ACCEL, rtol=1e-12)
    # tangential acceleration = the ramp, normal = v²/r
    tang = np.einsum('ij,ij->i', qdd[:, :3], qd[:, :3]) / np.where(speed > 0, speed, 1)
    ramp = t < c.profile.t_acc
    assert_allclose(tang[ramp & (t > 0)], tr.CIRCLE_ACCEL, rtol=1e-9)
    # closes on itself and starts from rest at start_angle 0
    assert_allclose(q[-1, :3], q[0, :3], atol=1e-12)
    assert_allclose(q[0, :3], c.center + 0.4 * c.e1, atol=1e-15)
    assert np.all(qd[0] == 0) and np.all(qd[-1] == 0)


def test_circle_derivatives_are_exact():
    c = tr.circle_path(tilt=0.4, start_angle=0.3)
    t = interior_times(c, 200, seed=5)
    q, qd, qdd = c.sample(t)
    assert_allclose(central(lambda x: c.sample(x)[0], t), qd, atol=1e-9)
    assert_allclose(central(lambda x: c.sample(x)[1], t), qdd, atol=1e-9)
    assert_allclose(central(lambda x: c.sample(x)[2], t), c.jerk(t), atol=1e-8)


def test_circle_partial_turn_and_validation():
    c = tr.circle_path(turns=0.25, feed=0.1, accel=0.5)
    q_end = c.sample(c.duration)[0]
    assert_allclose(q_end[:3], c.center + 0.4 * c.e2, atol=1e-12)
    with pytest.raises(ValueError):
        tr.circle_path(radius=-1.0)
    with pytest.raises(ValueError):
        tr.circle_path(center=(0.0, math.nan, 0.0))
