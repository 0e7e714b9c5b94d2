"""The motion executive (hexapod_control.executive) call by call, no process:
targets (accept, queue, refuse, reach), the refusal rules between targets and
programs, the feed override's range."""
import math

import numpy as np
import pytest

from hexapod_control import executive as exe
from hexapod_control import kinematics as kin
from hexapod_control.model import load_model
from hexapod_control.trajectory import LinearMove

T = 0.001
NS = int(T * 1e9)


@pytest.fixture(scope='module')
def model():
    return load_model()


def run_until_idle(ex, max_ticks=100000):
    """Advance one period at a time until no motion runs; the setpoints."""
    out = [ex.advance(0)]
    for _ in range(max_ticks):
        if not ex.busy:
            return out
        out.append(ex.advance(NS))
    raise AssertionError('the motion did not end')


def test_a_target_is_reached_on_the_linear_move_and_reported(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T, exe.TargetLimits(), sample_block=64)
    goal = home + np.array([0.05, -0.02, 0.03, 0.0, 0.05, 0.0])
    st = ex.submit_target(goal, 123)
    assert (st.state, st.seq, st.stamp_ns) == (exe.MOVING, 1, 123)
    move = LinearMove(home, goal, 0.2, 1.0, 0.5, 2.0)
    sp = run_until_idle(ex)
    q = np.array([s[0] for s in sp])
    # every tick is the move sampled at k * T (the grid of the control period)
    k = np.arange(len(q))
    ref = move.sample(np.minimum(k * T, move.duration))[0]
    np.testing.assert_allclose(q[:-1], ref[:-1], atol=1e-12)
    np.testing.assert_allclose(q[-1], goal, atol=1e-12)
    # strut setpoints are the inverse kinematics of the same q
    np.testing.assert_allclose(sp[len(sp) // 2][3], kin.strut_lengths(model, q[len(sp) // 2]), atol=1e-12)
    states = [e.state for e in ex.take_events()]
    assert states == [exe.MOVING, exe.DONE]
    np.testing.assert_allclose(ex.hold, goal, atol=1e-12)


def test_a_second_target_queues_and_the_newest_wins(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    a = home + np.array([0.05, 0, 0, 0, 0, 0])
    b = home + np.array([0.0, 0.05, 0, 0, 0, 0])
    c = home + np.array([0.0, 0.0, 0.05, 0, 0, 0])
    ex.submit_target(a, 1)
    for _ in range(10):
        ex.advance(NS)
    assert ex.submit_target(b, 2).state == exe.QUEUED
    assert ex.submit_target(c, 3).state == exe.QUEUED       # replaces b
    run_until_idle(ex)
    np.testing.assert_allclose(ex.hold, c, atol=1e-12)
    done = [e for e in ex.take_events() if e.state == exe.DONE]
    assert [e.seq for e in done] == [1, 3]


def _serve_offers(ex, ticks, plans, offers=()):
    """Real-time use of the executive as ik_node makes it: per tick, the
    offers due at that tick, the tick, then the plan the executive asks for
    (run at once here, as if the planner thread were instantaneous); the
    number of plans is appended to ``plans``."""
    offers = dict(offers)
    for k in range(ticks):
        if k in offers:
            goal, stamp = offers[k]
            assert ex.offer_target(goal, stamp).state in (exe.QUEUED, exe.REJECTED)
        ex.advance(NS)
        job = ex.target_job()
        if job is not None:
            plans.append(job)
            ex.install_target(job, ex.plan_target(job))
        if not ex.busy and k > max(offers, default=0):
            return k
    raise AssertionError('the motion did not end')


def test_rapid_fire_targets_are_coalesced_and_the_last_one_is_reached(model):
    """100 targets a second (one per 10 ticks) for a second: the executive
    plans a handful, never one per target, and ends at the last target."""
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    rng = np.random.default_rng(3)
    goals = [home + rng.uniform(-1, 1, 6) * 0.02 for _ in range(100)]
    plans = []
    _serve_offers(ex, 200000, plans, {10 * i: (g, i + 1) for i, g in enumerate(goals)})
    np.testing.assert_allclose(ex.hold, goals[-1], atol=1e-12)
    assert len(plans) < 20, len(plans)
    done = [e.seq for e in ex.take_events() if e.state == exe.DONE]
    assert done[-1] == 100 and len(done) == len(set(done))


def test_an_offered_target_is_planned_from_where_the_queue_then_ends(model):
    """A plan made while the queue moved on (the queued move became the
    running one) is not used: the target is offered again and planned from
    the new end, so no move starts away from the previous one's end."""
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    a = home + np.array([0.01, 0, 0, 0, 0, 0])
    b = home + np.array([0.0, 0.01, 0, 0, 0, 0])
    ex.offer_target(a, 1)
    job = ex.target_job()
    ex.install_target(job, ex.plan_target(job))              # a runs
    ex.offer_target(b, 2)
    job = ex.target_job()                                    # planned from a's end
    assert np.allclose(job[0], a)
    stale = (home, *job[1:])                                 # as if planned from elsewhere
    ex.planning_job = stale
    assert ex.install_target(stale, ex.plan_target(stale)) is None
    job = ex.target_job()
    assert job is not None and np.allclose(job[0], a)        # offered again, from a's end
    ex.install_target(job, ex.plan_target(job))
    _serve_offers(ex, 100000, [])
    np.testing.assert_allclose(ex.hold, b, atol=1e-12)


def test_offers_block_programs_and_a_program_blocks_offers(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    ex.offer_target(home + np.array([0.01, 0, 0, 0, 0, 0]), 1)
    assert ex.busy
    unplanned = exe.Executive(model, home, T)
    assert not unplanned.busy
    # an unplanned offer makes the executive busy for a program (refused BUSY)
    st = ex.begin_program('G1 X1 F100\nM2\n')
    assert st is not None and st.state == exe.REJECTED


def test_an_unreachable_offered_target_is_rejected_with_its_own_seq(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    st = ex.offer_target(home + np.array([0.8, 0, 0, 0, 0, 0]), 5)
    assert st.state == exe.QUEUED
    job = ex.target_job()
    st = ex.install_target(job, ex.plan_target(job))
    assert (st.state, st.reason, st.seq) == (exe.REJECTED, exe.TARGET_STEP_TOO_LARGE, 1)
    assert not ex.busy and np.allclose(ex.hold, home)


@pytest.mark.parametrize('offset, code', [
    ([0.8, 0, 0, 0, 0, 0], exe.TARGET_STEP_TOO_LARGE),     # beyond max_target_distance
    ([0, 0, 0, 0, 0, 1.2], exe.TARGET_STEP_TOO_LARGE),     # beyond max_target_rotation
])
def test_a_refused_target_leaves_the_motion_untouched(model, offset, code):
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    st = ex.submit_target(home + np.array(offset), 7)
    assert (st.state, st.reason) == (exe.REJECTED, code)
    assert not ex.busy and ex.rejected == 1
    np.testing.assert_array_equal(ex.advance(NS)[0], home)


def test_an_unreachable_end_pose_is_refused_with_the_check_pose_code(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T, exe.TargetLimits(max_target_distance=5.0))
    st = ex.submit_target(home + np.array([0, 2.0, 0, 0, 0, 0]), 1)
    assert st.state == exe.REJECTED
    assert st.reason == kin.check_pose(model, home + np.array([0, 2.0, 0, 0, 0, 0]))[0].code


def test_programs_are_refused_while_a_target_moves_and_when_unconfigured(model):
    home = model.home_pose
    ex = exe.Executive(model, home, T)
    st = ex.submit_program('G1 X1 F100\n')
    assert (st.state, st.reason, st.kind) == (exe.REJECTED, exe.PLAN_FAILED, 'program')
    assert st.program == exe.program_id('G1 X1 F100\n')
    ex.setup, ex.motion_limits = object(), object()
    ex.submit_target(home + np.array([0.01, 0, 0, 0, 0, 0]), 1)
    st = ex.submit_program('G1 X1 F100\n')
    assert (st.state, st.reason) == (exe.REJECTED, exe.BUSY)
    assert ex.program is None


@pytest.mark.parametrize('value, ok', [(0.0, True), (0.5, True), (2.0, True), (2.0001, False),
                                       (-0.1, False), (math.nan, False), (math.inf, False)])
def test_feed_override_range(model, value, ok):
    ex = exe.Executive(model, model.home_pose, T)
    refused = ex.set_override(value)
    assert (refused is None) == ok
    assert ex.override == (value if ok else 1.0)
    if not ok:
        assert refused.reason == exe.BAD_OVERRIDE


def test_program_controls_without_a_program_say_so(model):
    ex = exe.Executive(model, model.home_pose, T)
    for fn in (ex.hold_program, ex.resume_program, ex.abort_program):
        ok, why = fn()
        assert not ok and 'no program' in why


def test_program_id_is_the_sha256_prefix():
    import hashlib
    assert exe.program_id('G0 X0\n') == hashlib.sha256(b'G0 X0\n').hexdigest()[:12]


def test_a_program_runs_at_the_override_set_before_it(model):
    """Override 0.5 set while idle: the program's commanded speed never exceeds
    half its F, from the first tick (no ramp from 1.0 at the start)."""
    from hexapod_control import motion
    from hexapod_control.toolpath import load_setup
    limits = motion.MotionLimits()
    ex = exe.Executive(model, model.home_pose, T, setup=load_setup(), motion_limits=limits)
    assert ex.set_override(0.5) is None
    text = ('G21 G90 G94 G17 G49 G61\nG10 L2 P2 X0 Y0 Z0 A0 B0 C0\nG55\n'
            'G1 X60 Y0 Z0 F6000\nG1 X0\nM2\n')
    st = ex.submit_program(text)
    assert st.state == exe.RUNNING, st
    sp = run_until_idle(ex)
    v = np.array([np.linalg.norm(s[1][:3]) for s in sp])
    assert float(v.max()) == pytest.approx(0.05, rel=0.01)        # 6000 mm/min × 0.5
    assert ex.status.state == exe.DONE
    np.testing.assert_allclose(ex.hold, model.home_pose, atol=1e-9)


def test_a_program_with_tool_changes_runs_to_done_without_a_jump(model):
    """G43 H1 / G43 H2 / G49 between moves: the program is accepted and runs; the
    setpoints never jump (strut lengths move within the strut speed per tick)."""
    from hexapod_control import motion
    from hexapod_control.toolpath import load_setup
    ex = exe.Executive(model, model.home_pose, T, setup=load_setup(), motion_limits=motion.MotionLimits())
    text = ('G21 G90 G94 G61\nG10 L2 P2 X0 Y0 Z0 A0 B0 C0\nG55\nG43 H1\nG1 X20 Y0 Z-350 F6000\n'
            'G43 H2\nG1 X20 Y20 Z-450\nG49\nG1 X0 Y0 Z0\nM2\n')
    st = ex.submit_program(text)
    assert st.state == exe.RUNNING, st
    sp = run_until_idle(ex)
    assert ex.status.state == exe.DONE
    ln = np.array([s[3] for s in sp])
    assert np.abs(np.diff(ln, axis=0)).max() <= T * model.limits.strut_speed * 1.01
    np.testing.assert_allclose(ex.hold, model.home_pose, atol=1e-9)


# ---------------------------------------------- start from the machine's pose --

S = 1_000_000_000          # ns per s


def _gate(model, t0=100.0):
    return exe.StartGate(model, timeout=2.0, max_age=0.5, max_lead=1.0, t0=t0)


def test_a_waiting_executive_publishes_nothing_and_refuses_requests(model):
    """wait_for_start: no setpoint (advance -> None), targets and programs
    refused NOT_STARTED (counted), until start_at; the start pose is never a
    setpoint."""
    home = model.home_pose
    ex = exe.Executive(model, home, T, wait_for_start=True)
    assert ex.status.state == exe.WAITING and not ex.started
    assert ex.advance(0) is None and ex.advance(NS) is None
    st = ex.submit_target(home + np.array([0.01, 0, 0, 0, 0, 0]), 5)
    assert (st.state, st.reason, st.stamp_ns) == (exe.REJECTED, exe.NOT_STARTED, 5)
    ex.setup, ex.motion_limits = object(), object()           # configured: still refused
    st = ex.submit_program('G1 X1 F100\n')
    assert (st.state, st.reason, st.kind) == (exe.REJECTED, exe.NOT_STARTED, 'program')
    assert ex.rejected == 2 and not ex.busy and ex.pending is None


def test_start_at_begins_at_the_measured_pose_at_rest_and_moves_from_there(model):
    home = model.home_pose
    measured = home + np.array([0.031, -0.012, 0.007, 0.0, 0.004, -0.002])
    ex = exe.Executive(model, home, T, wait_for_start=True)
    st = ex.start_at(measured)
    assert st.state == exe.IDLE and 'measured pose' in st.text
    q, qd, qdd, l, ld, ldd = ex.advance(NS)
    np.testing.assert_array_equal(q, measured)                # not the start pose
    assert not np.any(qd) and not np.any(qdd) and not np.any(ld) and not np.any(ldd)
    np.testing.assert_allclose(l, kin.strut_lengths(model, measured), atol=1e-15)
    # a target's move starts at the measured pose (the same LinearMove)
    goal = measured + np.array([0.02, 0, 0, 0, 0, 0])
    assert ex.submit_target(goal, 1).state == exe.MOVING
    move = LinearMove(measured, goal, 0.2, 1.0, 0.5, 2.0)
    np.testing.assert_allclose(ex.advance(NS)[0], move.sample(np.array([T]))[0][0], atol=1e-12)
    with pytest.raises(ValueError, match='started already'):
        ex.start_at(home)


def test_start_at_refuses_an_unreachable_pose(model):
    ex = exe.Executive(model, model.home_pose, T, wait_for_start=True)
    with pytest.raises(ValueError, match='not a reachable pose'):
        ex.start_at(model.home_pose + np.array([0, 2.0, 0, 0, 0, 0]))
    assert not ex.started and ex.advance(NS) is None


def test_the_start_gate_accepts_a_fresh_reachable_estimate_and_stays_open(model):
    home = model.home_pose
    g = _gate(model)
    assert not g.open and not g.timed_out(101.0)
    q = home + np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.001])
    now = 50 * S
    assert g.offer(q, now - S // 4, now) is None              # 0.25 s old: fresh
    assert g.open
    np.testing.assert_array_equal(g.pose, q)
    q[0] = 9.0                                                # the caller's array: copied
    assert g.pose[0] == pytest.approx(home[0] + 0.01)
    # later offers change nothing, and an open gate never times out
    assert g.offer(home, now, now) is None
    assert g.pose[0] == pytest.approx(home[0] + 0.01)
    assert not g.timed_out(1e9) and g.offered == 1


@pytest.mark.parametrize('offset_s, code', [
    (-0.5001, exe.ESTIMATE_STALE),                            # older than max_age
    (-30.0, exe.ESTIMATE_STALE),                              # a recording's, a dead node's
    (1.0001, exe.ESTIMATE_AHEAD),                             # beyond max_lead
])
def test_the_start_gate_refuses_an_estimate_that_is_not_fresh(model, offset_s, code):
    g = _gate(model)
    now = 50 * S
    refused = g.offer(model.home_pose, now + int(offset_s * S), now)
    assert refused is not None and refused[0] == code, refused
    assert not g.open and g.refused == 1 and g.last_refusal == refused
    # the edges are fresh
    assert g.offer(model.home_pose, now - S // 2, now) is None


@pytest.mark.parametrize('q_fn, code', [
    (lambda h: h + np.array([0, 2.0, 0, 0, 0, 0]), None),                 # beyond the stroke
    (lambda h: np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0]), None),           # θ = 0: singular
    (lambda h: np.where(np.arange(6) == 2, np.nan, h), exe.ESTIMATE_PREFIX + 'NON_FINITE'),
    (lambda h: h[:5], exe.ESTIMATE_NON_FINITE),
])
def test_the_start_gate_refuses_an_estimate_that_is_not_a_pose_to_start_from(model, q_fn, code):
    """Unreachable, singular, non-finite or malformed: refused with the
    check_pose code behind ESTIMATE_ (the same code kinematics gives)."""
    q = q_fn(model.home_pose)
    if code is None:
        code = exe.ESTIMATE_PREFIX + kin.check_pose(model, q)[0].code
    g = _gate(model)
    now = 50 * S
    refused = g.offer(q, now, now)
    assert refused is not None and refused[0] == code, refused
    assert not g.open


def test_the_start_gate_times_out_says_why_and_still_accepts_afterwards(model):
    """The timeout is a fault to report (the message names START_TIMEOUT and
    the last refusal), not the end of the wait: a good estimate after it
    still opens the gate."""
    g = _gate(model, t0=100.0)
    assert not g.timed_out(102.0) and g.timed_out(102.01)
    m = g.message(102.5)
    assert exe.START_TIMEOUT in m and 'no pose_estimate received' in m and 'NOT_STARTED' in m
    now = 50 * S
    g.offer(model.home_pose, now - 3 * S, now)
    m = g.message(103.0)
    assert exe.ESTIMATE_STALE in m and '1 pose_estimate(s) refused' in m, m
    assert 'START_TIMEOUT' not in g.message(101.0)            # before the timeout: waiting only
    assert g.offer(model.home_pose, now, now) is None
    assert g.open and not g.timed_out(200.0) and 'started at the measured pose' in g.message(200.0)


def test_the_start_timeout_is_reported_once_per_reason(model):
    """timeout_report: nothing before the timeout; then the message once, and
    again only when the reason (the last refusal's code) changes."""
    g = _gate(model, t0=100.0)
    assert g.timeout_report(101.0) is None                       # waiting, not a fault yet
    first = g.timeout_report(102.5)
    assert first is not None and exe.START_TIMEOUT in first and 'no pose_estimate' in first
    assert g.timeout_report(103.0) is None and g.timeout_report(150.0) is None
    now = 50 * S
    g.offer(model.home_pose, now - 3 * S, now)                    # stale: a new reason
    m = g.timeout_report(151.0)
    assert m is not None and exe.ESTIMATE_STALE in m
    g.offer(model.home_pose, now - 4 * S, now)                    # the same reason again
    assert g.timeout_report(152.0) is None
    g.offer(model.home_pose, now + 3 * S, now)                    # another one
    assert exe.ESTIMATE_AHEAD in g.timeout_report(153.0)
    assert g.offer(model.home_pose, now, now) is None             # started: no fault
    assert g.timeout_report(200.0) is None


@pytest.mark.parametrize('start_from, sim_time, wait', [
    ('estimate', False, True), ('estimate', True, True),
    ('start_pose', False, False), ('start_pose', True, False),
    ('auto', False, True), ('auto', True, False),
])
def test_where_the_executive_starts(start_from, sim_time, wait):
    assert exe.waits_for_estimate(start_from, sim_time) is wait
    assert start_from in exe.START_FROM


def test_where_the_executive_starts_refuses_an_unknown_choice():
    with pytest.raises(ValueError, match='start_from'):
        exe.waits_for_estimate('home', False)


def test_target_limits_from_parameters():
    from types import SimpleNamespace
    p = SimpleNamespace(linear_speed=0.1, linear_acceleration=0.5, angular_speed=0.3,
                        angular_acceleration=1.5, max_target_distance=0.4,
                        max_target_rotation=0.9, path_samples=50, feed_max=1.0)
    assert exe.TargetLimits.from_params(p) == exe.TargetLimits(0.1, 0.5, 0.3, 1.5, 0.4, 0.9, 50)


@pytest.mark.parametrize('sim_time, max_step_ns', [(True, 10 * NS), (False, S)])
def test_servo_ticks_advance_repeat_and_refuse(sim_time, max_step_ns):
    """The first tick advances by 0; later ones by the clock's increment; the
    time of the last advancing tick again is a repeat (nothing moves); a tick
    back or too far ahead is refused and moves nothing."""
    st = exe.ServoTicks(T, sim_time)
    assert st.guard.max_step_ns == max_step_ns
    assert st.last_ns is None and st.count == 0
    t = 5 * S
    assert st.step(t) == exe.ADVANCE and st.dt_ns == 0 and st.count == 1 and st.last_ns == t
    assert st.step(t + NS) == exe.ADVANCE and st.dt_ns == NS and st.count == 2
    assert st.step(t + NS) == exe.REPEAT and st.count == 2 and st.last_ns == t + NS
    # nothing to repeat (the last tick's setpoint is not at hand): a new tick by 0
    assert st.step(t + NS, repeatable=False) == exe.ADVANCE and st.dt_ns == 0 and st.count == 3
    assert st.step(t) == exe.REFUSED and st.backwards and 'went back' in st.guard.reason
    assert st.step(t + 2 * NS + max_step_ns) == exe.REFUSED and not st.backwards
    assert 'jumped' in st.guard.reason
    assert st.count == 3 and st.last_ns == t + NS
    assert st.step(t + 3 * NS) == exe.ADVANCE and st.dt_ns == 2 * NS


def test_servo_ticks_adopt_a_restarted_clock():
    """A new timeline (a restarted simulation) is adopted after the guard's
    run of agreeing ticks: that tick advances by 0, then the motion goes on."""
    st = exe.ServoTicks(T, True)
    st.step(100 * S)
    kinds = [st.step(k * NS) for k in range(1, st.guard.adopt_after + 1)]
    assert kinds[:-1] == [exe.REFUSED] * (st.guard.adopt_after - 1)
    assert kinds[-1] == exe.ADVANCE and st.dt_ns == 0
    assert st.step((st.guard.adopt_after + 1) * NS) == exe.ADVANCE and st.dt_ns == NS


def test_servo_ticks_decimate_the_pose():
    st = exe.ServoTicks(T, True)
    due = []
    for k in range(12):
        st.step(k * NS)
        due.append(st.pose_due(5))
    assert [k for k, d in enumerate(due) if d] == [0, 5, 10]          # the first, then every 5th
    st.step(11 * NS)                                                   # a repeat: still tick 12
    assert not st.pose_due(5) and st.pose_due(11)


def _poll_until(planner, want, timeout=120.0):
    """planner.poll() until it returned ``want`` results; all of them."""
    import time
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < want and time.monotonic() < deadline:
        got += planner.poll()
        time.sleep(0.005)
    assert len(got) >= want, got
    return got


def test_background_planner_starts_a_program_and_restores_the_switch_interval(model):
    """A program planned on the thread: poll() starts it (running) and, once
    nothing is planned, the interpreter's switch interval is what it was."""
    import sys
    from hexapod_control import motion
    from hexapod_control.toolpath import load_setup
    ex = exe.Executive(model, model.home_pose, T, setup=load_setup(),
                       motion_limits=motion.MotionLimits())
    before = sys.getswitchinterval()
    planner = exe.BackgroundPlanner(ex, switch_interval=before / 4)
    try:
        text = 'G21 G90 G61\nG10 L2 P2 X0 Y0 Z0 A0 B0 C0\nG55\nG1 X5 F600\nM2\n'
        assert ex.begin_program(text) is None
        planner.submit_program(text)
        assert sys.getswitchinterval() == pytest.approx(before / 4)
        [(topic, st, err)] = _poll_until(planner, 1)
        assert (topic, st.state, err) == ('program', exe.RUNNING, None), st
        assert sys.getswitchinterval() == pytest.approx(before)
        run_until_idle(ex)
        assert ex.status.state == exe.DONE
    finally:
        planner.close()
    assert sys.getswitchinterval() == pytest.approx(before)


def test_background_planner_turns_a_planner_bug_into_a_rejection(model, monkeypatch):
    """A planner that raises: the program is rejected as INTERNAL_PLANNING_ERROR
    and the exception is handed back for the node to report; nothing moves."""
    from hexapod_control import motion
    from hexapod_control.toolpath import load_setup
    ex = exe.Executive(model, model.home_pose, T, setup=load_setup(),
                       motion_limits=motion.MotionLimits())

    def broken(text):
        raise ZeroDivisionError('a planner bug')
    monkeypatch.setattr(ex, 'prepare_program', broken)
    planner = exe.BackgroundPlanner(ex)
    try:
        text = 'G21 G90\nG1 X5 F600\nM2\n'
        assert ex.begin_program(text) is None
        planner.submit_program(text)
        [(topic, st, err)] = _poll_until(planner, 1)
        assert topic == 'program' and st.state == exe.REJECTED
        assert st.reason == exe.INTERNAL_PLANNING_ERROR and 'a planner bug' in st.text, st
        assert isinstance(err, ZeroDivisionError)
        assert not ex.busy
    finally:
        planner.close()


def test_background_planner_plans_offered_targets_and_the_last_one_is_reached(model):
    """offer_target (real time) + poll() after each tick: the targets are
    planned on the thread and installed between ticks; the newest is reached."""
    import time
    ex = exe.Executive(model, model.home_pose, T)
    planner = exe.BackgroundPlanner(ex)
    goals = [model.home_pose + np.array([0.002 * k, 0, 0, 0, 0, 0]) for k in (1, 2, 3)]
    try:
        for k, g in enumerate(goals):
            assert ex.offer_target(g, k + 1).state == exe.QUEUED
        seen = []
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            ex.advance(NS)
            seen += planner.poll()
            if not ex.busy and ex.inbox is None and planner.target is None and seen:
                break
            time.sleep(0.0005)
        assert all(t == 'pose_target' and e is None for t, _, e in seen), seen
        assert any(s.state == exe.MOVING for _, s, _ in seen), seen
        np.testing.assert_allclose(ex.hold, goals[-1], atol=1e-9)
    finally:
        planner.close()


def test_warm_up_leaves_the_executive_as_it_was(model):
    from hexapod_control import motion
    from hexapod_control.toolpath import load_setup
    ex = exe.Executive(model, model.home_pose, T, setup=load_setup(),
                       motion_limits=motion.MotionLimits())
    before = (ex.status, ex.seq, ex.hold.copy(), ex.busy)
    ex.warm_up()
    assert (ex.status, ex.seq, ex.busy) == (before[0], before[1], before[3])
    np.testing.assert_array_equal(ex.hold, before[2])
