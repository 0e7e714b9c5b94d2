"""The input rules without processes: plausibility bounds of every field, the
stamp window, the brake latch of the drives, and feedforward_node's cycle
(in-process, no spinning): a numerical failure ends in the hold for its stamp.
"""
import math

import numpy as np
import pytest

from hexapod_control import brakes as br
from hexapod_control import cdr
from hexapod_control import conversions as cv
from hexapod_control import kinematics as kin
from hexapod_control import plant
from hexapod_control import simulated as sim
from hexapod_control.plausibility import Box, InputBounds

NAMES = [f'strut_{i}' for i in range(1, 7)]
POSE = ['x', 'y', 'z', 'phi', 'theta', 'psi']
S = 1_000_000_000


@pytest.fixture(scope='module')
def bounds(model):
    return InputBounds.from_model(model)


@pytest.fixture(scope='module')
def model():
    from hexapod_control.loader import load_model
    return load_model()


# ---------------------------------------------------------- plausibility ----

def test_bounds_follow_the_machine(model, bounds):
    """The boxes from the machine's numbers, computed here the long way."""
    mo, dr = model.motor, model.drive
    v0 = mo.voltage_limit / mo.back_emf_constant * dr.screw_pitch / (2 * math.pi * dr.gear_ratio)
    assert v0 == pytest.approx(0.3979, rel=1e-3)                 # 150 V / 0.3 V·s at 2:1, 10 mm
    assert bounds.strut_rate.hi[0] == pytest.approx(10 * v0)
    assert bounds.pose_rate.hi[:3] == pytest.approx((10 * v0,) * 3)
    lo, hi = model.strut.length_range
    assert bounds.length.lo[0] == pytest.approx(lo - (hi - lo) / 2)
    assert bounds.length.hi[0] == pytest.approx(hi + (hi - lo) / 2)
    assert bounds.voltage.hi[0] == pytest.approx(10 * mo.voltage_limit)
    a0 = mo.torque_constant * mo.current_limit / dr.M_a
    assert bounds.strut_acc.hi[0] == pytest.approx(10 * a0)
    # the shipped numbers the plausibility module's docstring quotes
    np.testing.assert_allclose(bounds.pose.lo[:3], [-6.18, -1.62, -5.44], atol=0.01)
    np.testing.assert_allclose(bounds.pose.hi[:3], [6.18, 7.49, 6.45], atol=0.01)
    assert bounds.pose_rate.hi[3] == pytest.approx(124.2, abs=0.1)
    assert bounds.effort.hi[0] == pytest.approx(565487, rel=1e-5)


def test_every_reachable_pose_and_the_shipped_motion_are_plausible(model, bounds):
    """Random poses that check_pose accepts, and the circle of the demo
    sampled with its rates, lie well inside the boxes: the bounds refuse no
    genuine input.
    """
    from hexapod_control.trajectory import circle_path
    rng = np.random.default_rng(0)
    Q = model.home_pose + rng.uniform(-1, 1, (4000, 6)) * [0.8, 0.6, 0.8, 0.6, 0.4, 0.6]
    Q = Q[kin.reachable(model, Q)]
    assert len(Q) > 200
    for q in Q:
        assert bounds.pose.violation(q) is None
        assert bounds.length.violation(kin.strut_lengths(model, q)) is None
    path = circle_path()
    t = np.linspace(0, path.duration, 400)
    q, qd, qdd = path.sample(t)[:3]
    for a, box in ((q, bounds.pose), (qd, bounds.pose_rate), (qdd, bounds.pose_acc)):
        assert all(box.violation(x) is None for x in a)
        assert np.max(np.abs(a[:, :3])) < 0.2 * box.hi[0]             # far inside


def test_box_violation_names_the_element_and_refuses_nan():
    b = Box.between(-1.0, 1.0)
    assert b.violation(np.zeros(6)) is None
    assert b.violation([0, 0, 1.0, 0, 0, -1.0]) is None          # inclusive
    assert b.violation([0, 0, 0, 1e300, 0, 0]) == 3
    assert b.violation([0, math.nan, 0, 0, 0, 0]) == 1
    with pytest.raises(cv.InputError) as e:
        cv.check_box(np.array([0, 0, 2.0, 0, 0, 0]), b, 'velocities')
    assert e.value.code == cv.IMPLAUSIBLE and 'velocities[2] = 2' in e.value.reason


