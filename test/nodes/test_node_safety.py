"""Watchdogs, clamps, start-up refusals, path checks and clean stops of the nodes.

Each test starts only the processes it needs (installed executables, like
``ros2 run``) and drives them from a probe node.
"""
import signal
import time

import numpy as np
import pytest
from std_msgs.msg import Bool
import yaml

from hexapod_control import conversions as cv
from hexapod_control import kinematics as kin
from hexapod_control.loader import load_model
from ros_helpers import diagnostics_of, require_install, ROOT

NAMES = [f'strut_{i}' for i in range(1, 7)]
POSE = ['x', 'y', 'z', 'phi', 'theta', 'psi']


def pump(probe, seconds, fn, period=0.01):
    """Call fn() every ``period`` s for ``seconds`` while spinning the probe."""
    end = time.monotonic() + seconds
    nxt = time.monotonic()
    while time.monotonic() < end:
        if time.monotonic() >= nxt:
            fn()
            nxt += period
        probe.spin_once(0.002)


def diag_where(probe, node, pred, timeout=5.0, what='diagnostics'):
    """Wait for a DiagnosticStatus of ``node`` with pred(values) true; returns it."""
    def find():
        d = diagnostics_of(probe, node)
        return d if d is not None and pred(cv.status_values(d)) else None
    return probe.wait_for(find, timeout, what)


def voltages_since(probe, t0):
    return [np.array(m.data) for t, m in probe.sub('motor_voltages') if t >= t0]


def test_feedforward_watchdog_zeroes_the_voltage_without_feedback(launcher, probe):
    require_install('feedforward_node')
    model = load_model()
    ff = launcher.start('feedforward_node', params={'feedback_timeout': 0.3})
    probe.sub('motor_voltages')
    probe.sub('diagnostics')
    enable = probe.sub('drive_enable')
    pub_fb = probe.wait_matched('strut_feedback', timeout=20)
    pub_sp = probe.wait_matched('setpoint_cartesian', timeout=20)
    q = model.home_pose
    l = kin.strut_lengths(model, q)
    clock = [time.time_ns()]            # real time: stamps on the node's (system) clock

    def setpoint():
        clock[0] += 10_000_000
        pub_sp.publish(cv.trajectory_to_msg(POSE, q, np.zeros(6), np.zeros(6), clock[0], 'world'))

    def both():
        pub_fb.publish(cv.joint_state_to_msg(NAMES, l, np.zeros(6), np.zeros(6), clock[0]))
        setpoint()

    t0 = time.monotonic()
    pump(probe, 1.0, both)
    v = voltages_since(probe, t0)
    assert len(v) > 20 and all(np.any(x != 0) for x in v[-5:])     # holding against gravity
    np.testing.assert_allclose(v[-1], v[-2], rtol=1e-6)
    # feedback stops, setpoints go on: zero voltage after the timeout, ERROR reported
    t1 = time.monotonic()
    pump(probe, 1.0, setpoint)
    late = [x for t, m in probe.sub('motor_voltages') if t >= t1 + 0.5 for x in [np.array(m.data)]]
    assert late and all(not np.any(x) for x in late), late[-1]
    d = diagnostics_of(probe, 'feedforward_node')
    assert cv.status_level(d) == 2 and 'no strut_feedback' in d.message, d.message
    probe.wait_for(lambda: enable and enable[-1][1].data is False, 5, 'drive_enable false')
    # feedback back: control resumes, the drives are enabled again
    t2 = time.monotonic()
    pump(probe, 0.5, both)
    v = voltages_since(probe, t2)
    assert np.any(v[-1] != 0)
    probe.wait_for(lambda: enable[-1][1].data is True, 5, 'drive_enable true again')
    assert [m.data for _, m in enable][-2:] == [False, True]     # no flapping between
    assert ff.alive()


def test_fk_reseeds_from_the_commanded_pose_and_never_publishes_a_failure(launcher, probe):
    """fk_node, fed strut lengths of a pose 0.2 m from its last estimate (beyond
    the 0.05 m divergence guard), fails from its warm start, retries from the
    commanded pose (setpoint/pose) and publishes the true pose; lengths no
    pose has are never published and are reported.
    """
    require_install('fk_node')
    model = load_model()
    launcher.start('fk_node')
    est = probe.sub('pose_estimate')
    probe.sub('diagnostics')
    pub_fb = probe.wait_matched('strut_feedback', timeout=20)
    pub_sp = probe.wait_matched('setpoint_pose', timeout=20)
    q0 = model.home_pose
    q1 = q0 + np.array([0.2, -0.05, 0.1, 0.0, 0.05, 0.0])
    stamp = [time.time_ns()]            # real time: stamps on the node's (system) clock

    def feedback(q=None, l=None):
        stamp[0] += 1_000_000
        l = kin.strut_lengths(model, q) if l is None else l
        pub_fb.publish(cv.joint_state_to_msg(NAMES, l, np.zeros(6), np.zeros(6), stamp[0]))

    # real-time readers are best effort: repeat until the first one arrived
    probe.wait_for(lambda: feedback(q0) or len(est) > 0, 10, 'the first estimate')
    m = est[-1][1]
    np.testing.assert_allclose(cv.pose_from_msg(m, 'world', reference=q0), q0, atol=1e-9)
    sp = cv.pose_stamped_to_msg(q1 + 1e-3, stamp[0], 'world')         # commanded: near q1
    pump(probe, 0.3, lambda: pub_sp.publish(sp))
    t0 = time.monotonic()
    feedback(q1)
    m = probe.wait_message('pose_estimate', since=t0, timeout=10)
    assert cv.header_stamp_ns(m) == stamp[0]
    np.testing.assert_allclose(cv.pose_from_msg(m, 'world', reference=q1), q1, atol=1e-9)
    d = diag_where(probe, 'fk_node', lambda v: int(v.get('failures_total', 0)) >= 1,
                   what='the failed warm start counted')
    assert cv.status_values(d)['last_failure'].startswith('diverged'), cv.status_values(d)
    # lengths of no pose (one strut 0.3 m longer than its neighbours allow): no estimate, ERROR
    n = len(est)
    bad = kin.strut_lengths(model, q1) + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    feedback(l=bad)
    d = probe.wait_for(lambda: (lambda x: x if x is not None and cv.status_level(x) == 2 else None)(
        diagnostics_of(probe, 'fk_node')), 5, 'fk ERROR after the failure')
    assert 'failing' in d.message, d.message
    probe.spin(0.3)
    assert len(est) == n                          # nothing published for the bad lengths


