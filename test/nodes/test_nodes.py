"""The four installed nodes as separate processes in the lockstep loop.

One set of processes per module (started like ``ros2 run``, with the
shipped params files, plant in lockstep, the others with use_sim_time); the
tests reset state by moving to new targets, not by restarting.
"""
import math
import time

import numpy as np
import pytest
import yaml

from hexapod_control import conversions as cv
from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control.loader import load_model
from ros_helpers import diagnostics_of, Launcher, Probe, require_install, SHARE

NODES = ('ik_node', 'fk_node', 'feedforward_node', 'plant_node')
POS_TOL = 10e-6          # m, closed loop at the target
ROT_TOL = 10e-6          # rad
FK_TOL = 1e-6            # m / rad, estimate vs true pose while moving


def rotation_error(q, r):
    """Angle [rad] between the orientations of two poses."""
    R = kin.rotation_zxz(q[3:]).T @ kin.rotation_zxz(r[3:])
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


class Loop:
    """Handles to the running loop: the probe, the processes, helpers."""

    def __init__(self, probe, procs, model, operator=None):
        self.probe = probe
        # the operator's client (ros2 param, ros2 service call): a node of its
        # own that subscribes to nothing, as the CLI is; the probe records seven
        # streams at the loop's full speed, and a response queued behind that
        # backlog in its executor measured the probe, not the nodes
        self.operator = operator or probe
        self.procs = procs
        self.model = model
        self._stamp = 0
        self.injected = set()          # repr of the messages the tests published themselves
        self.hold = model.home_pose.copy()
        self.voltage_limit = model.motor.voltage_limit

    def next_stamp(self) -> int:
        """A target stamp on the nodes' (sim) clock, after the previous one: ik_node
        refuses a stamp more than max_stamp_lead ahead of its clock.
        """
        self._stamp = max(self._stamp + 1, self.sim_ns())
        return self._stamp

    def last(self, key, **fields):
        """Newest message of ``key`` that the tests did not publish themselves."""
        for _, m in reversed(self.probe.sub(key, **fields)):
            if not self.injected or repr(m) not in self.injected:
                return m
        return None

    def sim_ns(self) -> int:
        return cv.header_stamp_ns(self.last('strut_feedback'))

    def send_target(self, q, stamp=None, frame='world', msg=None):
        stamp = self.next_stamp() if stamp is None else stamp
        msg = msg or cv.pose_stamped_to_msg(q, stamp, frame)
        self.probe.pub('pose_target').publish(msg)
        return stamp

    def status_for(self, stamp, states=('done', 'rejected'), timeout=60.0, since=None):
        key = f'{stamp * 1e-9:.9f}'
        m = self.probe.wait_message(
            'motion_status', lambda m: cv.status_values(m).get('target_stamp') == key
            and cv.status_values(m).get('state') in states, timeout=timeout, since=since)
        return cv.status_values(m)

    def move_to(self, q, timeout=60.0):
        t0 = time.monotonic()
        st = self.status_for(self.send_target(q), timeout=timeout, since=t0)
        assert st['state'] == 'done', st
        self.hold = np.asarray(q, float)
        return st

    def diag(self, node):
        return diagnostics_of(self.probe, node)

    def diag_value(self, node, key, default=0):
        d = self.diag(node)
        return default if d is None else cv.status_values(d).get(key, default)

    def wait_settled(self, q, timeout=30.0):
        """Estimated and true pose within POS_TOL / ROT_TOL of q."""
        def close():
            e, t = self.last('pose_estimate'), self.last('true_pose')
            if e is None or t is None:
                return False
            qe, qt = cv.pose_from_msg(e, 'world', q), cv.pose_from_msg(t, 'world', q)
            return all(np.max(np.abs(p[:3] - q[:3])) < POS_TOL and rotation_error(p, q) < ROT_TOL
                       for p in (qe, qt)) and (qe, qt)
        return self.probe.wait_for(close, timeout, 'the loop to settle at the target')


