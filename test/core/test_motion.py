"""Motion planner (hexapod_control.motion): the sampled setpoints are the judge.

Every limit is checked on the plan sampled at the 1 ms servo period, by finite
differences of the sampled tool-tip positions and strut lengths and by the
analytic q̇, q̈ through kinematics.strut_rates / strut_accelerations (code
independent of the planner's own judge), on hostile programs.
"""
import math

import numpy as np
import pytest

from hexapod_control import kinematics as kin
from hexapod_control import motion as mo
from hexapod_control.model import load_model
from hexapod_control.toolpath import (Arc, Blend, Dwell, End, Line, load_setup, Pause,
                                      rotation_abc, Source)
from hexapod_control.trajectory import so3_log

DT = 1e-3
I3 = np.eye(3)
LIM = mo.MotionLimits()
SLACK = 1.01


@pytest.fixture(scope='module')
def model():
    return load_model()


@pytest.fixture(scope='module')
def setup():
    return load_setup()


# ------------------------------------------------------------ programs ---

def line(a, b, F=0.05, tol=None, n=1, R0=I3, R1=I3, tool=np.zeros(3)):
    return Line(np.asarray(a, float), np.asarray(b, float), R0, R1, F,
                blend=Blend(tol), source=Source(n, 1), tool=tool)


def small_arcs(n=150, tol=1e-4, F=0.1, seed=1):
    """Chained G3 arcs of 2-4 mm diameter, each starting in a random direction
    (corners of any angle between them), G64 P0.1 mm.
    """
    rng = np.random.default_rng(seed)
    p = np.zeros(3)
    nrm = np.array([0.0, 0.0, 1.0])
    out = []
    for i in range(n):
        r = rng.uniform(1e-3, 2e-3)
        ang = rng.uniform(0, 2 * np.pi)
        sgn = -1.0 if np.linalg.norm(p) > 0.01 and np.dot([np.cos(ang), np.sin(ang), 0], p) > 0 else 1.0
        c = p + sgn * r * np.array([np.cos(ang), np.sin(ang), 0.0])
        sw = rng.uniform(0.5, 2.5)
        d = p - c
        e = c + np.array([d[0] * np.cos(sw) - d[1] * np.sin(sw), d[0] * np.sin(sw) + d[1] * np.cos(sw), 0.0])
        out.append(Arc(p, e, c, nrm, sw, 0.0, I3, I3, F, blend=Blend(tol), source=Source(i + 1)))
        p = e
    return out