def test_feedforward_step_bound_follows_the_stamp_gap_and_holds_on_a_jump(launcher, probe):
    """The step bound is per control period of stamp difference (a real-time
    reader drops samples of a smooth stream): 20 mm after 10 periods passes,
    20 mm after one period is refused, and the machine is then held, under
    control, at the last accepted pose (setpoint lengths of it, at rest).
    The feedback here is made up (it jumps with the setpoint, 20 mm from the
    hold): the following-error trip, which would take over, is off.
    """
    require_install('feedforward_node')
    model = load_model()
    # the stamps advance by exact periods, slower than the wall clock: a stamp
    # age bound far beyond the test's length keeps the stamp window out of it
    launcher.start('feedforward_node', params={'feedback_timeout': 5.0,
                                               'following_error_limit': 0.0,
                                               'max_stamp_age': 3600.0})
    jf = probe.sub('joint_forces')
    probe.sub('diagnostics')
    pub_fb = probe.wait_matched('strut_feedback', timeout=20)
    pub_sp = probe.wait_matched('setpoint_cartesian', timeout=20)
    q0 = model.home_pose
    t = [time.time_ns()]
    z = np.zeros(6)

    def send(q, dt_ms=1):
        t[0] += dt_ms * 1_000_000
        pub_fb.publish(cv.joint_state_to_msg(NAMES, kin.strut_lengths(model, q), z, z, t[0]))
        pub_sp.publish(cv.trajectory_to_msg(POSE, q, z, z, t[0], 'world'))

    probe.wait_for(lambda: send(q0) or len(jf) > 5, 10, 'feedforward flowing')
    q1 = q0 + np.array([0.02, 0, 0, 0, 0, 0])
    t0 = time.monotonic()
    send(q1, dt_ms=10)                                  # 20 mm in 10 periods: 2 mm per period
    m = probe.wait_message('joint_forces', lambda m: cv.header_stamp_ns(m) == t[0], since=t0)
    np.testing.assert_allclose(m.position, kin.strut_lengths(model, q1), atol=1e-12)
    q2 = q1 + np.array([0.02, 0, 0, 0, 0, 0])
    send(q2, dt_ms=1)                                   # 20 mm in one period: a jump
    d = diag_where(probe, 'feedforward_node',
                   lambda v: int(v.get('rejected.setpoint_cartesian.SETPOINT_JUMP', 0)) == 1,
                   what='the jump refused')
    assert 'holding' in cv.status_values(d)['last_rejection']
    t1 = time.monotonic()
    pump(probe, 0.3, lambda: send(q2 + np.array([0.001, 0, 0, 0, 0, 0]) * (t[0] % 7)))
    held = [m for a, m in jf if a >= t1]
    assert len(held) > 5
    for m in held:                                      # held at q1, at rest, still controlled
        np.testing.assert_allclose(m.position, kin.strut_lengths(model, q1), atol=1e-12)
        assert not np.any(m.velocity) and np.all(np.isfinite(m.effort))


def test_realtime_priority_is_applied_to_every_thread_or_reported(launcher, probe):
    """Affinity and priority: cpu_affinity pins every thread of the node; realtime_priority:
    every thread of the node runs SCHED_FIFO at it (the executor's timer thread, created
    later, inherits it), or — where the OS refuses — the node runs normally and WARNs with the reason.
    """
    import os
    require_install('fk_node')
    cpu = os.cpu_count() - 1
    node = launcher.start('fk_node', params={'realtime_priority': 7, 'cpu_affinity': f"'{cpu}'"})
    probe.sub('diagnostics')
    d = diag_where(probe, 'fk_node', lambda v: 'scheduling' in v, timeout=20,
                   what='fk_node diagnostics')
    v = cv.status_values(d)
    # cpu_affinity: every thread on that CPU (the DDS threads, the timer thread)
    assert v['cpus'] == str(cpu), v
    for tid in os.listdir(f'/proc/{node.pid}/task'):
        assert os.sched_getaffinity(int(tid)) == {cpu}, tid
    if v['scheduling'] == 'SCHED_FIFO 7':
        tids = [int(t) for t in os.listdir(f'/proc/{node.pid}/task')]
        assert len(tids) > 5                                # DDS threads and the timer thread
        for tid in tids:
            assert os.sched_getscheduler(tid) == os.SCHED_FIFO, tid
            assert os.sched_getparam(tid).sched_priority == 7, tid
    else:
        assert v['scheduling'] == 'normal' and cv.status_level(d) >= 1, v
        assert 'refused' in d.message, d.message


