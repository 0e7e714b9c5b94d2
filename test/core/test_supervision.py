"""feedforward_node's rules without a process (supervision.py): the setpoint
gate, stamp synchronisation, latest-mode extrapolation, the term selection,
the following-error supervisor and its reset, called one step at a time.
"""
import time

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from hexapod_control import control
from hexapod_control import conversions as cv
from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control import supervision as sv
from hexapod_control.timing import Watchdog, WindowStats

T = 0.001                       # control period [s]
P = 1_000_000                   # one period [ns]
T0 = 1_000_000_000_000          # a stamp [ns]; the gate's clock reads it too
STEP, ROT = 0.001, 0.004        # step bound per period [m], [rad]
Z = np.zeros(6)
LIM = 0.005                     # following-error limit [m]


def _gate(model, age=None):
    return sv.SetpointGate(model, cv.StampGuard(), T, STEP, ROT, age)


def _moved(model, dx=0.0, da=0.0, dy=0.0):
    return model.home_pose + np.array([dx, dy, 0.0, 0.0, 0.0, da])


def _tripping(model):
    """A pose 8 mm up: within the step bound 9 periods on, > LIM away in strut length."""
    q = _moved(model, dy=8 * STEP)
    dl = kin.strut_lengths(model, q) - kin.strut_lengths(model, model.home_pose)
    assert np.abs(dl).max() > LIM
    return q


def _take(gate, stamp, q, now=None):
    return gate.take(stamp, q, Z + 0.1, Z + 0.2, stamp if now is None else now)


# ------------------------------------------------------------- the gate ----

@pytest.mark.parametrize('gap, moved, jump', [
    (1, 0.9, False), (1, 1.1, True),           # one period: the bound itself
    (0, 1.1, True), (0.5, 0.9, False),         # under one period: counted as one
    (3, 2.9, False), (3, 3.1, True),           # scaled by the stamp gap
    (10, 9.9, False), (10, 10.1, True),
    (40, 10.1, True), (40, 9.9, False),        # at most MAX_GAP_PERIODS
])
@pytest.mark.parametrize('axis', ['position', 'rotation'])
def test_step_bound_scales_with_the_stamp_gap_up_to_max_gap_periods(model, gap, moved, jump, axis):
    assert sv.MAX_GAP_PERIODS == 10
    gate = _gate(model)
    _take(gate, T0, model.home_pose)
    q = (_moved(model, dx=moved * STEP) if axis == 'position'
         else _moved(model, da=moved * ROT))
    sp, why = _take(gate, T0 + int(gap * P), q)
    assert (why is not None) == jump, why
    assert_array_equal(sp[0], model.home_pose if jump else q)


def test_an_accepted_setpoint_carries_its_strut_lengths(model):
    gate = _gate(model)
    q = _moved(model, dx=0.01)
    sp, jump = _take(gate, T0, q)                  # the first: no step check
    assert jump is None and gate.last is sp and gate.guard.last == T0
    assert_array_equal(sp[0], q)
    assert_array_equal(sp[1], Z + 0.1)
    assert_array_equal(sp[2], Z + 0.2)
    assert_allclose(sp[3], kin.strut_lengths(model, q), rtol=0, atol=1e-15)


def _far_pose(model):
    q = model.home_pose + np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    lo, hi = model.strut.length_range
    l = kin.strut_lengths(model, q)
    assert l.max() > hi or l.min() < lo            # outside the stroke, reachable or not
    return q


def test_strut_lengths_outside_the_stroke_are_refused(model):
    gate = _gate(model)
    with pytest.raises(cv.InputError) as e:
        _take(gate, T0, _far_pose(model))
    assert e.value.code == sv.SETPOINT_OUT_OF_RANGE
    assert gate.last is None and gate.guard.last is None


