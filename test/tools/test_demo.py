"""The main-job demo end to end, deterministic (lockstep) mode, a quarter circle.

The demo runs as the installed ``demo`` executable (what ``ros2 run
hexapod_control demo`` executes) and starts the four nodes and the recorder
itself; the test checks its JSON, the files it wrote and its MCAP (read back
with rosbags, independently of the demo's own reader).

The contour-error bound.  A position loop of natural frequency ω_n left
alone with an unmodelled acceleration a lags by about a/ω_n² (the force M·a
must come from the stiffness Kp = M ω_n²).  feedforward_node's gains are
designed for ω_n = 2π·25 Hz; the circle's trapezoidal ramps accelerate at
a = 1 m/s², so feedback alone should err by up to a/ω_n² ≈ 41 µm — the
feedback-only run is checked to be of that order.  With the computed-torque
feedforward the feedback only has to correct what the model and its
discrete-time implementation miss: we require the RMS contour error to be
ten times below that scale (≈ 4 µm) and at least 5× below the
feedback-only run.
"""
import json
import math
import os
import subprocess

import pytest

from hexapod_control.control import DESIGN_BANDWIDTH_HZ
from ros_helpers import fail_unless_demo_ok, LIB, require_install


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    require_install('demo', 'plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')
    out = tmp_path_factory.mktemp('demo')
    r = subprocess.run([str(LIB / 'demo'), '--quick', '--out', str(out), '--no-setup'],
                       capture_output=True, text=True, timeout=900, env=dict(os.environ))
    fail_unless_demo_ok(out, r)
    summary = json.loads((out / 'summary.json').read_text())
    return out, summary, r.stdout


def test_demo_prints_the_summary_table(demo):
    _out, _s, stdout = demo
    for text in ('contour error RMS / max [µm]', 'feedforward', 'feedback only',
                 'voltage [V]', 'current [A]', 'ff gravity [N]', 'loop rate'):
        assert text in stdout
    assert 'circle' in stdout and 'contour error' in stdout     # the progress line


def test_contour_error_bound_and_ratio(demo):
    _out, s, _ = demo
    ff, fb = s['runs']['feedforward'], s['runs']['feedback_only']
    wn = 2 * math.pi * DESIGN_BANDWIDTH_HZ
    scale_um = s['circle']['accel_m_s2'] / wn ** 2 * 1e6          # a / ω_n² ≈ 41 µm
    assert ff['contour_error_um']['rms'] < 0.1 * scale_um, ff['contour_error_um']
    assert ff['contour_error_um']['max'] < scale_um
    assert fb['contour_error_um']['rms'] >= 5 * ff['contour_error_um']['rms']
    assert s['contour_rms_ratio_feedback_over_feedforward'] >= 5
    # the feedback-only run errs on the scale the bandwidth predicts (not 100× off)
    assert 0.1 * scale_um < fb['contour_error_um']['max'] < 10 * scale_um
    # the time-matched tracking error can only be larger than the geometric one
    for run in (ff, fb):
        assert run['tracking_error_um']['rms'] >= run['contour_error_um']['rms'] * 0.99
        assert run['samples'] > 3000                       # 3.3 s of circle at 1 kHz
        # FK of 10 nm encoders: well below a micrometre
        assert run['fk_position_error_um']['max'] < 1.0
        assert len(run['peak_voltage_V']) == 6 and len(run['peak_current_A']) == 6
        assert max(run['peak_voltage_V']) <= 150.0
        for term in ('gravity', 'damping', 'rigid_inertial', 'actuator_inertial', 'coriolis',
                     'friction'):
            assert len(run['peak_feedforward_N'][term]) == 6
    assert min(ff['peak_feedforward_N']['gravity']) > 100       # a 150 kg platform hangs on them
    assert max(fb['peak_feedforward_N']['gravity']) == 0.0      # disabled: published as 0
    assert s['current_check_A'] is not None and s['current_check_A'] < 0.5


def test_demo_is_lockstep_and_complete(demo):
    _out, s, _ = demo
    assert s['mode'] == 'lockstep'
    # each run is the whole program: its lines in order, the circle among them
    runs = [p['run'] for p in s['phases']]
    assert list(dict.fromkeys(runs)) == ['feedforward', 'feedback_only', 'trapezoidal']
    for run in ('feedforward', 'feedback_only', 'trapezoidal'):
        names = [p['phase'] for p in s['phases'] if p['run'] == run]
        assert names.count('circle') == 1 and len(names) >= 5, names
        t = [(p['t0_ns'], p['t1_ns']) for p in s['phases'] if p['run'] == run]
        c = next(p for p in s['phases'] if p['run'] == run and p['phase'] == 'circle')
        assert all(a <= b for a, b in t)
        assert min(a for a, _ in t) < c['t0_ns'] < c['t1_ns'] < max(b for _, b in t)
    for run in s['runs'].values():
        assert run['loop']['late_cycles'] == 0 and run['loop']['rate_hz'] > 10
        # tick for tick: ik_node computed a setpoint for every period of the run
        # (a /clock reader that dropped ticks made lockstep runs differ under load)
        assert run['loop']['setpoint_ticks_skipped'] == 0, run['loop']
    assert int(s['plant_final']['clamped_commands']) == 0
    # the default following-error limit (5 mm) is far above the circle's error
    ff = s['feedforward_final']
    assert ff['following_error_trips'] == '0' and ff['fault'] == '', ff
    assert 0 < float(ff['following_error_max_m']) < 1e-3, ff