def test_servo_timers_tick_at_their_phase_of_the_period(launcher, probe):
    """timer_phase: ik_node's setpoints are stamped (at the tick) 0.2 of a period
    after each multiple of the period on the system clock, plant_node's feedback
    just after the multiple (its stamp is taken after the step); with another
    phase the stamps move with it.  Period 10 ms, so that the wake-up latency of
    a loaded machine (~0.1-1 ms) stays small against it.
    """
    require_install('ik_node', 'plant_node')
    P = 10_000_000
    launcher.start('plant_node', params={'control_period': 0.01, 'integration_step': 0.01,
                                         'marker_period': 0.0})
    # (no fk_node: the setpoints start at start_pose, not at a pose_estimate)
    launcher.start('ik_node', params={'control_period': 0.01, 'start_from': 'start_pose'})
    launcher.start('ik_node', params={'control_period': 0.01, 'timer_phase': 0.6,
                                      'start_from': 'start_pose'},
                   remaps={'__ns': '/other'})
    sp = probe.sub('setpoint_cartesian')
    fb = probe.sub('strut_feedback')
    c = probe.contract
    sp_q = []
    probe.node.create_subscription(c.msg_type('setpoint_cartesian'),
                                   '/other/' + c.name('setpoint_cartesian'),
                                   lambda m: sp_q.append((time.monotonic(), m)),
                                   c.qos('setpoint_cartesian'))
    for q in (sp, fb, sp_q):
        probe.wait_for(lambda: len(q) >= 60, 30, 'stamps')

    def phase_ms(q):
        ph = np.array([cv.header_stamp_ns(m) % P for _, m in list(q)[-50:]]) * 1e-6
        return float(np.median(ph))
    assert 2.0 <= phase_ms(sp) < 3.5, phase_ms(sp)
    assert 6.0 <= phase_ms(sp_q) < 7.5, phase_ms(sp_q)
    assert 0.0 <= phase_ms(fb) < 1.5, phase_ms(fb)


def test_feedforward_reports_its_own_latency_in_real_time(launcher, probe):
    """Real time: feedforward_node measures, on the system clock that stamps the
    setpoints, how old each setpoint is when its callback starts and when the
    voltages computed from it are sent; /diagnostics carries the window's
    median, p99, largest and the count over one control period (bench/ros_loop.py
    reads them).  Setpoints from ik_node at 100 Hz, feedback by hand.
    """
    require_install('ik_node', 'feedforward_node')
    model = load_model()
    launcher.start('ik_node', params={'control_period': 0.01, 'start_from': 'start_pose'})
    launcher.start('feedforward_node', params={'control_period': 0.01, 'diagnostics_period': 0.2})
    probe.sub('diagnostics')
    pub = probe.wait_matched('strut_feedback', timeout=20)
    l0 = kin.strut_lengths(model, model.home_pose)

    def feed():
        pub.publish(cv.joint_state_to_msg(NAMES, l0, np.zeros(6), np.zeros(6),
                                          stamp_ns=time.time_ns()))
    v = {}
    end = time.monotonic() + 20
    while int(v.get('setpoint_to_voltage_n', 0)) < 10 and time.monotonic() < end:
        pump(probe, 0.2, feed)
        d = diagnostics_of(probe, 'feedforward_node')
        v = cv.status_values(d) if d is not None else {}
    assert int(v.get('setpoint_to_voltage_n', 0)) >= 10, v
    p50, p99, mx = (float(v[f'setpoint_to_voltage_{k}_ms']) for k in ('p50', 'p99', 'max'))
    assert 0.0 < p50 <= p99 <= mx < 1000.0, v                  # ms, causal and plausible
    assert 0 <= int(v['setpoint_to_voltage_over_period']) <= int(v['setpoint_to_voltage_n'])
    # every setpoint's age counts, also those that made no voltages (before the
    # first feedback, or overtaken under 'latest'): positive and plausible only
    age, cb = float(v['setpoint_age_mean_ms']), float(v['setpoint_callback_mean_ms'])
    assert 0.0 < age < 1000.0 and 0.0 < cb < 1000.0, v


def test_nodes_freeze_the_start_up_heap_and_report_collections(launcher, probe):
    """runner.run freezes what start-up built (gc.freeze): /diagnostics says how
    many objects, and counts the collections of the loop and their longest pause.
    """
    require_install('ik_node')
    launcher.start('ik_node')
    probe.sub('diagnostics')
    d = diag_where(probe, 'ik_node', lambda v: 'gc_frozen_objects' in v, timeout=20,
                   what='ik_node diagnostics')
    v = cv.status_values(d)
    assert int(v['gc_frozen_objects']) > 10000, v          # numpy, rclpy, the model, the node
    assert int(v['gc_collections']) >= 0 and float(v['gc_longest_pause_ms']) < 50.0, v