def _raw_inputs(bounds):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from hexapod_control.nodes.inputs import RawInput
    return {
        'cartesian': (RawInput.trajectory(POSE, 'world', JointTrajectory, bounds.cartesian),
                      cdr.TrajectoryWriter(POSE, 'world').encode,
                      ('positions', 'velocities', 'accelerations')),
        'struts': (RawInput.trajectory(NAMES, '', JointTrajectory, bounds.struts),
                   cdr.TrajectoryWriter(NAMES).encode, ('positions', 'velocities', 'accelerations')),
        'feedback': (RawInput.joint_state(NAMES, JointState, bounds.joint_state),
                     cdr.JointStateWriter(NAMES).encode, ('position', 'velocity', 'effort')),
        'voltages': (RawInput.float_array(6, Float64MultiArray, bounds.voltages),
                     lambda s, v, *_: cdr.Float64ArrayWriter(6).encode(v), ('data',)),
    }


def _genuine(model, which):
    q = model.home_pose
    l = kin.strut_lengths(model, q)
    z = np.zeros(6)
    return {'cartesian': [q, z + 0.1, z + 1.0], 'struts': [l, z + 0.1, z + 1.0],
            'feedback': [l, z + 0.1, z + 500.0], 'voltages': [z + 1.5]}[which]


def _general(which, values, stamp):
    """The same message built as rclpy message objects, then serialized by rclpy."""
    from rclpy.serialization import serialize_message
    if which in ('cartesian', 'struts'):
        m = cv.trajectory_to_msg(POSE if which == 'cartesian' else NAMES, *values, stamp,
                                 'world' if which == 'cartesian' else '')
        m.points[0].time_from_start.nanosec = 1    # another layout: misses the offset reader
    elif which == 'feedback':
        m = cv.joint_state_to_msg(NAMES, *values, stamp_ns=stamp)
        m.header.frame_id = 'x'                    # another layout: misses the offset reader
    else:
        m = cv.float_array_to_msg(*values)
        m.layout.dim[0].label = ''                 # accepted, another layout
    return serialize_message(m)


@pytest.mark.parametrize('which', ['cartesian', 'struts', 'feedback', 'voltages'])
@pytest.mark.parametrize('path', ['offsets', 'general'])
def test_a_huge_finite_value_in_any_field_is_refused_as_implausible(model, bounds, which, path):
    """1e300 (and -1e300, and a value just past the bound) in every element of
    every field of every servo-rate input is refused with IMPLAUSIBLE, on the
    offset path (our writers' layout) and on the general one (rclpy's
    objects) alike; the genuine message passes both.
    """
    inp, enc, fields = _raw_inputs(bounds)[which]
    good = _genuine(model, which)
    raw = enc(S, *good) if path == 'offsets' else _general(which, good, S)
    hits = inp.reader.hits
    stamp, vals = inp(raw)
    assert (inp.reader.hits == hits + 1) == (path == 'offsets')
    np.testing.assert_array_equal(vals[0], good[0])
    box_of = {'cartesian': bounds.cartesian, 'struts': bounds.struts,
              'feedback': bounds.joint_state, 'voltages': bounds.voltages}[which]
    for f, field in enumerate(fields):
        box = box_of[field]
        for k in range(6):
            for bad in (1e300, -1e300, box.hi[k] * (1 + 1e-9) + 1e-9):
                vals = [np.array(a, dtype=float) for a in good]
                vals[f][k] = bad
                raw = enc(S, *vals) if path == 'offsets' else _general(which, vals, S)
                with pytest.raises(cv.InputError) as e:
                    inp(raw)
                assert e.value.code == cv.IMPLAUSIBLE, (field, k, bad, e.value)
                assert f'{field}[{k}]' in e.value.reason


