"""The demo in real time (plant on a wall-clock timer), a quarter circle at 250 Hz.

Why 250 Hz.  On this 2-core machine the four nodes, the recorder and the
demo saturate both cores at 1 kHz (the loop stalls and feedforward_node
refuses the setpoint jumps: the lead's work).  At 500 Hz the loop runs, but
5–10 % of the plant's ticks come late (each loses the simulation one period)
and any other process starting meanwhile (a test, pytest itself) can stall it
for ~100 ms, which the controller refuses as a setpoint jump; at 250 Hz the
loop needs half the CPU and ~1 % of the ticks are late.  Even so a stall of
~30 ms happens (one run in three here); feedforward_node's step bound now
scales with the stamp gap (up to 10 periods, 40 ms at 250 Hz: samples a
real-time reader dropped), so only a longer stall stops the run; the fixture
retries such a run once.

The bounds.  At 4 ms the default gains are designed for 25 Hz · 1 ms / 4 ms
= 6.25 Hz (feedforward_node.default_gains).  Feedback alone then lags by
about a/ω_n² = 1 m/s² / (2π·6.25 Hz)² ≈ 650 µm at the ramps of the circle's
profile; with the computed-torque feedforward the feedback only corrects
what the model misses, here mostly the real-time loop's own faults (the
voltage applied a period late, late ticks, feedback and setpoint of
different instants).  We require the feedforward run's contour error below
half that lag scale (325 µm RMS; measured 90–160 µm).  The feedback-only
run is not compared: in real time here the loop's timing, not the model,
makes most of the error left and it varies from run to run (feedback only
measured 140–510 µm, from 0.9× to 5.6× the feedforward run's; a 2×
requirement failed a fresh-clone CI run).  Lockstep (test_demo.py) checks
the ≥ 5× of the feedforward deterministically.  The 1 ms gains at 4 ms leave the
sampled loop a gain margin of 1.6 (feedforward_node.loop_poles): the
real-time disturbances then ring or saturate the voltage.
"""
import json
import math
import os
import subprocess

import pytest

from ros_helpers import LIB, fail_unless_demo_ok, require_install

from hexapod_control.nodes.feedforward_node import design_bandwidth

RATE = 250.0


@pytest.fixture(scope='module')
def demo_rt(tmp_path_factory):
    require_install('demo', 'plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')
    # One retry, only for a run the controller stopped by refusing a setpoint
    # jump (a process of the loop stalled for more than the 10 periods the step
    # bound allows for, 40 ms here) or by a following-error trip (a stall that
    # let a strut fall 5 mm behind: 25 ms at 0.2 m/s); a second such run fails
    # the tests.
    for attempt in range(2):
        out = tmp_path_factory.mktemp('demo_rt')
        r = subprocess.run([str(LIB / 'demo'), '--realtime', '--quick', '--rate', f'{RATE:g}',
                            '--out', str(out), '--no-setup', '--no-plots', '--quiet'],
                           capture_output=True, text=True, timeout=600, env=dict(os.environ))
        if not (r.returncode == 1 and ('refused setpoint jumps' in r.stderr
                                       or 'tripped on following error' in r.stderr)):
            break
    return out, r


def _summary(demo_rt):
    out, r = demo_rt
    fail_unless_demo_ok(out, r)
    return json.loads((out / 'summary.json').read_text())


def test_realtime_demo_runs_through_and_writes_every_file(demo_rt):
    s = _summary(demo_rt)
    out, _ = demo_rt
    assert s['mode'] == 'realtime' and s['control_period_s'] == pytest.approx(1 / RATE)
    assert s['feedforward_rejected'] == {}                    # no refused setpoint
    # no trip: the plant stands on its brakes until the loop's first command
    # (hold_until_commanded), so nothing sags while the graph comes up
    assert s['feedforward_final']['following_error_trips'] == '0'
    assert s['feedforward_final']['fault'] == ''
    for f in s['files']:
        assert (out / f).exists(), f
    assert {'summary.json', 'demo.mcap', 'logs/'} <= set(s['files'])
    assert float(s['feedforward_final']['kp']) == pytest.approx(
        design_bandwidth(1 / RATE) ** 2 / 25.0 ** 2 * 1.724e7, rel=2e-3)


def test_realtime_summary_has_every_column(demo_rt):
    s = _summary(demo_rt)
    for run in ('feedforward', 'feedback_only'):
        r = s['runs'][run]
        for k in ('contour_error_um', 'tracking_error_um', 'fk_position_error_um'):
            assert r[k]['rms'] is not None and r[k]['max'] is not None, (run, k)
        assert r['orientation_error_arcsec']['max'] is not None
        assert r['peak_voltage_V'] is not None and len(r['peak_voltage_V']) == 6
        assert r['peak_current_A'] is not None and len(r['peak_current_A']) == 6
        loop = r['loop']
        assert 0.8 * RATE < loop['rate_hz'] < 1.05 * RATE, loop
        assert isinstance(loop['late_cycles'], int)
        assert r['fk_position_error_um']['max'] < 1.0              # FK as in lockstep


def test_realtime_contour_error_bound(demo_rt):
    s = _summary(demo_rt)
    ff, fb = s['runs']['feedforward'], s['runs']['feedback_only']
    wn = 2 * math.pi * design_bandwidth(1 / RATE)
    lag_um = 1.0 / wn ** 2 * 1e6                                     # a/ω² ≈ 650 µm
    assert ff['contour_error_um']['rms'] < 0.5 * lag_um, ff['contour_error_um']
    assert fb['contour_error_um']['rms'] < 2.0 * lag_um, (                     # still a loop
        ff['contour_error_um'], fb['contour_error_um'])