def test_plant_coasts_and_reports_without_commands(launcher, probe):
    """on_command_timeout: coast (for studies; the default brakes): zero voltage
    after command_timeout, a WARN, time and feedback go on.
    """
    require_install('plant_node')
    pl = launcher.start('plant_node', params={'command_timeout': 0.2, 'marker_period': 0.0,
                                              'on_command_timeout': 'coast'})
    fb = probe.sub('strut_feedback')
    probe.sub('diagnostics')
    pub = probe.wait_matched('motor_voltages', timeout=20)
    probe.wait_for(lambda: len(fb) > 10, 20, 'feedback')
    # before its first command the machine stands on its brakes: time goes on, the
    # struts do not move (zero voltage would let gravity pull them in)
    d = diag_where(probe, 'plant_node', lambda v: v.get('commands') == '0', what='braked')
    assert 'brakes' in d.message, d.message
    assert len({tuple(m.position) for _, m in fb}) == 1
    assert len({cv.header_stamp_ns(m) for _, m in fb}) == len(fb)
    # ... and a command too weak to hold the platform does not release them
    pump(probe, 0.3, lambda: pub.publish(cv.float_array_to_msg([0.0] * 6)))
    assert len({tuple(m.position) for _, m in fb}) == 1
    assert cv.status_values(diagnostics_of(probe, 'plant_node'))['brakes'] == 'true'
    hold = _holding_voltages(probe, load_model()).tolist()
    # the brakes release after brake_release_delay (0.5 s) of such commands
    pump(probe, 1.0, lambda: pub.publish(cv.float_array_to_msg(hold)))
    v = cv.status_values(diag_where(probe, 'plant_node', lambda v: v.get('brakes') == 'false',
                                    what='commands taken'))
    # commands at ~100 Hz, steps at 1 kHz: ~9 steps in 10 on the previous step's command
    steps, repeated = int(v['steps']), int(v['steps_on_previous_command'])
    assert steps > 50 and 0.5 * steps < repeated < steps, v
    n = len(fb)
    probe.spin(1.0)                              # no more commands
    d = diag_where(probe, 'plant_node', lambda v: v.get('coasting') == 'true', what='coasting')
    assert cv.status_level(d) == 1 and 'coasting' in d.message
    assert len(fb) > n + 100                     # real time goes on, feedback too
    stamps = [cv.header_stamp_ns(m) for _, m in list(fb)[-50:]]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # beyond the rail: clamped, counted, still finite
    pub.publish(cv.float_array_to_msg([1000.0] * 6))
    diag_where(probe, 'plant_node', lambda v: int(v.get('clamped_commands', 0)) > 0,
               what='the clamp counted')
    probe.spin(0.3)
    last = fb[-1][1]
    assert np.all(np.isfinite(last.position)) and np.all(np.isfinite(last.effort))
    assert pl.alive()


def _plant_rig(launcher, probe, **params):
    """plant_node alone in real time: (feedback deque, voltage and drive_enable
    publishers, moved(since) -> largest strut travel [m] since then).
    """
    require_install('plant_node')
    launcher.start('plant_node', params={'marker_period': 0.0, **params})
    fb = probe.sub('strut_feedback')
    probe.sub('diagnostics')
    pub_v = probe.wait_matched('motor_voltages', timeout=20)
    pub_en = probe.wait_matched('drive_enable', timeout=20)

    def moved(since):
        ls = np.array([m.position for t, m in fb if t >= since])
        return float(np.ptp(ls, axis=0).max()) if len(ls) > 1 else 0.0
    return fb, pub_v, pub_en, moved


def _send_until_taken(probe, send, released=False):
    """Commands until the plant counts one (its reader may match ours later
    than we see it); ``released``: until its start-up brakes released (after
    brake_release_delay of steady commands that take the weight).
    """
    end = time.monotonic() + 20
    while time.monotonic() < end:
        pump(probe, 0.1, send)
        d = diagnostics_of(probe, 'plant_node')
        v = {} if d is None else cv.status_values(d)
        if int(v.get('commands', 0)) > 0 and (not released or v.get('brakes') == 'false'):
            return
    raise TimeoutError('plant_node took no command' + (' that released it' if released else ''))


def _holding_voltages(probe, model):
    """The voltages that hold the platform at rest where plant_node reports it
    (R times the holding currents at its pose).
    """
    import json

    from hexapod_control import plant
    d = diag_where(probe, 'plant_node', lambda v: 'pose' in v, timeout=20, what='the plant pose')
    q = np.array(json.loads(cv.status_values(d)['pose']))
    return plant.initial_state(model, q).i * model.motor.resistance