@pytest.mark.parametrize('case, code', [
    ('out_of_range', sv.SETPOINT_OUT_OF_RANGE),  # near in the step, outside the stroke
    ('stale_jump', sv.SETPOINT_JUMP),            # a jump stamped before the last: nothing to hold
    ('backwards', cv.STAMP_BACKWARDS),
    ('ahead', cv.STAMP_AHEAD),
    ('stale', cv.STAMP_STALE),
])
def test_a_refused_setpoint_changes_nothing(model, case, code):
    gate = _gate(model, age=WindowStats())
    sp0, _ = _take(gate, T0, model.home_pose)
    stamp, q, now = T0 + P, _moved(model, dx=0.5 * STEP), T0 + P
    if case == 'out_of_range':
        gate.max_step = 10.0                     # let the far pose through the step check
        q = _far_pose(model)
    elif case == 'stale_jump':
        stamp, q = T0 - P, _moved(model, dx=5 * STEP)
    elif case == 'backwards':
        stamp = T0 - P
    elif case == 'ahead':
        stamp = now + 2 * 1_000_000_000          # beyond the 1 s lead
    else:
        now = stamp + 11 * 1_000_000_000         # beyond the 10 s age
    with pytest.raises(cv.InputError) as e:
        _take(gate, stamp, q, now)
    assert e.value.code == code
    assert gate.last is sp0 and gate.guard.last == T0
    gate.max_step = STEP
    sp, jump = _take(gate, T0 + P, _moved(model, dx=0.5 * STEP))     # the stream goes on
    assert jump is None and gate.guard.last == T0 + P


def test_the_age_is_recorded_only_inside_the_stamp_window(model):
    age = WindowStats()
    gate = _gate(model, age=age)
    _take(gate, T0, model.home_pose, now=T0 + 3 * P)
    with pytest.raises(cv.InputError):
        _take(gate, T0 + 5_000_000_000, model.home_pose, now=T0)    # 5 s ahead
    assert age.n == 1 and age.largest == pytest.approx(3 * T)


def test_the_hold_after_a_jump_holds_the_last_accepted_pose_until_a_setpoint_is_near(model):
    gate = _gate(model)
    sp0, _ = _take(gate, T0, model.home_pose)
    far = _moved(model, dx=20 * STEP)
    sp, jump = _take(gate, T0 + P, far)
    assert jump is not None and 'holding the last one' in jump
    assert_array_equal(sp[0], model.home_pose)
    assert_array_equal(sp[1], Z)
    assert_array_equal(sp[2], Z)                 # at rest
    assert_array_equal(sp[3], sp0[3])
    assert gate.last is sp and gate.guard.last == T0 + P       # the stamp is taken
    # later setpoints as far from the held pose are held too (the stream moved on)
    for k in range(2, 5):
        sp, jump = _take(gate, T0 + k * P, _moved(model, dx=(20 + k) * STEP))
        assert jump is not None
        assert_array_equal(sp[0], model.home_pose)
        assert_array_equal(sp[3], sp0[3])
    # one within the bound of the held pose releases the hold
    near = _moved(model, dx=0.5 * STEP)
    sp, jump = _take(gate, T0 + 5 * P, near)
    assert jump is None
    assert_array_equal(sp[0], near)
    assert_array_equal(sp[1], Z + 0.1)


# ------------------------------------------------------------ stamp sync ----

def test_stamp_sync_pops_each_stamp_once_and_keeps_the_newest_64():
    s = sv.StampSync()
    for k in range(1, 4):
        s.add(k, f'sp{k}')
    assert s.due(2) == 'sp2'
    assert s.due(1) is None and list(s.setpoints) == [3]       # up to the stamp: dropped
    assert s.due(7) is None and list(s.setpoints) == [3]       # no setpoint of that stamp
    s.done = 3
    assert s.due(3) is sv.REPEATED and list(s.setpoints) == [3]    # done: not computed again
    s = sv.StampSync()
    for k in range(100, 0, -1):                                 # any order of arrival
        s.add(k, k)
    assert s.DEPTH == 64 and sorted(s.setpoints) == list(range(37, 101))