def tiny_segments(n=600, tol=1e-4, F=0.08, seed=2):
    """0.01-0.1 mm segments along a wavy curve (R ≥ 10 mm), points rounded to 0.1 µm, G64 P0.1 mm."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(1e-5, 1e-4, n)
    s = np.concatenate(([0.0], np.cumsum(L)))
    ph = s / 0.01
    P = np.stack((0.01 * np.sin(ph), s * 0.5, 0.002 * np.sin(3 * ph)), -1)
    P = np.round(P, 7)
    return [line(P[i], P[i + 1], F, tol, i + 1) for i in range(n)]


def reversals(n=8, F=0.1, tol=1e-4):
    """Back and forth along 10 mm with G64 P0.1 mm: 180° corners."""
    a, b = np.zeros(3), np.array([0.01, 0.005, 0.0])
    return [line(a, b, F, tol, i + 1) if i % 2 == 0 else line(b, a, F, tol, i + 1) for i in range(n)]


def abc_moves(setup, n=10, F=0.05, tol=1e-4, seed=3):
    """Large A/B/C changes (up to 15-20°) with 0.2 mm of XYZ motion, tool 1
    (0.35 m below pₒ) so that the platform sweeps while the tip barely moves.
    """
    rng = np.random.default_rng(seed)
    p, R = np.zeros(3), I3
    out = []
    for i in range(n):
        e = p + rng.uniform(-1, 1, 3) * 2e-4
        R1 = rotation_abc(np.radians([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-20, 20)]))
        out.append(line(p, e, F, tol, i + 1, R, R1, setup.tool_tip(1)))
        p, R = e, R1
    return out


def exact_square():
    """G61: a square with a quarter-arc corner and a helix, exact stops everywhere."""
    nrm = np.array([0.0, 0.0, 1.0])
    b = [line([0, 0, 0], [0.02, 0, 0], 0.1, None, 1),
         Arc(np.array([0.02, 0, 0]), np.array([0.03, 0.01, 0]), np.array([0.02, 0.01, 0]), nrm,
             math.pi / 2, 0.0, I3, I3, 0.1, source=Source(2)),
         line([0.03, 0.01, 0], [0.03, 0.03, 0], 0.1, None, 3),
         Arc(np.array([0.03, 0.03, 0]), np.array([0.03, 0.03, 0.004]), np.array([0.02, 0.03, 0]), nrm,
             2 * math.pi, 0.004, I3, I3, 0.05, source=Source(4)),
         line([0.03, 0.03, 0.004], [0, 0, 0], None, None, 5)]
    return b


@pytest.fixture(scope='module')
def plans(model, setup):
    progs = {'small_arcs': small_arcs(), 'tiny_segments': tiny_segments(), 'reversals': reversals(),
             'abc': abc_moves(setup), 'exact': exact_square()}
    return {k: (b, mo.plan_program(model, setup, b, LIM, DT)) for k, b in progs.items()}


def sampled(plan):
    t = np.arange(0.0, plan.duration + 0.02, DT)
    return t, plan.tip(t), plan.sample(t)


def tip_fd(x):
    v = np.linalg.norm(np.diff(x, axis=0), axis=1) / DT
    a = np.linalg.norm(np.diff(x, 2, axis=0), axis=1) / DT ** 2
    j = np.linalg.norm(np.diff(x, 3, axis=0), axis=1) / DT ** 3
    return v, a, j


# ---------------------------------------------------------- the limits ---

@pytest.mark.parametrize('name', ['small_arcs', 'tiny_segments', 'reversals', 'abc', 'exact'])
def test_sampled_limits_hold(plans, model, name):
    blocks, plan = plans[name]
    t, (x, R), (q, qd, qdd) = sampled(plan)
    v, a, j = tip_fd(x)
    feeds = [b.feed if b.feed is not None else LIM.feed_max for b in blocks]
    assert v.max() <= SLACK * min(max(feeds), LIM.feed_max)
    assert a.max() <= SLACK * LIM.acceleration
    assert j.max() <= SLACK * LIM.jerk
    w = np.linalg.norm(so3_log(R[1:] @ np.swapaxes(R[:-1], 1, 2)), axis=1) / DT
    assert w.max() <= SLACK * LIM.angular_speed
    lim = model.limits
    ld = kin.strut_rates(model, q, qd)
    ldd = kin.strut_accelerations(model, q, qd, qdd)
    assert np.abs(ld).max() <= SLACK * lim.strut_speed
    assert np.abs(ldd).max() <= SLACK * lim.strut_acceleration
    ln = kin.strut_lengths(model, q)
    assert np.abs(np.diff(ln, axis=0)).max() / DT <= SLACK * lim.strut_speed
    assert np.abs(np.diff(ln, 2, axis=0)).max() / DT ** 2 <= SLACK * lim.strut_acceleration
    # the program really moves, and not absurdly slowly
    assert plan.length > 0 and plan.duration > 0
    if name != 'abc':                                   # abc: the rotation governs
        assert v.max() > 0.02 * LIM.feed_max


def test_per_block_feed_is_respected(model, setup):
    b = [line([0, 0, 0], [0.03, 0, 0], 0.1, 1e-4, 1), line([0.03, 0, 0], [0.03, 0.03, 0], 0.02, 1e-4, 2),
         line([0.03, 0.03, 0], [-0.1, 0.03, 0], None, None, 3)]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    t = np.arange(0.0, plan.duration, DT)
    info = plan.sample_info(t)
    for ln, F in ((1, 0.1), (2, 0.02), (3, LIM.feed_max)):
        m = info['line'] == ln
        assert info['feed'][m].max() <= F * (1 + 1e-9)
        assert info['feed'][m].max() >= 0.95 * F          # reaches it
        # sample_info's programmed feed: the block's F (feed_max for none), the
        # slower neighbour's in a corner blend; the planned feed stays below it
        assert info['feed_programmed'][m].max() == F
        assert np.all(info['feed'] <= info['feed_programmed'] * (1 + 1e-9))
    assert abs(plan.peak_feed - LIM.feed_max) < 1e-3


def test_derivatives_are_consistent(plans, setup):
    """The q from sample() is Setup.tip_to_platform of tip(); q̇, q̈ agree with the
    finite differences of q (central, O(dt²)).
    """
    for name in ('abc', 'small_arcs'):
        blocks, plan = plans[name]
        t, (x, R), (q, qd, qdd) = sampled(plan)
        po, RW = setup.tip_to_platform(x, R, blocks[0].tool)
        assert np.abs(q[:, :3] - po).max() < 1e-9
        assert np.abs(kin.rotation_zxz(q[:, 3:]) - RW).max() < 1e-9
        # a central difference is a kernel average over ±DT: it differs from the
        # analytic derivative by at most the latter's change over one step
        fd1 = (q[2:] - q[:-2]) / (2 * DT)
        fd2 = (q[2:] - 2 * q[1:-1] + q[:-2]) / DT ** 2
        step_qd = np.abs(np.diff(qd, axis=0)).max(0)
        step_qdd = np.abs(np.diff(qdd, axis=0)).max(0)
        assert np.all(np.abs(fd1 - qd[1:-1]).max(0) <= step_qd + 1e-9)
        assert np.all(np.abs(fd2 - qdd[1:-1]).max(0) <= step_qdd + 1e-9)
        assert np.abs(fd1 - qd[1:-1]).max() <= 1e-3 * np.abs(qd).max()
        assert np.all(np.abs(np.diff(q[:, 3:], axis=0)) < 0.1)             # one Euler branch


# ------------------------------------------------------------ accuracy ---

def _dist_to_moves(X, blocks):
    """Distance of points X (T, 3) to the nearest programmed move (lines and circular arcs)."""
    best = np.full(len(X), np.inf)
    for b in blocks:
        if isinstance(b, Line):
            d = b.end - b.start
            dd = max(float(d @ d), 1e-300)
            u = np.clip((X - b.start) @ d / dd, 0, 1)
            best = np.minimum(best, np.linalg.norm(X - (b.start + u[:, None] * d), axis=1))
        else:
            n = b.normal
            rv = X - b.center
            z = rv @ n
            pr = rv - z[:, None] * n
            e1 = (b.start - b.center) / b.radius
            e2 = np.cross(n, e1)
            ang = np.arctan2(pr @ e2, pr @ e1)
            sw = b.sweep
            ang = np.where(sw >= 0, np.mod(ang, 2 * np.pi), -np.mod(-ang, 2 * np.pi))
            inside = (np.abs(ang) <= abs(sw)) & (b.helix == 0)
            d_arc = np.hypot(np.linalg.norm(pr, axis=1) - b.radius, z)
            d_end = np.minimum(np.linalg.norm(X - b.start, axis=1), np.linalg.norm(X - b.end, axis=1))
            best = np.minimum(best, np.where(inside, d_arc, d_end))
    return best


@pytest.mark.parametrize('name', ['small_arcs', 'tiny_segments', 'reversals'])
def test_path_within_blend_tolerance(plans, name):
    blocks, plan = plans[name]
    _, (x, _), _ = sampled(plan)
    dev = _dist_to_moves(x, blocks)
    assert dev.max() <= 1e-4 * (1 + 1e-6) + 1e-9


def _tangents(b):
    """Unit tangents (start, end) of a programmed move."""
    if isinstance(b, Line):
        d = (b.end - b.start) / np.linalg.norm(b.end - b.start)
        return d, d
    sg = np.sign(b.sweep)
    t0 = sg * np.cross(b.normal, b.start - b.center)
    t1 = sg * np.cross(b.normal, b.end - b.center)
    return t0 / np.linalg.norm(t0), t1 / np.linalg.norm(t1)


def _standstills(feed, eps=1e-5):
    moving = feed > eps
    return int(np.sum(moving[1:] & ~moving[:-1]))


def test_blends_do_blend(plans):
    """G64 P0.1: the feed drops to zero only at corners sharper than
    MAX_BLEND_TURN; reversals stop exactly at each 180° corner.
    """
    blocks, plan = plans['small_arcs']
    sharp = sum(np.degrees(np.arccos(np.clip(_tangents(a)[1] @ _tangents(b)[0], -1, 1))) > 159.9
                for a, b in zip(blocks[:-1], blocks[1:]))
    t = np.arange(0.0, plan.duration, DT)
    assert _standstills(plan.sample_info(t)['feed']) <= sharp + 1
    assert sharp < 0.2 * len(blocks)
    blocks, plan = plans['reversals']
    _, (x, _), _ = sampled(plan)
    for b in blocks[:-1]:
        assert np.linalg.norm(x - b.end, axis=1).min() <= 1e-6


def test_exact_stop_and_arc_accuracy(plans):
    blocks, plan = plans['exact']
    t, (x, _), _ = sampled(plan)
    for b in blocks:
        assert np.linalg.norm(x - b.end, axis=1).min() <= 1e-6            # G61: on the corner
    info = plan.sample_info(t)
    for n in (2, 4):                                                       # on the arcs, helix included
        arc = blocks[n - 1]
        m = info['line'] == n
        rv = x[m] - arc.center
        rr = np.linalg.norm(rv - np.outer(rv @ arc.normal, arc.normal), axis=1)
        assert np.abs(rr - arc.radius).max() <= 1e-6
    assert np.linalg.norm(x[-1] - blocks[-1].end) < 1e-9                   # ends exactly


def test_orientation_blend_and_pure_rotation(model, setup):
    """A pure reorientation (no tool-tip motion) is governed by the angular
    limits; it is followed by blended moves with rotation.
    """
    R1 = rotation_abc(np.radians([30.0, 0.0, 0.0]))
    R2 = rotation_abc(np.radians([30.0, 8.0, 0.0]))
    b = [line([0, 0, 0], [0, 0, 0], 0.05, 1e-4, 1, I3, R1),
         line([0, 0, 0], [0.01, 0, 0], 0.05, 1e-4, 2, R1, R2),
         line([0.01, 0, 0], [0.01, 0.01, 0], 0.05, 1e-4, 3, R2, I3)]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    t, (x, R), (q, qd, qdd) = sampled(plan)
    w = np.linalg.norm(so3_log(R[1:] @ np.swapaxes(R[:-1], 1, 2)), axis=1) / DT
    assert w.max() <= SLACK * LIM.angular_speed
    assert w.max() >= 0.8 * LIM.angular_speed
    assert plan.duration > math.radians(30) / LIM.angular_speed
    al = np.diff(w) / DT
    assert np.abs(al).max() <= SLACK * LIM.angular_acceleration
    assert np.abs(so3_log(R[-1] @ I3.T)).max() < 1e-9
    assert np.linalg.norm(x[-1] - [0.01, 0.01, 0]) < 1e-9


def test_trapezoidal_mode(model, setup):
    """jerk_limited=False: acceleration limited, no jerk limit, and faster."""
    b = [line([0, 0, 0], [0.04, 0, 0], 0.1, None, 1)]
    lt = mo.MotionLimits(jerk_limited=False)
    p_t = mo.plan_program(model, setup, b, lt, DT)
    p_j = mo.plan_program(model, setup, b, LIM, DT)
    assert p_t.duration < p_j.duration
    _, (x, _), _ = sampled(p_t)
    v, a, j = tip_fd(x)
    assert a.max() <= SLACK * LIM.acceleration
    assert j.max() > 5 * LIM.jerk
    assert v.max() == pytest.approx(0.1, rel=3e-3)


# --------------------------------------------------------- drive check ---

def test_drive_check_slows_the_feed_where_asked(model, setup):
    """A fake drive check that wants k = 2 wherever pₒ's X > 10 mm: the plan
    halves the speed there, and its own check then passes (k ≤ 1).
    """
    b = [line([0, 0, 0], [0.06, 0, 0], 0.1, None, 1)]
    x0 = setup.machine_origin[0] + 0.03

    def check(q, qd, qdd):
        v = np.linalg.norm(qd[:, :3], axis=1)
        return np.where(q[:, 0] > x0, np.maximum(1.0, v / 0.05), 1.0)

    plan = mo.plan_program(model, setup, b, LIM, DT, drive_check=check)
    free = mo.plan_program(model, setup, b, LIM, DT)
    t = np.arange(0, plan.duration, DT)
    q, qd, qdd = plan.sample(t)
    assert check(q, qd, qdd).max() <= 1.0 + 1e-3
    speed = np.linalg.norm(qd[:, :3], axis=1)
    assert speed[q[:, 0] < x0 - 0.005].max() > 0.095
    assert speed[q[:, 0] > x0].max() <= 0.05 * (1 + 1e-3)
    assert plan.duration > free.duration


def test_drive_check_infeasible_names_the_line(model, setup):
    b = [line([0, 0, 0], [0.01, 0, 0], 0.1, 1e-4, 7), line([0.01, 0, 0], [0.01, 0.01, 0], 0.1, None, 8)]
    with pytest.raises(mo.PlanError) as e:
        mo.plan_program(model, setup, b, LIM, DT, drive_check=lambda q, qd, qdd: np.full(len(q), 1e6))
    assert e.value.code == 'drive'
    assert e.value.source.line in (7, 8)
    assert str(e.value).startswith(f'{e.value.source.line}:1: ')


# --------------------------------------------------------------- errors --

def test_plan_errors(model, setup):
    with pytest.raises(mo.PlanError) as e:
        mo.plan_program(model, setup, [line([0, 0, 0], [0.01, 0, 0], n=1),
                                       line([0.02, 0, 0], [0.03, 0, 0], n=2)], LIM, DT)
    assert e.value.code == 'discontinuous' and e.value.source.line == 2
    with pytest.raises(mo.PlanError) as e:
        mo.plan_program(model, setup, [line([0, 0, 0], [2.0, 0, 0], n=3)], LIM, DT)
    assert e.value.code == 'unreachable' and e.value.source.line == 3
    with pytest.raises(mo.PlanError) as e:
        mo.plan_program(model, setup, [line([0, 0, 0], [0.01, 0, 0], F=-1.0, n=4)], LIM, DT)
    assert e.value.code == 'bad_block' and str(e.value).startswith('4:1: ')
    with pytest.raises(ValueError):
        mo.MotionLimits(jerk=0.0)


# ------------------------------------------------------------ execution --

def run(ex, n, dt=DT, hook=None):
    out = []
    for i in range(n):
        if hook:
            hook(i, ex)
        out.append(ex.step(dt))
    return [np.array(z) for z in zip(*out)]


def tip_of(setup, q, tool=np.zeros(3)):
    return setup.platform_to_tip(q[:, :3], kin.rotation_zxz(q[:, 3:]), tool)[0]


def test_execution_follows_the_plan(plans):
    _, plan = plans['small_arcs']
    ex = mo.Execution(plan, DT)
    n = int(plan.duration / DT) + 5
    q, qd, qdd = run(ex, n)
    assert ex.state == 'done' and ex.fraction == 1.0 and ex.remaining == 0.0
    qp, qdp, qddp = plan.sample(np.arange(1, n + 1) * DT)
    assert np.abs(q - qp).max() < 1e-9
    assert np.abs(qd - qdp).max() < 1e-6
    assert np.abs(qdd - qddp).max() < 1e-3


def test_override_halves_the_feed_within_limits(model, setup):
    b = [line([0, 0, 0], [0.06, 0, 0], 0.1, None, 1)]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    ex = mo.Execution(plan, DT)
    feeds = []

    def hook(i, ex):
        if i == 300:
            ex.set_override(0.5)
        feeds.append(ex.feed)

    q, _, _ = run(ex, int(plan.duration * 2 / DT) + 200, hook=hook)
    assert ex.state == 'done'
    x = tip_of(setup, q)
    v, a, j = tip_fd(x)
    assert a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk
    assert v[200:290].max() == pytest.approx(0.1, rel=3e-3)
    feeds = np.array(feeds)
    before = feeds[250]
    assert before == pytest.approx(0.1, rel=3e-3)
    settled = feeds[600:int(plan.duration / DT)]
    assert np.abs(settled[settled > 0.02] - 0.5 * before).max() < 1e-6
    assert np.abs(v[650:750] - 0.5 * before).max() < 1e-5
    assert np.linalg.norm(x[-1] - [0.06, 0, 0]) < 1e-9


def test_override_above_one_keeps_the_limits(model, setup):
    b = [line([0, 0, 0], [0.05, 0, 0], 0.1, None, 1), line([0.05, 0, 0], [0.05, 0.05, 0], 0.2, 1e-4, 2),
         line([0.05, 0.05, 0], [0, 0.05, 0], 0.2, None, 3)]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    ex = mo.Execution(plan, DT)
    ex.set_override(2.0)
    q, _, _ = run(ex, int(plan.duration / DT) + 100)
    assert ex.state == 'done'
    v, a, j = tip_fd(tip_of(setup, q))
    assert v.max() <= SLACK * LIM.feed_max
    assert v.max() > 0.15                                     # line 1 at F0.1 × 2
    assert a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk


def test_hold_stops_on_the_path_and_resume_finishes(plans, setup, model):
    blocks, plan = plans['small_arcs']
    ex = mo.Execution(plan, DT)
    states = []

    def hook(i, ex):
        if i == 1500:
            ex.hold()
        if i == 3500:
            assert ex.state == 'held' and ex.feed == 0.0
            ex.resume()
        states.append(ex.state)

    n = int(plan.duration / DT) + 3000
    q, qd, qdd = run(ex, n, hook=hook)
    assert 'holding' in states and 'held' in states
    assert ex.state == 'done'
    x = tip_of(setup, q)
    assert _dist_to_moves(x, blocks).max() <= 1e-4 * (1 + 1e-6) + 1e-9
    v, a, j = tip_fd(x)
    assert a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk
    assert np.abs(kin.strut_accelerations(model, q, qd, qdd)).max() <= SLACK * model.limits.strut_acceleration
    held = [i for i, s in enumerate(states) if s == 'held']
    assert np.ptp(q[held[0]:held[-1]], axis=0).max() == 0.0                  # stands still
    assert np.linalg.norm(x[-1] - blocks[-1].end) < 1e-9


def test_override_changes_during_blends_keep_the_limits(plans, setup):
    blocks, plan = plans['small_arcs']
    ex = mo.Execution(plan, DT)
    seq = {400: 0.3, 700: 1.7, 900: 0.0, 1300: 1.0, 1450: 2.0, 1600: 0.6}

    def hook(i, ex):
        if i in seq:
            ex.set_override(seq[i])

    q, _, _ = run(ex, 3000, hook=hook)
    x = tip_of(setup, q)
    v, a, j = tip_fd(x)
    assert v.max() <= SLACK * LIM.feed_max
    assert a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk
    assert _dist_to_moves(x, blocks).max() <= 1e-4 * (1 + 1e-6) + 1e-9


def test_abort_stops_then_aborted(model, setup):
    b = [line([0, 0, 0], [0.06, 0, 0], 0.1, None, 1)]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    ex = mo.Execution(plan, DT)

    def hook(i, ex):
        if i == 300:
            ex.abort()

    q, _, _ = run(ex, 3000, hook=hook)
    assert ex.state == 'aborted' and ex.feed == 0.0
    v, a, j = tip_fd(tip_of(setup, q))
    assert a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk
    assert 0 < ex.fraction < 1
    assert np.ptp(q[-500:], axis=0).max() == 0.0
    ex.resume()
    assert ex.state == 'aborted'


def test_pause_and_dwell(model, setup):
    b = [line([0, 0, 0], [0.01, 0, 0], 0.05, 1e-4, 1), Dwell(0.5, Source(2)),
         line([0.01, 0, 0], [0.02, 0, 0], 0.05, 1e-4, 3), Pause(source=Source(4)),
         line([0.02, 0, 0], [0.03, 0, 0], 0.05, 1e-4, 5), End(Source(6))]
    plan = mo.plan_program(model, setup, b, LIM, DT)
    info = plan.sample_info(np.arange(0, plan.duration, DT))
    assert (info['line'] == 2).sum() * DT == pytest.approx(0.5, abs=2e-3)
    ex = mo.Execution(plan, DT)
    lines = []
    for _ in range(int(plan.duration / DT) + 200):
        ex.step(DT)
        lines.append(ex.line)
        if ex.state == 'held':
            break
    assert ex.state == 'held' and ex.paused_at_line == 4
    q_held, _, _ = ex.step(DT)
    assert np.linalg.norm(tip_of(setup, q_held[None])[0] - [0.02, 0, 0]) < 1e-6
    for _ in range(100):
        assert ex.step(DT)[0].tolist() == q_held.tolist()
    ex.resume()
    assert ex.paused_at_line is None
    for _ in range(int(plan.duration / DT)):
        ex.step(DT)
    assert ex.state == 'done'
    assert 2 in lines and 3 in lines


# ---------------------------------------------------------- tool changes --
# G43 H / G49 between moves: the programmed point changes, the platform does not
# move; the next move's coordinates are the new tool's tip (LinuxCNC).

TOOL_CHANGES = """G21 G90 G94 G17 G61
G10 L2 P2 X0 Y0 Z0 A0 B0 C0
G55
G43 H1
G1 X10 Y0 Z-350 F3000
G1 X10 Y10 Z-345 A5
G43 H2
G1 X20 Y10 Z-440
G1 X20 Y20 Z-440 A0 B-5
G49
G1 X0 Y20 Z5
G1 X0 Y0 Z0 A0 B0 C0
M2
"""
#: the programmed ends: (X Y Z [mm], A B C [deg], tool) in G55 = M, and the lines each tool runs
TOOL_CHANGE_POINTS = [((10, 0, -350), (0, 0, 0), 1), ((10, 10, -345), (5, 0, 0), 1),
                      ((20, 10, -440), (5, 0, 0), 2), ((20, 20, -440), (0, -5, 0), 2),
                      ((0, 20, 5), (0, -5, 0), 0), ((0, 0, 0), (0, 0, 0), 0)]
TOOL_OF_LINE = {5: 1, 6: 1, 8: 2, 9: 2, 11: 0, 12: 0}


def parse_at_home(model, setup, text):
    """A program parsed from the home pose with no tool (as the executive does)."""
    from hexapod_control import gcode
    home = model.home_pose
    tip, R = setup.platform_to_tip(home[:3], kin.rotation_zxz(home[3:]), setup.tool_tip(0))
    return gcode.parse(text, setup, tip, R, 0)


@pytest.fixture(scope='module')
def tool_plan(model, setup):
    prog = parse_at_home(model, setup, TOOL_CHANGES)
    return prog, mo.plan_program(model, prog.setup, prog.blocks, LIM, DT)


def test_tool_changes_plan_with_a_continuous_platform(tool_plan, model, setup):
    prog, plan = tool_plan
    t, (x, R), (q, qd, qdd) = sampled(plan)
    info = plan.sample_info(t)
    assert set(info['line']) >= set(TOOL_OF_LINE)
    tools = np.array([setup.tool_tip(TOOL_OF_LINE.get(int(n), 0)) for n in info['line']])
    np.testing.assert_array_equal(info['tool'], tools)
    # the platform is continuous at every tick, the changes included: its finite-
    # difference speed is at most what the tip feed and the turning allow with the
    # longest tool (|ṗₒ| ≤ |v_tip| + |ω| |tool|), the struts' within their limits
    po = q[:, :3]
    lmax = max(np.linalg.norm(setup.tool_tip(n)) for n in (1, 2))
    v_po = np.linalg.norm(np.diff(po, axis=0), axis=1) / DT
    assert v_po.max() <= SLACK * (0.05 + LIM.angular_speed * lmax)
    ln = kin.strut_lengths(model, q)
    assert np.abs(np.diff(ln, axis=0)).max() / DT <= SLACK * model.limits.strut_speed
    assert np.abs(np.diff(ln, 2, axis=0)).max() / DT ** 2 <= SLACK * model.limits.strut_acceleration
    assert np.abs(kin.strut_rates(model, q, qd)).max() <= SLACK * model.limits.strut_speed
    assert np.abs(kin.strut_accelerations(model, q, qd, qdd)).max() <= SLACK * model.limits.strut_acceleration
    assert np.all(np.abs(np.diff(q[:, 3:], axis=0)) < 1e-2)               # one Euler branch, no jump
    # at each change the platform stands still: the ticks around it move it < 1 µm
    for k in np.flatnonzero(np.diff(info['line']) != 0):
        a, b = int(info['line'][k]), int(info['line'][k + 1])
        if TOOL_OF_LINE[a] != TOOL_OF_LINE.get(b, TOOL_OF_LINE[a]):
            assert np.linalg.norm(po[k + 3] - po[k - 2]) < 1e-6
            assert info['feed'][k - 2:k + 3].max() < 1e-3
    # Plan.tip (and its feed) is the tip of the tool in use at each time
    p_chk, R_chk = setup.platform_to_tip(po, kin.rotation_zxz(q[:, 3:]), tools)
    assert np.abs(x - p_chk).max() < 1e-9 and np.abs(R - R_chk).max() < 1e-9
    # per tool, the tip's finite differences keep the feed, acceleration and jerk
    for n in (1, 2, 0):
        m = np.isin(info['line'], [k for k, v in TOOL_OF_LINE.items() if v == n])
        i0, i1 = np.flatnonzero(m)[[0, -1]]
        xs = setup.platform_to_tip(po[i0:i1 + 1], kin.rotation_zxz(q[i0:i1 + 1, 3:]), setup.tool_tip(n))[0]
        v, a, j = tip_fd(xs)
        assert v.max() <= SLACK * 0.05 and a.max() <= SLACK * LIM.acceleration and j.max() <= SLACK * LIM.jerk
        assert v.max() > 0.9 * 0.05                                        # and F is reached


def test_tool_changes_land_each_tip_on_its_programmed_points(tool_plan, setup):
    """Each programmed end (G61: reached at rest) is reached by the platform pose that
    puts THAT move's tool tip there, computed here by Setup.tip_to_platform.
    """
    prog, plan = tool_plan
    t, _, (q, _, _) = sampled(plan)
    RW = kin.rotation_zxz(q[:, 3:])
    for p, abc, n in TOOL_CHANGE_POINTS:
        po, Rw = setup.tip_to_platform(np.array(p, float) * 1e-3, rotation_abc(np.radians(abc)),
                                       setup.tool_tip(n))
        d = np.linalg.norm(q[:, :3] - po, axis=1) + np.abs(RW - Rw).max((1, 2))
        assert d.min() <= 1e-9, (p, n)
    np.testing.assert_allclose(q[-1], q[0], atol=1e-9)                    # back home, no tool


def test_tool_change_stops_a_blended_run(model, setup):
    """Collinear G64 moves run through without slowing; a G43 H between two of them
    is an exact stop (the tip jumps there): the feed is ~0 at the change.
    """
    def junction_feed(text, line_before):
        prog = parse_at_home(model, setup, text)
        plan = mo.plan_program(model, prog.setup, prog.blocks, LIM, DT)
        t = np.arange(0.0, plan.duration, DT)
        info = plan.sample_info(t)
        k = int(np.flatnonzero(info['line'] == line_before)[-1])
        return info['feed'][k - 3:k + 4].min(), plan, t

    head = 'G21 G90 G94 G64 P0.1\nG10 L2 P2 X0 Y0 Z0\nG55\nG43 H1\n'
    f_run, _, _ = junction_feed(head + 'G1 X10 Y0 Z-350 F3000\nG1 X20\nG1 X30\nM2\n', 6)
    assert f_run > 0.95 * 0.05                                             # blended: full feed
    f_chg, plan, t = junction_feed(head + 'G1 X10 Y0 Z-350 F3000\nG1 X20\nG43 H2\nG1 X30\nM2\n', 6)
    assert f_chg < 1e-3 * 0.05
    # tool 1's tip came to rest on X20 (1e-9 m), then the platform went on with tool 2
    q = plan.sample(t)[0]
    x1 = setup.platform_to_tip(q[:, :3], kin.rotation_zxz(q[:, 3:]), setup.tool_tip(1))[0]
    assert np.linalg.norm(x1 - [0.02, 0.0, -0.35], axis=1).min() <= 1e-9
    x2 = setup.platform_to_tip(q[-1:, :3], kin.rotation_zxz(q[-1:, 3:]), setup.tool_tip(2))[0]
    np.testing.assert_allclose(x2[0], [0.03, 0.0, -0.45], atol=1e-9)


def test_a_tool_change_that_moves_the_platform_is_refused(model, setup):
    """The tip continuous across a change of tool means a platform jump of the tool
    difference: refused as discontinuous, with the line.
    """
    t1, t2 = setup.tool_tip(1), setup.tool_tip(2)
    b = [line([0, 0, -0.35], [0.01, 0, -0.35], n=4, tool=t1),
         line([0.01, 0, -0.35], [0.02, 0, -0.35], n=6, tool=t2)]
    with pytest.raises(mo.PlanError) as e:
        mo.plan_program(model, setup, b, LIM, DT)
    assert e.value.code == 'discontinuous' and e.value.source.line == 6
    assert 'tool change' in e.value.reason and '100 mm' in e.value.reason
    # the same change with the next move starting at the new tool's tip plans
    b[1] = line([0.01, 0, -0.45], [0.02, 0, -0.45], n=6, tool=t2)
    assert mo.plan_program(model, setup, b, LIM, DT).duration > 0