def test_feedback_effort_nan_is_refused_and_an_empty_effort_accepted(model, bounds):
    """The effort nobody reads must still be finite when present (offset and
    general path); an empty one (a publisher without force sensing) passes.
    """
    from rclpy.serialization import serialize_message
    inp, enc, _ = _raw_inputs(bounds)['feedback']
    l = kin.strut_lengths(model, model.home_pose)
    z = np.zeros(6)
    eff = z.copy()
    eff[4] = math.nan
    for raw in (enc(S, l, z, eff),
                serialize_message(cv.joint_state_to_msg(NAMES, l, z, eff, S))):
        with pytest.raises(cv.InputError) as e:
            inp(raw)
        assert e.value.code == cv.NON_FINITE and 'effort' in e.value.reason
    stamp, (pos, vel) = inp(enc(S, l, z, None))
    assert stamp == S
    np.testing.assert_array_equal(pos, l)
    m = cv.joint_state_to_msg(NAMES, l, z, None, S)
    m.effort = [1.0] * 5
    with pytest.raises(cv.InputError, match=cv.BAD_LENGTH):
        cv.joint_state_from_msg(m, NAMES, bounds=bounds.joint_state)


@pytest.mark.parametrize('which', ['cartesian', 'struts', 'feedback', 'voltages'])
def test_truncated_and_garbage_messages_are_bad_messages_naming_their_type(bounds, which):
    inp = _raw_inputs(bounds)[which][0]
    for raw in (b'', b'\x00\x01', b'\x00\x01\x00\x00\x07', b'\x00\x01\x00\x00' + b'\x01' * 7,
                b'\x00\x01\x00\x00' + b'\xff' * 40):
        with pytest.raises(cv.InputError) as e:
            inp(raw)
        assert e.value.code in (cv.BAD_MESSAGE, cv.BAD_LENGTH), (raw, e.value)
        if e.value.code == cv.BAD_MESSAGE:
            assert inp.msg_type.__name__ in e.value.reason
            other = {'JointState', 'JointTrajectory', 'Float64MultiArray', 'PoseStamped'} - {
                inp.msg_type.__name__}
            assert not any(t in e.value.reason for t in other), e.value.reason


def test_pose_targets_outside_the_box_are_refused_before_any_computation(model, bounds):
    msg = cv.pose_stamped_to_msg(model.home_pose, S, 'world')
    np.testing.assert_allclose(cv.pose_from_msg(msg, 'world', bounds=bounds.pose),
                               model.home_pose, atol=1e-12)
    for axis, value in (('x', 1e300), ('y', -1e300), ('z', bounds.pose.hi[2] + 0.01)):
        m = cv.pose_stamped_to_msg(model.home_pose, S, 'world')
        setattr(m.pose.position, axis, value)
        m.pose.orientation.w = 7.0                 # not even looked at: position first
        with pytest.raises(cv.InputError) as e:
            cv.pose_from_msg(m, 'world', bounds=bounds.pose)
        assert e.value.code == cv.IMPLAUSIBLE and 'pose position' in e.value.reason


# ---------------------------------------------------------- stamp window ----

def test_stamp_window_refuses_without_advancing():
    """Ahead of the clock by more than the lead, or behind it by more than the
    age: refused, and the guard is as it was — the genuine stream goes on.
    """
    g = cv.StampGuard(lead=1.0, age=10.0)
    now = 1000 * S
    g.take(now - S, now)
    assert g.last == now - S
    year = 365 * 86400 * S
    for bad, code in ((now + year, cv.STAMP_AHEAD), (now + S + 1, cv.STAMP_AHEAD),
                      (now - 10 * S - 1, cv.STAMP_BACKWARDS)):
        with pytest.raises(cv.InputError) as e:
            g.take(bad, now)
        assert e.value.code == code, (bad, e.value)
        assert g.last == now - S                     # nothing advanced
    g.take(now + S, now)                             # at the lead: accepted
    g.take(now + S + 5, now + 10)                    # the clock moved on, and the stream
    # stale, when it is not also backwards (a fresh guard: the first message)
    f = cv.StampGuard(lead=1.0, age=10.0)
    with pytest.raises(cv.InputError) as e:
        f.take(now - 10 * S - 1, now)
    assert e.value.code == cv.STAMP_STALE and f.last is None
    f.take(now - 10 * S, now)                        # at the age: accepted
    # check alone never changes anything; equal stamps pass (a re-published message)
    f.check(now, now)
    assert f.last == now - 10 * S
    f.take(now, now)
    f.take(now, now)