class _Servo:
    """Records what the servo law is given; voltages = the error l_set − l."""

    def __init__(self):
        self.steps, self.resets = [], 0

    def step(self, ff, l_set, ld_set, l, ld):
        self.steps.append((np.array(ff), np.array(l_set), np.array(ld_set), np.array(l),
                           np.array(ld)))
        return np.asarray(l_set) - l, False

    def reset(self):
        self.resets += 1


def _controller(model, stamp_sync=True, servo=None, limit=LIM, watchdog=None, **kw):
    return sv.FeedforwardController(model, _gate(model), servo or _Servo(),
                                    sv.FollowingErrorSupervisor(limit),
                                    watchdog or Watchdog(60.0), stamp_sync, **kw)


def _fb(model, q=None):
    return kin.strut_lengths(model, model.home_pose if q is None else q), Z.copy()


def test_stamp_sync_computes_once_per_stamp_present_in_both_whatever_the_order(model):
    ctl = _controller(model)
    l, ld = _fb(model)
    q = model.home_pose
    c, _ = ctl.setpoint(T0, q, Z, Z, T0)
    assert c is None                                   # no feedback yet
    c = ctl.feedback(T0, l, ld)                        # setpoint first, then its feedback
    assert isinstance(c, sv.Cycle) and c.stamp == T0 and ctl.cycles == 1
    assert ctl.feedback(T0, l, ld) is sv.REPEATED      # re-published: nothing computed
    assert ctl.feedback(T0 + P, l, ld) is None         # its setpoint has not come
    c, _ = ctl.setpoint(T0 + P, q, Z, Z, T0 + P)       # feedback first, then its setpoint
    assert c.stamp == T0 + P and ctl.sync.done == T0 + P and ctl.cycles == 2
    c, _ = ctl.setpoint(T0 + P, q, Z, Z, T0 + P)       # a re-published setpoint
    assert c is sv.REPEATED and ctl.cycles == 2
    c, _ = ctl.setpoint(T0 + 3 * P, q, Z, Z, T0 + 3 * P)
    assert c is sv.REPEATED and ctl.cycles == 2        # its feedback has not come
    c = ctl.feedback(T0 + 3 * P, l, ld)
    assert c.stamp == T0 + 3 * P and ctl.cycles == 3
    assert len(ctl.servo.steps) == 3


# ----------------------------------------------------------- latest mode ----

@pytest.mark.parametrize('dt_periods, used', [(0, 0), (1, 1), (-1, -1), (5, 2), (-5, -2)])
def test_latest_mode_extrapolates_the_feedback_by_at_most_two_periods(model, dt_periods, used):
    ctl = _controller(model, stamp_sync=False)
    l, _ = _fb(model)
    ld = np.array([0.1, -0.2, 0.3, 0.0, 0.05, -0.05])
    ctl.feedback(T0, l, ld)
    stamp = T0 + dt_periods * P
    c, _ = ctl.setpoint(stamp, model.home_pose, Z, Z, stamp)
    assert isinstance(c, sv.Cycle) and c.stamp == stamp and ctl.sync is None
    l_used = ctl.servo.steps[-1][3]
    assert_allclose(l_used, l + ld * used * T, rtol=0, atol=1e-15)


def test_latest_mode_without_feedback_sends_nothing_and_after_the_watchdog_zero(model):
    wd = Watchdog(60.0)
    ctl = _controller(model, stamp_sync=False, watchdog=wd)
    c, _ = ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    assert c is None
    ctl.feedback(T0, *_fb(model))
    wd.last = time.monotonic() - 61.0                  # expired
    c, _ = ctl.setpoint(T0 + P, model.home_pose, Z, Z, T0 + P)
    assert c.sp is None and not np.any(c.v) and ctl.zero_outputs == 1
    assert ctl.servo.resets == 1 and not ctl.servo.steps and not ctl.drives_on


# -------------------------------------------------------- term selection ----