def _pump_until(probe, send, pred, what, timeout=20.0):
    """send() every 10 ms until pred() (host speed does not matter, only the outcome)."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
        pump(probe, 0.05, send)


def _plant_values(probe, pred, what, timeout=20.0):
    return cv.status_values(diag_where(probe, 'plant_node', pred, timeout, what))


def _released_only_by_a_command_that_takes_the_weight(probe, send, volts, moved, since, then):
    """Re-enabled: zero voltage (a stopped controller's output) leaves the
    brakes on — nothing moved since ``since`` — then the command ``then``
    releases them.
    """
    volts[0] = [0.0] * 6
    pump(probe, 0.5, send)
    assert moved(since) == 0.0
    assert cv.status_values(diagnostics_of(probe, 'plant_node'))['brakes'] == 'true'
    volts[0] = list(then)
    _pump_until(probe, send, lambda: cv.status_values(diagnostics_of(probe, 'plant_node'))[
        'brakes'] == 'false', 'brakes released by a command that takes the weight')


def test_plant_stands_on_its_brakes_while_the_drives_are_disabled(launcher, probe):
    """drive_enable false engages plant_node's holding brakes: the struts stop
    and stay, whatever voltage comes.  A true releases nothing while the
    commands are the zero voltage of a stopped controller (a stray true never
    drops the platform); the first command that takes the weight releases
    them, and the voltages act again.
    """
    # commands at ~100 Hz from the probe: a generous watchdog keeps its stop out of this test
    fb, pub_v, pub_en, moved = _plant_rig(launcher, probe, command_timeout=2.0)
    volts = [[30.0] * 6]                               # far from holding: the struts run
    send = lambda: pub_v.publish(cv.float_array_to_msg(volts[0]))     # noqa: E731
    _send_until_taken(probe, send)
    t0 = time.monotonic()
    _pump_until(probe, send, lambda: moved(t0) > 1e-4, 'the struts to run')   # released: it moves
    pub_en.publish(Bool(data=False))
    _plant_values(probe, lambda v: v.get('stop') == 'DRIVE_DISABLED', 'brakes engaged')
    t1 = time.monotonic()
    pump(probe, 0.5, send)
    assert moved(t1) == 0.0                              # braked: not a nanometre
    d = diagnostics_of(probe, 'plant_node')
    assert cv.status_level(d) == 1 and 'brakes' in d.message, d.message
    assert cv.status_values(d)['stop'] == 'DRIVE_DISABLED' and 'category 0' in d.message
    pub_en.publish(Bool(data=True))
    _plant_values(probe, lambda v: v.get('enabled_since_stop') == 'true', 'the re-enable noted')
    _released_only_by_a_command_that_takes_the_weight(probe, send, volts, moved, t1, [30.0] * 6)
    t4 = time.monotonic()
    _pump_until(probe, send, lambda: moved(t4) > 1e-4, 'the struts to follow again')


def test_plant_brakes_on_command_timeout_latched_until_reenabled(launcher, probe):
    """The drive's watchdog (default on_command_timeout: brake): commands stop
    -> within command_timeout the struts stand on the holding brakes, ERROR
    COMMAND_TIMEOUT_STOP with its stop category on /diagnostics; commands
    alone (even holding ones) do not release, nor does a drive_enable true
    with zero voltage (the controller's stop output); a true after the stop
    and a holding command do, and the platform stays where it stopped.
    """
    model = load_model()
    fb, pub_v, pub_en, moved = _plant_rig(launcher, probe, command_timeout=0.2)
    pub_en.publish(Bool(data=True))                     # enabled before the stop: does not count
    hold = _holding_voltages(probe, model).tolist()
    volts = [hold]
    send = lambda: pub_v.publish(cv.float_array_to_msg(volts[0]))     # noqa: E731
    _send_until_taken(probe, send, released=True)
    v = _plant_values(probe, lambda v: v.get('stop') == 'COMMAND_TIMEOUT',
                      'the watchdog stop')               # no more commands
    d = diagnostics_of(probe, 'plant_node')
    assert cv.status_level(d) == 2, d.message
    assert 'COMMAND_TIMEOUT_STOP' in d.message and 'stop category 1' in d.message, d.message
    assert v['stop_category'] == '1' and v['brakes'] == 'true', v
    t1 = time.monotonic()
    probe.wait_for(lambda: len([1 for t, _ in fb if t >= t1]) > 20, 20, 'feedback while braked')
    pump(probe, 0.5, send)                              # holding commands again: still latched
    assert moved(t1) == 0.0                             # braked, time goes on
    v = _plant_values(probe, lambda v: int(v['commands']) > 0 and v['stop'] == 'COMMAND_TIMEOUT',
                      'still latched')
    assert v['brakes'] == 'true' and v['enabled_since_stop'] == 'false', v
    volts[0] = [0.0] * 6                                 # (zero voltage, as a stopped controller)
    pub_en.publish(Bool(data=True))                     # the re-enable
    _pump_until(probe, send, lambda: cv.status_values(diagnostics_of(probe, 'plant_node')).get(
        'enabled_since_stop') == 'true', 'the re-enable noted')
    _released_only_by_a_command_that_takes_the_weight(probe, send, volts, moved, t1,
                                                      _holding_voltages(probe, model))
    assert cv.status_level(diagnostics_of(probe, 'plant_node')) == 0
    t2 = time.monotonic()
    pump(probe, 0.3, send)
    assert moved(t2) < 1e-5                              # held where it stopped


def test_lockstep_cycle_goes_on_after_hostile_setpoints_and_stamps(launcher, probe):
    """feedforward_node in lockstep (use_sim_time, stamp sync), the probe as
    plant and ik: at every step the genuine feedback and setpoint come with
    hostile ones of the same stamp — a 1e300 rate, a 1e300 acceleration, a
    setpoint and a feedback stamped a year ahead, a truncated message.  Each
    is refused with its code, and every step still gets its voltages (before:
    FloatingPointError after the stamp was marked done, and the loop stopped
    for good; a future stamp made the genuine stream 'backwards').
    """
    from rosgraph_msgs.msg import Clock
    require_install('feedforward_node')
    model = load_model()
    # (a wall-clock feedback watchdog beyond the test's length: the probe's steps are slow)
    launcher.start('feedforward_node', params={'use_sim_time': True, 'feedback_timeout': 60.0})
    volts = probe.sub('motor_voltages')
    probe.sub('diagnostics')
    pub_fb = probe.wait_matched('strut_feedback', timeout=20)
    pub_sp = probe.wait_matched('setpoint_cartesian', timeout=20)
    pub_clock = probe.wait_matched('clock', timeout=20)
    q = model.home_pose
    l = kin.strut_lengths(model, q)
    z = np.zeros(6)
    year = 365 * 86400 * 1_000_000_000
    P = 1_000_000

    def step(k, hostile):
        t = k * P
        pub_clock.publish(Clock(clock=cv.ns_to_stamp(t)))
        if hostile:
            pub_fb.publish(cv.joint_state_to_msg(NAMES, l, z, z, t + year))
            pub_sp.publish(cv.trajectory_to_msg(POSE, q, z + 1e300, z, t, 'world'))
            pub_sp.publish(cv.trajectory_to_msg(POSE, q, z, z + 1e300, t, 'world'))
            pub_sp.publish(cv.trajectory_to_msg(POSE, q, z, z, t + year, 'world'))
            pub_sp.publish(b'\x00\x01\x00\x00\x07')            # truncated: 5 bytes
        pub_fb.publish(cv.joint_state_to_msg(NAMES, l, z, z, t))
        pub_sp.publish(cv.trajectory_to_msg(POSE, q, z, z, t, 'world'))

    # the first step until the node answers it (discovery), then one step per answer
    n0 = len(volts)
    probe.wait_for(lambda: step(1, False) or len(volts) > n0, 20, 'the first voltages')
    k = 1
    for k in range(2, 42):
        n = len(volts)
        step(k, hostile=k % 2 == 0)
        probe.wait_for(lambda: len(volts) > n, 10, f'the voltages of step {k}')
    d = diag_where(probe, 'feedforward_node',
                   lambda v: int(v.get('rejected.setpoint_cartesian.IMPLAUSIBLE', 0)) >= 40
                   and int(v.get('rejected.setpoint_cartesian.STAMP_AHEAD', 0)) >= 20
                   and int(v.get('rejected.strut_feedback.STAMP_AHEAD', 0)) >= 20
                   and int(v.get('rejected.setpoint_cartesian.BAD_MESSAGE', 0)) >= 20,
                   timeout=10, what='every hostile message counted')
    v = cv.status_values(d)
    assert int(v['cycles']) >= 41 and v['numeric_failures'] == '0' and v['fault'] == '', v
    assert v['zero_outputs'] == '0', v
    rest = _rest_voltages(model, q)
    for _, m in list(volts)[-40:]:                      # every step held home, as without them
        np.testing.assert_allclose(m.data, rest, atol=1e-6)


def test_path_through_a_singularity_is_refused(launcher, probe, tmp_path):
    """A target whose end pose is fine but whose straight path crosses the
    Euler formulation singularity (a machine file with a wide |sin θ| margin).
    """
    require_install('ik_node')
    with open(ROOT / 'config' / 'hexapod.yaml') as f:
        d = yaml.safe_load(f)
    d['joints'] = {'base': 'spherical', 'platform': 'spherical'}
    d['strut']['length_range'] = [1.0, 6.0]
    d['limits'] = {'min_sin_theta': 0.5, 'max_condition': 1e6}
    machine = tmp_path / 'wide.yaml'
    machine.write_text(yaml.safe_dump(d))
    start = np.array([0.0, 0.3, 0.0, 0.0, -0.6, 0.0])
    R_goal = kin.so3_exp(np.array([1.2, 0.0, 0.0])) @ kin.rotation_zxz(start[3:])   # through θ = 0
    goal = np.concatenate((start[:3], kin.euler_zxz_from_rotation(R_goal, start[3:])))
    from hexapod_control.loader import model_from_yaml
    m = model_from_yaml(machine)
    assert kin.check_pose(m, start) == [] and kin.check_pose(m, goal) == []
    launcher.start('ik_node', params={'machine_file': str(machine), 'start_pose': start.tolist(),
                                      'start_from': 'start_pose', 'max_target_rotation': 2.0})
    probe.sub('motion_status')
    pub = probe.wait_matched('pose_target', timeout=20)
    t0 = time.monotonic()
    stamp = time.time_ns()               # real time: a stamp on the node's (system) clock
    pub.publish(cv.pose_stamped_to_msg(goal, stamp, 'world'))
    st = probe.wait_message('motion_status', lambda m: cv.status_values(m)['state'] == 'rejected',
                            since=t0)
    v = cv.status_values(st)
    assert v['reason'] == 'PATH_FORMULATION_SINGULARITY', v
    assert v['target_stamp'] == f'{stamp * 1e-9:.9f}', v
    assert 'path leaves the workspace' in st.message


def _bad_params_file(tmp_path):
    p = tmp_path / 'bad_plant.yaml'
    p.write_text('/**:\n  ros__parameters:\n    encoder_resolution: -1.0\n')
    return p


STARTUP_REFUSALS = [
    ('plant_node', {'integration_step': 0.0007}, None, 'whole multiple'),
    ('plant_node', {'mode': 'turbo'}, None, 'not one of'),
    ('ik_node', {'linear_speed': 3}, None, 'write doubles with a dot'),
    ('fk_node', {'initial_guess': [0.0, 0.3]}, None, 'expected 6'),
    ('feedforward_node', {'machine_file': '/nonexistent/hexapod.yaml'}, None, 'machine_file'),
    ('plant_node', {}, _bad_params_file, 'encoder_resolution'),
    ('fk_node', {'cpu_affinity': '3-1'}, None, 'CPU list'),
]


def test_bad_startup_parameters_are_refused_with_a_reason(launcher, tmp_path):
    require_install('ik_node', 'fk_node', 'feedforward_node', 'plant_node')
    procs = []
    for exe, params, pfile, text in STARTUP_REFUSALS:          # all at once: one start-up time
        files = [pfile(tmp_path)] if pfile else []
        procs.append((launcher.start(exe, params=params, params_files=files), text))
    for p, text in procs:
        rc = p.wait(60)
        out = p.output()
        assert rc == 2, (p.args, rc, out[-2000:])
        assert 'refusing to start' in out and text in out, (p.args, out[-2000:])


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_nodes_stop_cleanly_on_signals(launcher, probe, sig):
    require_install('fk_node', 'plant_node')
    # (fk_node on the lockstep plant's /clock: its stamps are sim time)
    procs = [launcher.start('fk_node', params={'use_sim_time': True}),
             launcher.start('plant_node', params={'mode': 'lockstep'})]
    probe.wait_message('pose_estimate', timeout=30)          # both up: plant -> fk -> estimate
    for p in procs:
        p.proc.send_signal(sig)
    for p in procs:
        assert p.wait(10) == 0, p.output()[-2000:]


# ------------------------------------------------------ following error ----

def _rest_voltages(model, q):
    """The voltages of a cycle at rest at pose q with no strut error: the
    feedforward at rest (q̇ = q̈ = 0) through (94), (95) — no PD+I, no di/dt,
    no back-emf.
    """
    from hexapod_control import drives
    from hexapod_control import dynamics as dyn
    z = np.zeros(6)
    res = dyn.inverse_dynamics(model, q, z, z, friction=model.friction.enabled)
    i = drives.motor_current_from_torque(model, res.motor_torques)
    return drives.clamp_voltage(model, drives.motor_voltage(model, i, z, z))


class _Rig:
    """feedforward_node alone in real time (sync latest), fed by hand: ``send(q,
    l)`` publishes feedback lengths l (at rest) and the setpoint q (at rest)
    with one stamp, 2 control periods after the previous (the step bound
    then allows 10 mm).
    """

    def __init__(self, launcher, probe):
        require_install('feedforward_node')
        from std_srvs.srv import Trigger
        self.model = load_model()
        self.probe = probe
        self.ff = launcher.start('feedforward_node', params={'feedback_timeout': 5.0})
        self.jf = probe.sub('joint_forces')
        self.enable = probe.sub('drive_enable')
        probe.sub('motor_voltages')
        probe.sub('diagnostics')
        self.pub_fb = probe.wait_matched('strut_feedback', timeout=20)
        self.pub_sp = probe.wait_matched('setpoint_cartesian', timeout=20)
        self.t = time.time_ns()         # stamps on the node's (system) clock
        self.Trigger = Trigger
        self.q0 = self.model.home_pose
        self.l0 = kin.strut_lengths(self.model, self.q0)

    def send(self, q, l):
        self.t = max(self.t + 2_000_000, time.time_ns())      # >= 2 periods: step bound 10 mm
        z = np.zeros(6)
        self.pub_fb.publish(cv.joint_state_to_msg(NAMES, l, z, z, self.t))
        self.pub_sp.publish(cv.trajectory_to_msg(POSE, q, z, z, self.t, 'world'))

    def pump(self, seconds, q, l):
        pump(self.probe, seconds, lambda: self.send(q, l))

    def reset(self):
        c = self.probe.contract
        return self.probe.call(self.Trigger, c.service_name('reset_fault'), self.Trigger.Request())

    def diag(self, pred, what, timeout=5.0):
        return diag_where(self.probe, 'feedforward_node', pred, timeout, what)

    def trip(self, q1):
        """Flow at home, then a setpoint at q1 with the feedback left at home:
        the strut error l(q1) - l(q0) trips the node; returns its diagnostics.
        """
        probe = self.probe
        probe.wait_for(lambda: self.send(self.q0, self.l0) or len(self.jf) > 5, 10,
                       'feedforward flowing')
        d = self.diag(lambda v: 'fault' in v and int(v.get('cycles', 0)) > 0,
                      'diagnostics of the flowing loop with the fault value')
        v = cv.status_values(d)
        assert v['fault'] == '' and v['following_error_trips'] == '0', v
        assert cv.status_level(d) == 0, d.message
        self.send(q1, self.l0)
        return self.diag(lambda v: v['fault'] == 'FOLLOWING_ERROR_HOLD', 'the trip reported')


def test_following_error_trips_into_a_hold_and_resets_only_near_the_machine(launcher, probe):
    """A setpoint 8 mm above the machine (every strut ~7 mm off, beyond the
    5 mm default) trips feedforward_node: ERROR, fault FOLLOWING_ERROR_HOLD, and
    from then on the struts are regulated to their lengths at the trip, at rest,
    whatever the setpoint: with the feedback at those lengths the voltages are
    those of a cycle at rest at the last accepted pose.  The reset is refused
    while the setpoint is far from the machine and accepted once it is back;
    the node then follows setpoints again.
    """
    rig = _Rig(launcher, probe)
    model, q0, l0 = rig.model, rig.q0, rig.l0
    q1 = q0 + np.array([0.0, 0.008, 0.0, 0.0, 0.0, 0.0])
    e = kin.strut_lengths(model, q1) - l0
    k = int(np.argmax(np.abs(e)))
    assert np.all(np.abs(e) > 0.005)                       # every strut beyond the limit
    d = rig.trip(q1)
    v = cv.status_values(d)
    assert cv.status_level(d) == 2, d.message
    assert v['following_error_trips'] == '1', v
    assert f'strut_{k + 1} {abs(e[k]):.6f} m' in d.message and 'limit 0.005 m' in d.message, \
        d.message
    assert 'stage 1' in d.message and 'reset_fault' in d.message, d.message
    # the largest error of normal operation: the tripping one (after 0 at home)
    assert float(v['following_error_max_m']) == pytest.approx(abs(e[k]), rel=1e-8)
    # holding: the setpoint stays far, the feedback at the held lengths
    t1 = time.monotonic()
    rig.pump(0.5, q1, l0)
    volts = voltages_since(probe, t1)
    rest = _rest_voltages(model, q1)
    lim = model.motor.voltage_limit
    assert len(volts) > 10
    for x in volts:
        assert np.all(np.isfinite(x)) and np.all(np.abs(x) <= lim)
        np.testing.assert_allclose(x, rest, atol=1e-6)     # not the far setpoint's saturated pull
    assert np.max(np.abs(rest)) < 0.5 * lim and np.all(np.abs(rest) > 0.1)
    held = [m for a, m in rig.jf if a >= t1]
    assert len(held) > 10
    for m in held:                                          # joint_forces: the hold's feedforward
        np.testing.assert_allclose(m.position, l0, atol=1e-12)
        assert not np.any(m.velocity) and np.all(np.isfinite(m.effort))
    # reset refused while the setpoint is 7 mm away: says how far and what to do
    r = rig.reset()
    assert not r.success, r.message
    assert f'strut_{k + 1} is {e[k]:+.6f} m' in r.message and 'pose_target' in r.message, r.message
    probe.spin(0.2)
    assert cv.status_values(diagnostics_of(probe, 'feedforward_node'))['fault'] == \
        'FOLLOWING_ERROR_HOLD'
    # the setpoint comes back to the machine (within the step bound): still held
    # until the reset, then accepted
    q2 = q0 + np.array([0.0, 0.001, 0.0, 0.0, 0.0, 0.0])
    rig.pump(0.3, q2, l0)
    assert rig.ff.alive()
    r = rig.reset()
    assert r.success, r.message
    d = rig.diag(lambda v: v['fault'] == '', 'the fault cleared')
    assert cv.status_level(d) == 0 and cv.status_values(d)['following_error_trips'] == '1', \
        d.message
    # following setpoints again: joint_forces at the setpoint q2, not the hold
    t2 = time.monotonic()
    rig.pump(0.3, q2, l0)
    after = [m for a, m in rig.jf if a >= t2]
    assert len(after) > 5
    np.testing.assert_allclose(after[-1].position, kin.strut_lengths(model, q2), atol=1e-12)
    volts = voltages_since(probe, t2)
    assert np.all(np.isfinite(volts[-1])) and np.max(np.abs(volts[-1] - rest)) > 0.1
    assert rig.reset().success                              # no fault: nothing to reset


def test_following_error_hold_lost_zeroes_the_voltage_latched(launcher, probe):
    """Stage 2: while holding, a strut that leaves its held length by less than
    the limit is pulled back (its voltage below the rest value, the others
    at it); by more than the limit the hold has failed: zero voltage,
    FOLLOWING_ERROR_STOP, latched also when the strut comes back.
    """
    rig = _Rig(launcher, probe)
    model, q0, l0 = rig.model, rig.q0, rig.l0
    q1 = q0 + np.array([0.0, 0.008, 0.0, 0.0, 0.0, 0.0])
    rig.trip(q1)
    rest = _rest_voltages(model, q1)
    lim = model.motor.voltage_limit
    # strut 3 pushed 3 mm out of its held length: pulled back, still holding
    l_out = l0 + np.array([0.0, 0.0, 0.003, 0.0, 0.0, 0.0])
    t1 = time.monotonic()
    rig.pump(0.3, q1, l_out)
    volts = voltages_since(probe, t1)
    assert len(volts) > 5
    x = volts[-1]
    assert np.all(np.isfinite(x)) and np.all(np.abs(x) <= lim)
    assert x[2] < rest[2] - 1.0, (x, rest)
    np.testing.assert_allclose(np.delete(x, 2), np.delete(rest, 2), atol=1e-6)
    assert cv.status_values(diagnostics_of(probe, 'feedforward_node'))['fault'] == \
        'FOLLOWING_ERROR_HOLD'
    # 6 mm out: the hold is lost
    l_lost = l0 + np.array([0.0, 0.0, 0.006, 0.0, 0.0, 0.0])
    rig.pump(0.1, q1, l_lost)
    d = rig.diag(lambda v: v['fault'] == 'FOLLOWING_ERROR_STOP', 'stage 2 reported')
    assert cv.status_level(d) == 2
    # the drives are stopped: drive_enable false, so a machine holds on its brakes
    probe.wait_for(lambda: rig.enable and rig.enable[-1][1].data is False, 5,
                   'drive_enable false')
    assert [m.data for _, m in rig.enable].count(False) == 1     # enabled until then
    assert 'strut_3 0.006000 m' in d.message and 'stage 2' in d.message, d.message
    # latched: zero voltage also with the strut back at the held length
    t2 = time.monotonic()
    rig.pump(0.3, q1, l0)
    volts = voltages_since(probe, t2)
    assert len(volts) > 5 and all(not np.any(x) for x in volts), volts[-1]
    assert not rig.reset().success                          # setpoint still 7 mm away
    rig.pump(0.2, q0, l0)
    r = rig.reset()
    assert r.success and 'FOLLOWING_ERROR_STOP' in r.message, r.message
    probe.wait_for(lambda: rig.enable[-1][1].data is True, 5, 'drive_enable true after the reset')
    t3 = time.monotonic()
    rig.pump(0.3, q0, l0)
    volts = voltages_since(probe, t3)
    assert len(volts) > 5
    np.testing.assert_allclose(volts[-1], _rest_voltages(model, q0), atol=1e-3)   # holding home