def test_a_negative_stamp_is_never_a_time():
    """On sim time the clock starts near 0, so a stamp of -5 s lies within the
    age of the window: refused all the same, before it is compared.
    """
    g = cv.StampGuard(allow_zero=True, lead=1.0, age=10.0)
    for bad in (-5 * S, -1):
        with pytest.raises(cv.InputError) as e:
            g.take(bad, S)
        assert e.value.code == cv.STAMP_STALE and g.last is None
    g.take(0, S)                                     # unstamped: still fine
    g.take(S // 2, S)


def test_stamp_window_poisoning_by_one_future_message():
    """The attack of issue 15: one message stamped a year ahead, then the
    genuine stream. Without the window the stream is 'backwards' for a year;
    with it the poison is refused and every genuine stamp is taken.
    """
    year = 365 * 86400 * S
    old = cv.StampGuard(lead=1e9, age=1e9)          # a window that lets everything in
    new = cv.StampGuard()
    now = 5_000 * S
    for g in (old, new):
        g.take(now, now)
    old.take(now + year, now)
    with pytest.raises(cv.InputError, match=cv.STAMP_AHEAD):
        new.take(now + year, now)
    for k in range(1, 100):
        t = now + k * 1_000_000
        with pytest.raises(cv.InputError, match=cv.STAMP_BACKWARDS):
            old.take(t, t)
        new.take(t, t)
    assert new.last == now + 99 * 1_000_000


def test_stamp_window_keeps_unstamped_targets_and_the_defaults():
    z = cv.StampGuard(allow_zero=True)
    z.take(0, 10**18)                                # unstamped: not compared, not stale
    z.take(10**18, 10**18)
    z.take(0, 10**18)
    assert z.last == 10**18
    assert cv.StampGuard().lead_ns == int(cv.STAMP_LEAD * 1e9)
    assert cv.StampGuard().age_ns == int(cv.STAMP_AGE * 1e9)


# ------------------------------------------------------------- brakes ----

def test_takes_weight_refuses_the_zero_voltage_of_a_stopped_controller(model):
    s = plant.initial_state(model, model.home_pose)
    R = model.motor.resistance
    hold = s.i * R
    assert br.takes_weight(model, s.i, hold)[0]                        # holding
    assert br.takes_weight(model, s.i, hold + [0, 0, 0, 30.0, 0, 0])[0]  # moving: the controller's
    assert br.takes_weight(model, s.i, [30.0] * 6)[0]
    ok, norm, threshold = br.takes_weight(model, s.i, np.zeros(6))      # zero voltage: it would drop
    assert not ok and norm == 0.0
    assert threshold == pytest.approx(0.5 * np.linalg.norm(hold))
    assert not br.takes_weight(model, s.i, 0.4 * hold)[0]
    assert not br.takes_weight(model, s.i, [math.nan] * 6)[0]


def test_drive_brakes_latch_until_reenabled_and_a_command_takes_the_weight():
    b = br.DriveBrakes(hold_at_start=True, brake_on_timeout=True)
    assert b.reason == br.STARTUP
    assert b.command_timeout() is None and b.reason == br.STARTUP      # no command yet: still startup
    assert b.wants_weight_check()
    assert b.command(takes=False) is None and b.reason == br.STARTUP   # zero voltage: still braked
    assert b.command(takes=True) == 'released' and not b.engaged       # the first that holds
    # the drive's watchdog: latched
    assert b.command_timeout() == 'engaged' and b.reason == br.COMMAND_TIMEOUT
    assert b.command(takes=True) is None                               # commands resume: not enough
    assert not b.wants_weight_check()
    b.drive_enable(True)                                               # the re-enable
    assert b.wants_weight_check()
    assert b.command(takes=False) is None and b.engaged                # zero voltage: still braked
    assert b.command(takes=True) == 'released' and not b.engaged
    # the controller's stop; a true from before it does not count, one after does
    assert b.drive_enable(False) == 'engaged' and b.reason == br.DRIVE_DISABLED
    assert b.drive_enable(False) is None
    assert b.command(takes=True) is None
    b.drive_enable(True)
    b.drive_enable(False)                                              # withdrawn again
    assert b.command(takes=True) is None and b.engaged
    b.drive_enable(True)
    assert b.command(takes=True) == 'released'
    assert b.stops == 2                                                 # the timeout, the disable
    # a stray true while released changes nothing; coast mode never latches on timeout
    assert b.drive_enable(True) is None and not b.engaged
    c = br.DriveBrakes(hold_at_start=False, brake_on_timeout=False)
    assert not c.engaged and c.command_timeout() is None and not c.engaged
    assert br.STOP_CATEGORY == {br.DRIVE_DISABLED: 0, br.COMMAND_TIMEOUT: 1}


def _feed(b, t0, t1, dt, takes=True):
    """Commands every dt from t0 up to t1 [s]: the event of each."""
    out = []
    n = int(round((t1 - t0) / dt))
    for k in range(n + 1):
        out.append((t0 + k * dt, b.command(takes, t0 + k * dt)))
    return out


def test_with_a_release_delay_only_a_steady_stream_releases():
    """release_delay 0.5 s, max_gap 0.05 s: a command every 10 ms releases at
    0.5 s after the first of the run, not before; a gap longer than max_gap,
    or a command that takes no weight, starts the run again.
    """
    b = br.DriveBrakes(hold_at_start=True, release_delay=0.5, max_gap=0.05)
    ev = _feed(b, 0.0, 0.3, 0.01)                           # 0.3 s: still braked
    assert all(e is None for _, e in ev) and b.reason == br.STARTUP
    assert b.steady_for(0.3) == pytest.approx(0.3)
    ev = _feed(b, 0.36, 0.9, 0.01)                          # a 60 ms gap: the run starts again
    t_rel = [t for t, e in ev if e == 'released']
    assert t_rel and t_rel[0] == pytest.approx(0.86, abs=0.011) and b.reason == ''
    # a command that takes no weight breaks the run (a latched stop, re-enabled)
    assert b.command_timeout() == 'engaged'
    b.drive_enable(True)
    _feed(b, 1.0, 1.4, 0.01)
    assert b.command(False, 1.41) is None and b.steady_for(1.41) == 0.0
    ev = _feed(b, 1.42, 2.0, 0.01)
    assert [t for t, e in ev if e == 'released'][0] == pytest.approx(1.92, abs=0.011)
    # no re-enable: a steady stream releases nothing
    b.drive_enable(False)
    assert all(e is None for _, e in _feed(b, 2.0, 3.0, 0.01)) and b.engaged
    # a steady run that began before the re-enable does not count
    b.drive_enable(True)
    ev = _feed(b, 3.01, 3.6, 0.01)
    assert [t for t, e in ev if e == 'released'][0] == pytest.approx(3.51, abs=0.011)
    # no time given, or no delay: the first command that takes the weight releases
    assert br.DriveBrakes(release_delay=0.5).command(True) == 'released'
    assert br.DriveBrakes().command(True, 0.0) == 'released'
    assert 'for 0.5 s' in b.release_rule() and 'first' in br.DriveBrakes().release_rule()


def test_simulated_machine_passes_the_arrival_time_to_its_brakes(model):
    m = sim.SimulatedMachine(model, model.home_pose, 1e-3, hold_at_start=True,
                             release_delay=0.2, max_gap=0.06)
    hold = m.state.i * model.motor.resistance
    q0 = m.state.q.copy()
    assert m.command(hold, 0.0).released == '' and m.braked
    m.step(hold)
    assert np.array_equal(m.state.q, q0)                     # braked: nothing moves
    assert m.command(hold, 0.1).released == '' and m.braked
    assert m.command(hold, 0.2).released == ''              # a 0.1 s gap: starts again
    assert m.command(hold, 0.24).released == '' and m.braked
    assert m.command(hold, 0.4).released == '' and m.braked  # 0.16 s gap
    for k in range(1, 5):
        assert m.command(hold, 0.4 + 0.05 * k).released == ('' if k < 4 else br.STARTUP)
    assert not m.braked


# --------------------------------------------- feedforward cycle in-process ----

class _Pub:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)

    def get_subscription_count(self):
        return 1