@pytest.mark.parametrize('off', [(), ('gravity',), ('damping', 'coriolis'), ('friction',)])
def test_the_enabled_terms_make_the_feedforward_and_f(model, off):
    rng = np.random.default_rng(1)
    q = model.home_pose + rng.uniform(-0.01, 0.01, 6)
    qd, qdd = rng.uniform(-0.05, 0.05, 6), rng.uniform(-0.5, 0.5, 6)
    enabled = {t: t not in off for t in dyn.TERM_KEYS}         # friction on unless listed
    ctl = _controller(model, enabled=enabled)
    assert ctl.friction_on == ('friction' not in off and model.friction.enabled)
    ctl.feedback(T0, *_fb(model, q))
    c, _ = ctl.setpoint(T0, q, qd, qdd, T0)
    ref = dyn.inverse_dynamics(model, q, qd, qdd, friction=ctl.friction_on, terms=True)
    ff = ctl.servo.steps[-1][0]
    assert_allclose(ff, sum(ref.terms[t] for t in dyn.TERM_KEYS if t not in off),
                    rtol=1e-9, atol=1e-9)
    assert_allclose(c.f, sum(ref.terms[t] for t in sv.F_TERMS if t not in off) + Z,
                    rtol=1e-9, atol=1e-9)
    assert_allclose(c.ld_set, ref.ld, rtol=1e-12, atol=1e-15)
    published = ctl.published_terms(c)
    for t in dyn.TERM_KEYS:
        assert_allclose(published[t], Z if t in off else ref.terms[t], rtol=1e-9, atol=1e-9)


def test_with_every_term_on_the_solve_is_not_split_unless_terms_are_published(model):
    ctl = _controller(model, enabled=dict.fromkeys(dyn.TERM_KEYS, True), terms_decimation=3)
    assert ctl.all_enabled
    l, ld = _fb(model)
    splits = []
    for k in range(6):
        ctl.feedback(T0 + k * P, l, ld)
        c, _ = ctl.setpoint(T0 + k * P, model.home_pose, Z, Z, T0 + k * P)
        splits.append((c.publish_terms, c.terms is not None))
    # decimated: due every third cycle, split afterwards (published_terms), never in the solve
    assert splits == [(False, False), (False, False), (True, False)] * 2
    assert set(ctl.published_terms(c)) == set(dyn.TERM_KEYS)


# ------------------------------------------------------ numeric failures ----

def test_a_numeric_failure_sends_the_hold_of_the_last_regulated_pose(model, monkeypatch):
    ctl = _controller(model, servo=control.JointServo(model, 1e7, 3e4, 3e8, 2000.0, T))
    l, ld = _fb(model)
    ctl.feedback(T0, l, ld)
    normal, _ = ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    real = dyn.inverse_dynamics

    def failing(model_, q, qd, qdd, **kw):
        if np.any(qd != 0):
            raise FloatingPointError('overflow')
        return real(model_, q, qd, qdd, **kw)
    monkeypatch.setattr(dyn, 'inverse_dynamics', failing)
    ctl.feedback(T0 + P, l, ld)
    c, _ = ctl.setpoint(T0 + P, model.home_pose, Z + 1e-4, Z, T0 + P)
    assert 'FloatingPointError: overflow' in c.failure and not c.hold_failure
    assert ctl.numeric_failures == 1 and ctl.sync.done == T0 + P
    assert_array_equal(c.sp[1], Z)
    assert_allclose(c.v, normal.v, rtol=1e-9)           # the hold at rest = the normal cycle there

    def broken(*a, **k):
        raise np.linalg.LinAlgError('singular')
    monkeypatch.setattr(dyn, 'inverse_dynamics', broken)
    ctl.feedback(T0 + 2 * P, l, ld)
    c, _ = ctl.setpoint(T0 + 2 * P, model.home_pose, Z, Z, T0 + 2 * P)
    assert 'singular' in c.hold_failure and c.sp is None and not np.any(c.v)
    assert ctl.numeric_failures == 2 and ctl.zero_outputs == 1


# ------------------------------------------------------ following error ----