def test_every_file_written(demo):
    out, s, _ = demo
    for name in ('summary.json', 'demo.mcap', 'path.png', 'fig8_feedforward_terms.png',
                 'fig10_friction.png', 'voltages_currents.png'):
        p = out / name
        assert p.is_file() and p.stat().st_size > 1000, name
        assert name in s['files']
    for name in ('path.png', 'fig8_feedforward_terms.png', 'fig10_friction.png'):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    for exe in ('plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record'):
        assert (out / 'logs' / f'{exe}.log').is_file()


def test_mcap_reads_back_with_rosbags(demo):
    """Counts in the file (rosbags) = the recorder's counts; every lockstep
    cycle is in it: one voltage per plant command, one feedback per step.
    """
    from rosbags.highlevel import AnyReader
    out, s, _ = demo
    counts = s['mcap']['counts']
    with AnyReader([out / 'demo.mcap']) as reader:
        in_file = {}
        for c in reader.connections:
            in_file[c.topic] = in_file.get(c.topic, 0) + c.msgcount
        assert in_file == dict(counts)
        # a few messages of every package topic deserialise
        seen = set()
        for conn, _t, raw in reader.messages():
            if conn.topic not in seen:
                reader.deserialize(raw, conn.msgtype)
                seen.add(conn.topic)
        # the stamps of the plant's three per-step topics
        stamps = {'/strut_feedback': set(), '/plant/true_pose': set(), '/clock': set()}
        conns = [c for c in reader.connections if c.topic in stamps]
        for conn, _t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            t = m.clock if conn.topic == '/clock' else m.header.stamp
            stamps[conn.topic].add(t.sec * 1_000_000_000 + t.nanosec)
    commands = int(s['plant_final']['commands'])
    steps = int(s['plant_final']['steps'])
    assert counts['/motor_voltages'] == commands
    assert counts['/feedforward/joint_forces'] == commands
    for term in ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity',
                 'friction'):
        assert counts[f'/feedforward/terms/{term}'] == commands
    assert s['mcap']['unique_feedback_stamps'] == steps + 1       # t = 0 and every step
    # every step's feedback, true pose and clock are in the file (the counts
    # may differ by the plant's republications at start-up, which depend on
    # when each subscription matched)
    fb = stamps['/strut_feedback']
    assert stamps['/plant/true_pose'] == fb, ('true_pose', sorted(fb ^ stamps['/plant/true_pose'])[:20])
    # /clock is best effort (the contract's clock profile, as everywhere in ROS): a
    # recorder starved of CPU may lose a few (its DDS receive thread at normal
    # priority beside the loop: 21 of 16089, in bursts of 1-3, in one fresh-clone
    # run once the loop got faster); none may be invented
    assert stamps['/clock'] <= fb, ('clock', sorted(stamps['/clock'] - fb)[:20])
    assert len(stamps['/clock']) >= 0.99 * len(fb), ('clock', sorted(fb - stamps['/clock'])[:20])
    assert len(stamps['/strut_feedback']) == steps + 1
    assert counts['/setpoint/cartesian'] >= commands
    assert counts['/program'] == 3                                # one per run
    assert counts['/motion_status'] > 0 and counts['/diagnostics'] > 0


# rows of the printed summary that are not the loop's: the wall clock, and
# fk_node's estimate error, outside the loop (nothing feeds back from it) and
# taken over the recorded estimates (seen to differ between two runs of the
# same graph in the third run's max: 0.0291 against 0.0316 µm)
NOT_THE_LOOP = ('loop rate', 'FK estimate error')


def _table(stdout: str) -> list:
    """The printed summary, from 'Summary:' on, without NOT_THE_LOOP's rows."""
    lines = stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith('Summary:'))
    return [line for line in lines[start:] if line.strip() and not line.startswith('[demo]')
            and not any(k in line for k in NOT_THE_LOOP)]


def test_composed_nodes_give_the_same_summary_to_the_digit(demo, tmp_path):
    """``demo --composed`` (the four nodes in one process, each with the
    arguments it has as its own process): the lockstep loop is deterministic
    whatever runs its nodes, so every printed figure of the loop in the three
    runs is the same (NOT_THE_LOOP: the rows that are not the loop's).  Not
    bit for bit: two runs of the same four processes gave the trapezoidal
    run's contour error RMS 0.060950 and 0.061004 µm (printed 0.06 both).
    """
    require_install('composed')
    _out, _summary, stdout = demo
    r = subprocess.run([str(LIB / 'demo'), '--quick', '--composed', '--no-plots', '--out',
                        str(tmp_path), '--no-setup'],
                       capture_output=True, text=True, timeout=900, env=dict(os.environ))
    fail_unless_demo_ok(tmp_path, r)
    assert 'feedforward_node (one process)' in r.stdout, r.stdout[-2000:]
    assert _table(r.stdout) == _table(stdout)