@pytest.fixture(scope='module')
def loop(request):
    require_install(*NODES)
    model = load_model()
    la = Launcher()
    request.addfinalizer(la.shutdown)
    procs = {}
    for n in NODES:
        params = {'mode': 'lockstep'} if n == 'plant_node' else {'use_sim_time': True}
        if n == 'feedforward_node':
            # its friction path checked too (against inverse_dynamics with friction);
            # the shipped params leave it off, as the plant's
            params['enable_friction'] = True
            # and every cycle's terms (the shipped params publish every 10th)
            params['terms_decimation'] = 1
        procs[n] = la.start(n, params_files=[SHARE / 'config' / f'{n}.yaml'], params=params)
    probe = Probe('test_nodes')
    request.addfinalizer(probe.close)
    for key in ('strut_feedback', 'true_pose', 'pose_estimate', 'setpoint_cartesian',
                'motor_voltages', 'motion_status', 'diagnostics'):
        probe.sub(key)
    probe.wait_matched('pose_target', timeout=30)
    probe.wait_matched('strut_feedback', n=2, timeout=30)          # fk + feedforward
    probe.wait_matched('setpoint_cartesian', timeout=30)           # feedforward
    probe.wait_matched('setpoint_pose', timeout=30)                # fk (re-seed)
    probe.wait_matched('motor_voltages', timeout=30)               # plant
    vq = probe.sub('motor_voltages')
    try:
        probe.wait_for(lambda: len(vq) > 20, 60, 'the lockstep loop to run')
    except TimeoutError:
        # seen twice in ~30 runs on 2026-12-15, cause not found: say where it stuck
        counts = {k: len(probe.sub(k)) for k in ('strut_feedback', 'setpoint_cartesian',
                                                 'motor_voltages')}
        stamps = {k: [cv.header_stamp_ns(m) for _, m in list(probe.sub(k))[-3:]]
                  for k in ('strut_feedback', 'setpoint_cartesian')}
        diags = {n: (lambda d: None if d is None else (d.message, cv.status_values(d)))(
            diagnostics_of(probe, n)) for n in NODES}
        logs = {n: p.output()[-1500:] for n, p in procs.items()}
        pytest.fail(f'the lockstep loop did not run: messages {counts}, last stamps {stamps}, '
                    f'diagnostics {diags}, probe executor errors {probe.executor_errors}, '
                    f'logs {logs}')
    operator = Probe('test_nodes_operator')
    request.addfinalizer(operator.close)
    lp = Loop(probe, procs, model, operator)
    yield lp
    for n, p in procs.items():
        assert p.alive(), f'{n} died:\n{p.output()[-3000:]}'
    codes = la.shutdown()
    assert all(rc == 0 for rc in codes.values()), codes


def safe_voltages(loop, since, bound=None):
    """Every voltage received since ``since`` finite and within the rail (and ``bound``)."""
    vs = [np.array(m.data) for t, m in loop.probe.sub('motor_voltages')
          if t >= since and repr(m) not in loop.injected]
    assert vs, 'no voltages in the window: the loop stalled'
    v = np.array(vs)
    assert v.shape[1] == 6 and np.all(np.isfinite(v))
    assert np.max(np.abs(v)) <= (bound or loop.voltage_limit), np.max(np.abs(v))
    return v


# ------------------------------------------------------------------ startup ----

def test_shipped_params_files_are_loaded(loop):
    for n in NODES:
        with open(SHARE / 'config' / f'{n}.yaml') as f:
            expected = yaml.safe_load(f)['/**']['ros__parameters']
        if n == 'plant_node':
            expected['mode'] = 'lockstep'                 # the -p override wins over the file
        if n == 'feedforward_node':
            expected['enable_friction'] = True
            expected['terms_decimation'] = 1
        got = loop.operator.get_parameters(n, *expected)
        for k, v in expected.items():
            assert got[k] == pytest.approx(v), (n, k, got[k], v)


def test_every_node_reports_on_diagnostics(loop):
    def all_ok():
        ds = {n: loop.diag(n) for n in NODES}
        return all(d is not None and cv.status_level(d) == 0 for d in ds.values()) and ds
    ds = loop.probe.wait_for(all_ok, 15, 'OK diagnostics of all nodes')
    for n, d in ds.items():
        assert d.hardware_id == loop.model.name
    markers = loop.probe.wait_message('markers', timeout=60)
    assert len(markers.markers) == 3 and markers.markers[0].header.frame_id == 'world'


# ------------------------------------------------------------- the loop ----