def test_following_error_trips_into_the_hold_then_the_stop():
    sup = sv.FollowingErrorSupervisor(LIM)
    l = np.full(6, 3.0)
    assert sup.step(l + 0.001, l) == sv.FOLLOW
    assert sup.fault == '' and sup.hold is None and sup.max_error == pytest.approx(0.001)
    l_set = l.copy()
    l_set[2] += 0.006
    assert sup.step(l_set, l) == sv.TRIP                       # stage 1 begins
    assert sup.fault == sv.FOLLOWING_ERROR_HOLD and sup.trips == 1
    assert_array_equal(sup.hold, l)
    assert sup.at == (2, pytest.approx(0.006)) and sup.max_error == pytest.approx(0.006)
    l[0] += 1.0                                                # the caller's array: not the hold
    assert sup.hold[0] == 3.0
    # held: the setpoint no longer matters, the distance from the held lengths does
    far = np.full(6, 9.0)
    assert sup.step(far, np.full(6, 3.004)) == sv.HOLD
    assert sup.fault == sv.FOLLOWING_ERROR_HOLD
    moved = np.full(6, 3.0)
    moved[4] -= 0.0051
    assert sup.step(far, moved) == sv.STOP                     # stage 2: the hold lost too
    assert sup.fault == sv.FOLLOWING_ERROR_STOP and sup.at[0] == 4 and sup.trips == 1
    assert sup.step(np.full(6, 3.0), np.full(6, 3.0)) == sv.STOP          # latched
    assert 'strut_5' in sup.message('/feedforward/reset_fault')
    assert '/feedforward/reset_fault' in sup.message('/feedforward/reset_fault')


def test_following_error_limit_zero_never_trips():
    sup = sv.FollowingErrorSupervisor(0.0)
    assert sup.step(np.full(6, 4.0), np.full(6, 3.0)) == sv.FOLLOW
    assert sup.fault == '' and sup.max_error == pytest.approx(1.0)


def test_reset_is_refused_while_the_setpoint_is_far_and_accepted_within_the_limit():
    sup = sv.FollowingErrorSupervisor(LIM)
    l = np.full(6, 3.0)
    assert sup.reset(l, l) == (True, 'no fault: nothing to reset')
    sup.step(l + 0.01, l)
    assert sup.fault == sv.FOLLOWING_ERROR_HOLD
    ok, msg = sup.reset(l + np.array([0, 0, 0, -0.006, 0, 0]), l)
    assert not ok and 'strut_4' in msg and '-0.006000 m' in msg
    assert sup.fault == sv.FOLLOWING_ERROR_HOLD and sup.hold is not None
    ok, msg = sup.reset(l + 0.004, l)
    assert ok and msg.startswith('FOLLOWING_ERROR_HOLD reset')
    assert sup.fault == '' and sup.hold is None
    assert sup.step(l + 0.001, l) == sv.FOLLOW


def test_the_controller_holds_at_the_trip_and_resets_against_the_current_inputs(model):
    wd = Watchdog(60.0)
    ctl = _controller(model, watchdog=wd)
    assert not ctl.reset_fault()[0] or not ctl.supervisor.fault
    l, ld = _fb(model)
    ctl.feedback(T0, l, ld)
    ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    far = _tripping(model)
    ctl.feedback(T0 + 9 * P, l, ld)
    c, jump = ctl.setpoint(T0 + 9 * P, far, Z, Z, T0 + 9 * P)
    assert jump is None and c.fault_changed and ctl.supervisor.fault == sv.FOLLOWING_ERROR_HOLD
    assert_array_equal(c.sp[0], far)             # the feedforward at the pose of the trip, at rest
    assert_array_equal(c.sp[1], Z)
    assert_array_equal(c.sp[3], l)               # regulated to the lengths at the trip
    assert ctl.servo.resets == 1 and ctl.drives_on
    ok, msg = ctl.reset_fault()                  # the setpoint is still 6 mm away
    assert not ok and 'resuming would jump' in msg
    wd.last = time.monotonic() - 61.0
    ok, msg = ctl.reset_fault()
    assert not ok and 'no current strut_feedback' in msg and not ctl.drives_on
    wd.feed()
    near = _moved(model, dy=0.002)               # back within the limit of the measured lengths
    ctl.feedback(T0 + 18 * P, l, ld)
    c, jump = ctl.setpoint(T0 + 18 * P, near, Z, Z, T0 + 18 * P)      # within the step bound
    assert jump is None and ctl.gate.last[0] is near
    assert_array_equal(c.sp[0], far)             # still held: only the reset clears it
    resets = ctl.servo.resets
    ok, msg = ctl.reset_fault()
    assert ok and ctl.supervisor.fault == '' and ctl.servo.resets == resets + 1