@pytest.fixture
def ff_node():
    """feedforward_node in a private context on sim time (stamp sync, as in
    lockstep), never spun: the test calls its callbacks with serialized
    messages and reads what it published.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from hexapod_control.nodes.feedforward_node import FeedforwardNode
    ctx = Context()
    rclpy.init(context=ctx)
    node = FeedforwardNode(context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True)])
    node.pub_v = _Pub()
    node.pub_f = _Pub()
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _lockstep(node, model, t, q=None, qd=None, sp=True):
    """Feedback (at rest at the setpoint pose) and setpoint for stamp t, as the plant and ik send them."""
    q = model.home_pose if q is None else q
    z = np.zeros(6)
    node.on_feedback(cdr.JointStateWriter(NAMES).encode(t, kin.strut_lengths(model, q), z, z))
    if sp:
        node.on_setpoint(cdr.TrajectoryWriter(POSE, 'world').encode(t, q, z if qd is None else qd, z))


def test_a_numeric_failure_in_a_cycle_sends_the_hold_for_its_stamp(ff_node, model, monkeypatch):
    """Lockstep: a cycle whose inverse dynamics fails numerically still sends
    voltages for its stamp — the hold of the last regulated pose at rest,
    equal to a normal cycle there — marks the stamp done and counts it; the
    next stamp is computed normally.  (Before: FloatingPointError after the
    stamp was marked done, no voltages, the lockstep loop stopped.)
    """
    from hexapod_control import supervision as sv      # its cycle calls dyn.inverse_dynamics
    node = ff_node
    _lockstep(node, model, 1_000_000)
    assert len(node.pub_v.sent) == 1 and node.ctl.sync.done == 1_000_000
    normal = np.frombuffer(node.pub_v.sent[-1][-48:], '<f8').copy()
    real = sv.dyn.inverse_dynamics

    def failing(model_, q, qd, qdd, **kw):
        if np.any(qd != 0):
            raise FloatingPointError('overflow encountered in multiply')
        return real(model_, q, qd, qdd, **kw)
    monkeypatch.setattr(sv.dyn, 'inverse_dynamics', failing)
    qd = np.array([1e-3, 0, 0, 0, 0, 0])
    _lockstep(node, model, 2_000_000, qd=qd)
    assert len(node.pub_v.sent) == 2 and node.ctl.sync.done == 2_000_000
    held = np.frombuffer(node.pub_v.sent[-1][-48:], '<f8')
    np.testing.assert_allclose(held, normal, rtol=1e-9)              # the hold at rest
    assert node.ctl.numeric_failures == 1
    assert node.diag.rejections['rejected.cycle.NUMERIC_FAILURE'] == 1
    # the same stamp again (a re-published feedback): nothing more is sent
    _lockstep(node, model, 2_000_000, sp=False)
    assert len(node.pub_v.sent) == 2
    monkeypatch.setattr(sv.dyn, 'inverse_dynamics', real)
    _lockstep(node, model, 3_000_000, qd=qd)
    assert len(node.pub_v.sent) == 3 and node.ctl.numeric_failures == 1


def test_the_hold_failing_too_ends_in_zero_voltage(ff_node, model, monkeypatch):
    from hexapod_control import supervision as sv      # its cycle calls dyn.inverse_dynamics
    node = ff_node
    _lockstep(node, model, 1_000_000)

    def broken(*a, **k):
        raise np.linalg.LinAlgError('singular matrix')
    monkeypatch.setattr(sv.dyn, 'inverse_dynamics', broken)
    _lockstep(node, model, 2_000_000)
    assert len(node.pub_v.sent) == 2 and node.ctl.sync.done == 2_000_000
    assert not np.any(np.frombuffer(node.pub_v.sent[-1][-48:], '<f8'))


def test_hostile_setpoints_leave_the_lockstep_cycle_untouched(ff_node, model):
    """A setpoint with a 1e300 rate at the current stamp, and one stamped a
    year ahead, are refused (IMPLAUSIBLE, STAMP_AHEAD) before anything is
    computed or remembered; the genuine setpoint of that stamp is then
    computed as if they had never come.
    """
    node = ff_node
    _lockstep(node, model, 1_000_000)
    z = np.zeros(6)
    w = cdr.TrajectoryWriter(POSE, 'world')
    t = 2_000_000
    node.on_feedback(cdr.JointStateWriter(NAMES).encode(
        t, kin.strut_lengths(model, model.home_pose), z, z))
    for raw, code in ((w.encode(t, model.home_pose, z + 1e300, z), cv.IMPLAUSIBLE),
                      (w.encode(t, model.home_pose, z, z + 1e300), cv.IMPLAUSIBLE),
                      (w.encode(t + 365 * 86400 * S, model.home_pose, z, z), cv.STAMP_AHEAD)):
        with pytest.raises(cv.InputError) as e:
            node.on_setpoint(raw)
        assert e.value.code == code
    assert len(node.pub_v.sent) == 1 and node.sp_guard.last == 1_000_000
    node.on_setpoint(w.encode(t, model.home_pose, z, z))
    assert len(node.pub_v.sent) == 2 and node.ctl.sync.done == t and node.ctl.numeric_failures == 0


def test_a_following_error_hold_holds_where_the_struts_stand_after_a_watchdog_stop(ff_node, model):
    """A latched following-error hold survives a feedback-watchdog stop (zero
    voltage, the drives on their brakes), but the lengths it holds are the
    first measured ones when the feedback returns — not the ones from before
    the stop, which came from feedback going stale (a dead plant, a cut
    link): resuming would pull the machine there.
    """
    node = ff_node
    _lockstep(node, model, 1_000_000)
    far = model.home_pose + np.array([0.0, 0.008, 0.0, 0.0, 0.0, 0.0])   # beyond the 5 mm limit
    z = np.zeros(6)
    l_home = kin.strut_lengths(model, model.home_pose)
    node.on_feedback(cdr.JointStateWriter(NAMES).encode(3_000_000, l_home, z, z))
    # 2 periods after the last setpoint: within the step bound, beyond the limit
    node.on_setpoint(cdr.TrajectoryWriter(POSE, 'world').encode(3_000_000, far, z, z))
    assert node.ctl.supervisor.fault == 'FOLLOWING_ERROR_HOLD'
    np.testing.assert_array_equal(node.ctl.supervisor.hold, l_home)
    # feedback comes back from struts that stand 1 mm elsewhere, without a watchdog stop: kept
    l_moved = l_home + 1e-3
    node.on_feedback(cdr.JointStateWriter(NAMES).encode(4_000_000, l_moved, z, z))
    np.testing.assert_array_equal(node.ctl.supervisor.hold, l_home)
    # after a watchdog stop: the hold moves to where they stand
    node.watchdog.tripped = True                  # (on_watchdog_timer, after feedback_timeout)
    node.on_feedback(cdr.JointStateWriter(NAMES).encode(5_000_000, l_moved, z, z))
    np.testing.assert_array_equal(node.ctl.supervisor.hold, l_moved)
    assert node.ctl.supervisor.fault == 'FOLLOWING_ERROR_HOLD' and not node.watchdog.tripped
    node.on_setpoint(cdr.TrajectoryWriter(POSE, 'world').encode(5_000_000, far, z, z))
    np.testing.assert_array_equal(node.ctl.supervisor.hold, l_moved)     # the cycle regulates to it