def test_feedforward_equals_inverse_dynamics_and_fk_tracks_the_plant(loop):
    model, probe = loop.model, loop.probe
    # a message on every stream before the move: the probe seeing a writer does
    # not mean the writer has matched the probe's reader yet (discovery is not
    # symmetric, ~1-3 s at worst); until then the writer sends the probe
    # nothing, and a move of ~1 s wall could pass unseen (failed this way once)
    for key in ('twist_estimate', 'setpoint_struts', 'joint_forces'):
        probe.wait_message(key, timeout=20)
    for t in probe.contract.terms():
        probe.wait_message('feedforward_terms', timeout=20, term=t)
    t0 = time.monotonic()
    goal = model.home_pose + np.array([0.02, -0.015, 0.01, 0.01, 0.015, -0.01])
    loop.move_to(goal)

    def window(key, **f):
        return {cv.header_stamp_ns(m): m for t, m in probe.sub(key, **f) if t >= t0}

    def moving_stamps():
        sp, ff, st = window('setpoint_cartesian'), window('joint_forces'), window('setpoint_struts')
        common = sorted(set(sp) & set(ff) & set(st))
        return sp, ff, st, [s for s in common if np.any(np.array(sp[s].points[0].velocities) != 0)]

    # the probe takes each topic from its own queue: let every one catch up
    # with the end of the move (the first setpoint at rest after the last
    # moving one) before comparing them stamp by stamp
    def end_of_move():
        sp = window('setpoint_cartesian')
        moving = [s for s, m in sp.items() if any(m.points[0].velocities)]
        after = [s for s in sp if moving and s > max(moving)]
        return min(after) if after else None
    try:
        end = probe.wait_for(end_of_move, 20, 'the end of the move in setpoint_cartesian')
        streams = [(k, {}) for k in ('joint_forces', 'setpoint_struts', 'pose_estimate',
                                     'true_pose', 'twist_estimate')]
        streams += [('feedforward_terms', {'term': t}) for t in probe.contract.terms()]
        for key, f in streams:
            probe.wait_for(lambda: any(s >= end for s in window(key, **f)), 20,
                           f'{probe.contract.name(key, **f)} past the end of the move')
    except TimeoutError as e:
        sp, ff, st, moving = moving_stamps()
        n_moving = sum(np.any(np.array(m.points[0].velocities) != 0) for m in sp.values())
        pytest.fail(f'{e}: {len(moving)} moving stamps common to setpoint_cartesian ({len(sp)} in '
                    f'the window, {n_moving} moving), joint_forces ({len(ff)}) and setpoint_struts '
                    f'({len(st)}); probe executor errors {probe.executor_errors}; ik_node: '
                    f'{loop.diag("ik_node")}; fk_node: {loop.diag("fk_node")}')
    sp, ff, st, moving = moving_stamps()
    assert len(moving) > 100, len(moving)
    q, qd, qdd = (np.array([getattr(sp[s].points[0], f) for s in moving])
                  for f in ('positions', 'velocities', 'accelerations'))
    res = dyn.inverse_dynamics(model, q, qd, qdd)                   # friction as the machine file
    f = np.array([ff[s].effort for s in moving])
    np.testing.assert_allclose(f, res.strut_forces, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose([ff[s].position for s in moving], kin.strut_lengths(model, q),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose([st[s].points[0].velocities for s in moving],
                               kin.strut_rates(model, q, qd), rtol=1e-9, atol=1e-12)
    # the six terms add up to the motor torque / K_a
    terms = {t: window('feedforward_terms', term=t) for t in probe.contract.terms()}
    both = [s for s in moving if all(s in terms[t] for t in terms)]
    assert len(both) > 0.5 * len(moving), (len(both), len(moving))
    total = sum(np.array([terms[t][s].effort for s in both]) for t in terms)
    idx = [moving.index(s) for s in both]
    np.testing.assert_allclose(total * model.drive.K_a, res.motor_torques[idx], rtol=1e-9, atol=1e-9)

    # FK estimate = plant pose within 1 µm / 1 µrad while moving; no unconverged pose
    est, true = window('pose_estimate'), window('true_pose')
    mv = set(moving)
    pairs = [s for s in sorted(set(est) & set(true)) if s in mv]
    assert len(pairs) > 100
    worst_p = worst_r = 0.0
    for s in pairs:
        qt = cv.pose_from_msg(true[s], 'world')
        qe = cv.pose_from_msg(est[s], 'world', qt)
        worst_p = max(worst_p, float(np.max(np.abs(qe[:3] - qt[:3]))))
        worst_r = max(worst_r, rotation_error(qe, qt))
    assert worst_p < FK_TOL and worst_r < FK_TOL, (worst_p, worst_r)
    # twist estimate = J1 l̇ = the setpoint twist, up to the tracking error
    tw = window('twist_estimate')
    with_twist = [k for k, s in enumerate(moving) if s in tw]
    assert len(with_twist) > 0.5 * len(moving)
    k = with_twist[len(with_twist) // 2]
    v_set = np.concatenate((qd[k][:3], kin.angular_velocity(q[k][3:], qd[k][3:])))
    np.testing.assert_allclose(cv.twist_from_msg(tw[moving[k]]), v_set, atol=2e-3)


def test_closed_loop_reaches_the_target(loop):
    goal = loop.model.home_pose + np.array([-0.015, 0.01, 0.02, -0.01, -0.01, 0.02])
    loop.move_to(goal)
    qe, qt = loop.wait_settled(goal)
    assert np.max(np.abs(qe[:3] - goal[:3])) < POS_TOL and rotation_error(qe, goal) < ROT_TOL
    assert np.max(np.abs(qt[:3] - goal[:3])) < POS_TOL and rotation_error(qt, goal) < ROT_TOL
    # the default following-error limit (5 mm) is far above a normal move's error
    assert loop.diag_value('feedforward_node', 'fault', None) == ''
    assert loop.diag_value('feedforward_node', 'following_error_trips', None) == '0'
    assert 0 < float(loop.diag_value('feedforward_node', 'following_error_max_m')) < 1e-3


def test_a_target_during_a_move_is_queued(loop):
    a = loop.model.home_pose + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    b = loop.model.home_pose + np.array([0.0, 0.01, -0.01, 0.0, 0.0, 0.0])
    t0 = time.monotonic()
    sa = loop.send_target(a)
    sb = loop.send_target(b)
    queued = loop.status_for(sb, states=('queued',), since=t0, timeout=10)
    assert float(queued['remaining']) > 0
    assert loop.status_for(sa, since=t0)['state'] == 'done'
    assert loop.status_for(sb, since=t0)['state'] == 'done'
    loop.hold = b
    loop.wait_settled(b)


# ------------------------------------------------------ refused targets ----

def _unreachable_cases():
    return [
        # (description, offset from home, parameters to widen on ik_node, expected reason)
        ('step bound', [0.0, -0.6, 0.0, 0.0, 0.0, 0.0], {}, 'TARGET_STEP_TOO_LARGE'),
        ('strut range', [0.0, -1.2, 0.0, 0.0, 0.0, 0.0], {'max_target_distance': 2.0},
         'STRUT_TOO_LONG'),
        ('formulation singularity', [0.0, 0.0, 0.0, 0.0, math.pi / 2 - 0.05, 0.0],
         {'max_target_rotation': 3.0}, 'FORMULATION_SINGULARITY'),
    ]


@pytest.mark.parametrize('what, offset, widen, reason', _unreachable_cases(),
                         ids=[c[0] for c in _unreachable_cases()])
def test_unreachable_target_is_refused_and_the_motion_kept(loop, what, offset, widen, reason):
    probe, model = loop.probe, loop.model
    if widen:
        assert all(r.successful for r in probe.set_parameters('ik_node', **widen))
    try:
        before = int(loop.diag_value('ik_node', f'rejected.pose_target.{reason}'))
        start = loop.hold
        goal = start + np.array([0.01, 0.0, 0.005, 0.0, 0.0, 0.0])     # a move in progress
        t0 = time.monotonic()
        s_ok = loop.send_target(goal)
        loop.status_for(s_ok, states=('moving',), since=t0, timeout=10)
        s_bad = loop.send_target(model.home_pose + np.array(offset))
        st = loop.status_for(s_bad, since=t0, timeout=10)
        assert st['state'] == 'rejected' and st['reason'] == reason, st
        assert loop.status_for(s_ok, since=t0)['state'] == 'done'          # the move went on
        loop.hold = goal
        probe.wait_for(lambda: int(loop.diag_value('ik_node', f'rejected.pose_target.{reason}'))
                       > before, 5, 'the refusal on /diagnostics')
        probe.wait_for(lambda: np.allclose(loop.last('setpoint_cartesian').points[0].positions,
                                           goal, rtol=0, atol=1e-12), 5, 'the hold at the goal')
    finally:
        if widen:
            probe.set_parameters('ik_node', **{k: {'max_target_distance': 0.5,
                                                   'max_target_rotation': 1.0}[k] for k in widen})


# ----------------------------------------------------------- bad inputs ----

NAMES = [f'strut_{i}' for i in range(1, 7)]


def _feedback(loop, mutate, stamp=None):
    m = loop.last('strut_feedback')
    pos, vel, eff = list(m.position), list(m.velocity), list(m.effort)
    names = list(m.name)
    stamp = cv.header_stamp_ns(m) if stamp is None else stamp
    pos, vel, names = mutate(pos, vel, names)
    out = cv.joint_state_to_msg(NAMES, None, None, eff, stamp)
    out.name, out.position, out.velocity = names, pos, vel
    return out


def _setpoint(loop, mutate=None, stamp=None, frame='world', dq=None):
    m = loop.last('setpoint_cartesian')
    p = m.points[0]
    q = np.array(p.positions) + (0 if dq is None else np.asarray(dq))
    stamp = cv.header_stamp_ns(m) if stamp is None else stamp
    out = cv.trajectory_to_msg(list(m.joint_names), q, p.velocities, p.accelerations, stamp, frame)
    if mutate:
        mutate(out)
    return out


def _setpoint_pose(loop, mutate=None, frame='world', stamp=None):
    """A setpoint/pose at the last Cartesian setpoint (its stamp unless given)."""
    m = loop.last('setpoint_cartesian')
    stamp = cv.header_stamp_ns(m) if stamp is None else stamp
    msg = cv.pose_stamped_to_msg(np.array(m.points[0].positions), stamp, frame)
    if mutate:
        mutate(msg.pose)
    return msg


def _target(loop, mutate=None, frame='world', stamp=None):
    msg = cv.pose_stamped_to_msg(loop.hold + np.array([0.005, 0, 0, 0, 0, 0]),
                                 loop.next_stamp() if stamp is None else stamp, frame)
    if mutate:
        mutate(msg.pose)
    return msg


YEAR = 365 * 86400 * 1_000_000_000


def _with_effort(msg, effort):
    msg.effort = list(effort)
    return msg


def _set(obj, **kw):
    for k, v in kw.items():
        setattr(obj, k, v)


BAD_INPUTS = {
    # id: (topic, message factory, [(node, code) that must count it])
    'target_nan': ('pose_target', lambda lp: _target(lp, lambda p: _set(p.position, x=math.nan)),
                   [('ik_node', 'NON_FINITE')]),
    'target_zero_quaternion': ('pose_target', lambda lp: _target(
        lp, lambda p: _set(p.orientation, x=0.0, y=0.0, z=0.0, w=0.0)),
        [('ik_node', 'BAD_QUATERNION')]),
    'target_non_unit_quaternion': ('pose_target', lambda lp: _target(
        lp, lambda p: _set(p.orientation, w=p.orientation.w * 1.5)), [('ik_node', 'BAD_QUATERNION')]),
    'target_wrong_frame': ('pose_target', lambda lp: _target(lp, frame='base_link'),
                           [('ik_node', 'BAD_FRAME')]),
    'target_stamp_backwards': ('pose_target', lambda lp: _target(lp, stamp=1),
                               [('ik_node', 'STAMP_BACKWARDS')]),
    'setpoint_nan': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, lambda m: _set(m.points[0], accelerations=[math.nan] * 6)),
        [('feedforward_node', 'NON_FINITE')]),
    'setpoint_wrong_names': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, lambda m: _set(m, joint_names=NAMES)),
        [('feedforward_node', 'BAD_JOINT_NAMES')]),
    'setpoint_wrong_length': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, lambda m: _set(m.points[0], positions=[0.0] * 5)),
        [('feedforward_node', 'BAD_LENGTH')]),
    'setpoint_wrong_frame': ('setpoint_cartesian', lambda lp: _setpoint(lp, frame='base_link'),
                             [('feedforward_node', 'BAD_FRAME')]),
    'setpoint_stamp_backwards': ('setpoint_cartesian', lambda lp: _setpoint(lp, stamp=1),
                                 [('feedforward_node', 'STAMP_BACKWARDS')]),
    'setpoint_pose_nan': ('setpoint_pose', lambda lp: _setpoint_pose(
        lp, lambda p: _set(p.position, y=math.nan)), [('fk_node', 'NON_FINITE')]),
    'setpoint_pose_zero_quaternion': ('setpoint_pose', lambda lp: _setpoint_pose(
        lp, lambda p: _set(p.orientation, x=0.0, y=0.0, z=0.0, w=0.0)),
        [('fk_node', 'BAD_QUATERNION')]),
    'setpoint_pose_wrong_frame': ('setpoint_pose', lambda lp: _setpoint_pose(lp, frame='base_link'),
                                  [('fk_node', 'BAD_FRAME')]),
    'setpoint_pose_stamp_backwards': ('setpoint_pose', lambda lp: _setpoint_pose(lp, stamp=1),
                                      [('fk_node', 'STAMP_BACKWARDS')]),
    'setpoint_jump': ('setpoint_cartesian', lambda lp: _setpoint(lp, dq=[0.05, 0, 0, 0, 0, 0]),
                      [('feedforward_node', 'SETPOINT_JUMP')]),
    'feedback_nan': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p[:5] + [math.nan], v, n)),
        [('feedforward_node', 'NON_FINITE'), ('fk_node', 'NON_FINITE')]),
    'feedback_wrong_names': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p, v, n[::-1])),
        [('feedforward_node', 'BAD_JOINT_NAMES'), ('fk_node', 'BAD_JOINT_NAMES')]),
    'feedback_wrong_length': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p, v[:4], n)),
        [('feedforward_node', 'BAD_LENGTH'), ('fk_node', 'BAD_LENGTH')]),
    'feedback_stamp_backwards': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p, v, n), stamp=1), [('feedforward_node', 'STAMP_BACKWARDS'),
                                                  ('fk_node', 'STAMP_BACKWARDS')]),
    # finite but implausible values, and stamps far ahead of the nodes' clock
    'target_huge': ('pose_target', lambda lp: _target(lp, lambda p: _set(p.position, x=1e300)),
                    [('ik_node', 'IMPLAUSIBLE')]),
    'target_stamp_ahead': ('pose_target', lambda lp: _target(lp, stamp=lp.sim_ns() + YEAR),
                           [('ik_node', 'STAMP_AHEAD')]),
    'setpoint_huge_rate': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, lambda m: _set(m.points[0], velocities=[1e300] * 6)),
        [('feedforward_node', 'IMPLAUSIBLE')]),
    'setpoint_huge_acceleration': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, lambda m: _set(m.points[0], accelerations=[0.0] * 5 + [-1e300])),
        [('feedforward_node', 'IMPLAUSIBLE')]),
    'setpoint_stamp_ahead': ('setpoint_cartesian', lambda lp: _setpoint(
        lp, stamp=lp.sim_ns() + YEAR), [('feedforward_node', 'STAMP_AHEAD')]),
    'setpoint_pose_stamp_ahead': ('setpoint_pose', lambda lp: _setpoint_pose(
        lp, stamp=lp.sim_ns() + YEAR), [('fk_node', 'STAMP_AHEAD')]),
    'feedback_huge': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p, v[:5] + [1e300], n)),
        [('feedforward_node', 'IMPLAUSIBLE'), ('fk_node', 'IMPLAUSIBLE')]),
    'feedback_effort_nan': ('strut_feedback', lambda lp: _with_effort(
        _feedback(lp, lambda p, v, n: (p, v, n)), [math.nan] * 6),
        [('feedforward_node', 'NON_FINITE'), ('fk_node', 'NON_FINITE')]),
    'feedback_stamp_ahead': ('strut_feedback', lambda lp: _feedback(
        lp, lambda p, v, n: (p, v, n), stamp=lp.sim_ns() + YEAR),
        [('feedforward_node', 'STAMP_AHEAD'), ('fk_node', 'STAMP_AHEAD')]),
    'voltages_huge': ('motor_voltages', lambda lp: cv.float_array_to_msg([1.0] * 5 + [1e300]),
                      [('plant_node', 'IMPLAUSIBLE')]),
    'voltages_nan': ('motor_voltages', lambda lp: cv.float_array_to_msg([1.0] * 5 + [math.nan]),
                     [('plant_node', 'NON_FINITE')]),
    'voltages_wrong_length': ('motor_voltages', lambda lp: cv.float_array_to_msg([1.0] * 7),
                              [('plant_node', 'BAD_LENGTH')]),
}