def test_a_following_error_stop_zeroes_the_output_and_disables_the_drives(model):
    ctl = _controller(model)
    l, ld = _fb(model)
    ctl.feedback(T0, l, ld)
    ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    ctl.feedback(T0 + 9 * P, l, ld)
    ctl.setpoint(T0 + 9 * P, _tripping(model), Z, Z, T0 + 9 * P)     # trips
    assert ctl.supervisor.fault == sv.FOLLOWING_ERROR_HOLD and ctl.drives_on
    ctl.feedback(T0 + 10 * P, l + 0.006, ld)        # the struts leave the held lengths
    c, _ = ctl.setpoint(T0 + 10 * P, model.home_pose, Z, Z, T0 + 10 * P)
    assert c.fault_changed and ctl.supervisor.fault == sv.FOLLOWING_ERROR_STOP
    assert c.sp is None and not np.any(c.v) and not ctl.drives_on
    ctl.feedback(T0 + 11 * P, l, ld)
    c, _ = ctl.setpoint(T0 + 11 * P, model.home_pose, Z, Z, T0 + 11 * P)
    assert not c.fault_changed and c.sp is None and not np.any(c.v)      # latched


def test_feedback_after_a_watchdog_stop_reseats_the_hold_lengths(model):
    wd = Watchdog(60.0)
    ctl = _controller(model, watchdog=wd)
    l, ld = _fb(model)
    ctl.feedback(T0, l, ld)
    ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    ctl.feedback(T0 + 9 * P, l, ld)
    ctl.setpoint(T0 + 9 * P, _tripping(model), Z, Z, T0 + 9 * P)     # trips
    assert_array_equal(ctl.supervisor.hold, l)
    resets = ctl.servo.resets
    moved = l + 0.001
    ctl.feedback(T0 + 10 * P, moved, ld)            # no watchdog stop: the hold is kept
    assert_array_equal(ctl.supervisor.hold, l)
    assert ctl.servo.resets == resets
    wd.tripped = True                                # the owner stopped on the watchdog
    ctl.feedback(T0 + 11 * P, moved, ld)
    assert_array_equal(ctl.supervisor.hold, moved)
    assert ctl.servo.resets == resets + 1 and not wd.tripped
    c, _ = ctl.setpoint(T0 + 11 * P, model.home_pose, Z, Z, T0 + 11 * P)
    assert_array_equal(c.sp[3], l + 0.001)           # the cycle regulates to it


def test_status_waits_for_both_inputs_and_a_fault_outranks_the_rest(model):
    wd = Watchdog(60.0)
    ctl = _controller(model, watchdog=wd)
    assert ctl.status('/r') == (1, 'waiting for strut_feedback')
    l, ld = _fb(model)
    ctl.feedback(T0, l, ld)
    assert ctl.status('/r') == (1, 'waiting for setpoint/cartesian')
    ctl.setpoint(T0, model.home_pose, Z, Z, T0)
    assert ctl.status('/r') == (0, 'running')
    ctl.feedback(T0 + 9 * P, l, ld)
    ctl.setpoint(T0 + 9 * P, _tripping(model), Z, Z, T0 + 9 * P)      # trips
    level, msg = ctl.status('/r')
    assert level == 2 and msg.startswith('following error: strut_')
    assert msg.endswith('(std_srvs/Trigger)')
    wd.last = time.monotonic() - 61.0
    level, msg = ctl.status('/r')
    assert level == 2 and 'FOLLOWING_ERROR_HOLD' in msg and msg.endswith('s: zero voltage')