@pytest.mark.parametrize('case', sorted(BAD_INPUTS))
def test_bad_input_is_refused_reported_and_harmless(loop, case):
    topic, make, expect = BAD_INPUTS[case]
    probe = loop.probe
    pub = probe.wait_matched(topic, n=2 if topic == 'strut_feedback' else 1)
    keys = [(node, f'rejected.{topic}.{code}') for node, code in expect]
    before = {k: int(loop.diag_value(*k)) for k in keys}
    sp_before = np.array(loop.last('setpoint_cartesian').points[0].positions)
    sim_before = loop.sim_ns()
    t0 = time.monotonic()
    msg = make(loop)
    loop.injected.add(repr(msg))
    pub.publish(msg)
    try:
        probe.wait_for(lambda: all(int(loop.diag_value(*k)) > before[k] for k in keys), 10,
                       f'{case} counted on /diagnostics')
    except TimeoutError:
        now = {k: loop.diag_value(*k) for k in keys}
        pytest.fail(f'{case} not counted: before {before}, now {now}; diagnostics: '
                    f'{[(n, loop.diag(n)) for n, _ in expect]}')
    for node, code in expect:
        d = loop.diag(node)
        assert cv.status_level(d) >= 1 and code in d.message, (node, d.message)   # WARN, says why
    probe.wait_for(lambda: loop.sim_ns() > sim_before + 20_000_000, 20, 'the loop to go on')
    # the probe takes each topic from its own queue: wait for the voltages
    # themselves rather than assume they kept pace with the feedback
    probe.wait_for(lambda: sum(1 for t, _ in probe.sub('motor_voltages') if t >= t0) > 10, 20,
                   'voltages after the bad input')
    for n, p in loop.procs.items():
        assert p.alive(), f'{n} died on {case}:\n{p.output()[-3000:]}'
    v = safe_voltages(loop, t0, bound=30.0)          # holding needs ~1.5 V; nothing jumped
    assert v.shape[0] > 10
    sp = np.array(loop.last('setpoint_cartesian').points[0].positions)
    np.testing.assert_allclose(sp, sp_before, atol=1e-12)          # no motion was started
    if topic == 'pose_target':
        st = cv.status_values(loop.last('motion_status'))
        assert st['state'] != 'moving'


# ------------------------------------------------------------ parameters ----

@pytest.mark.parametrize('node, values, pattern', [
    ('feedforward_node', {'kp': -1.0}, 'out of range|outside'),
    ('feedforward_node', {'feedback_timeout': math.inf}, 'out of range|outside|non-finite'),
    ('ik_node', {'linear_speed': 0.0}, 'out of range|> 0'),
    ('ik_node', {'linear_speed': 1}, 'Wrong parameter type|write doubles'),
    ('ik_node', {'control_period': 0.002}, 'read-only'),
    ('plant_node', {'encoder_resolution': -1e-9}, 'out of range|outside'),
    ('fk_node', {'tolerance': 'small'}, 'Wrong parameter type|expected'),
])
def test_bad_parameter_value_is_refused(loop, node, values, pattern):
    import re
    before = loop.operator.get_parameters(node, *values)
    res = loop.operator.set_parameters(node, **values)
    assert len(res) == 1 and not res[0].successful
    assert re.search(pattern, res[0].reason), res[0].reason
    assert loop.operator.get_parameters(node, *values) == before


def test_services_answer_while_the_lockstep_loop_runs_flat_out(loop):
    """An operator's parameter get and Trigger call are answered by every
    node while the lockstep loop runs as fast as the host lets it (a move in
    progress).  The deadline is the operator's (1 s, issue 15 §6) times a
    margin for a shared host; the figures are printed (-s).
    """
    from std_srvs.srv import Trigger
    goal = loop.hold + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    t_sent = time.monotonic()
    stamp = loop.send_target(goal)
    waits = {}
    for n in NODES:
        t0 = time.monotonic()
        loop.operator.get_parameters(n, 'use_sim_time')
        waits[n] = time.monotonic() - t0
    t0 = time.monotonic()
    loop.operator.call(Trigger, loop.probe.contract.service_name('reset_fault'), Trigger.Request())
    waits['reset_fault'] = time.monotonic() - t0
    print('\n[services under load] ' + ', '.join(f'{k} {v * 1e3:.0f} ms' for k, v in waits.items()))
    assert max(waits.values()) < 5.0, waits
    assert loop.status_for(stamp, since=t_sent)['state'] == 'done'
    loop.hold = goal
