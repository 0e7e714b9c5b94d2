"""The demo in real time (plant on a wall-clock timer), a quarter circle at 250 Hz.

Why 250 Hz.  On this 2-core machine the four nodes, the recorder and the
demo saturate both cores at 1 kHz.  At 250 Hz the loop needs about half the
CPU; still 5-10 % of the plant's ticks come late on a quiet host, and the
host is shared.  plant_node keeps its simulated time on the wall clock (a
late tick steps the periods it missed on the held voltage, as a real drive
holds its last command: ``hexapod_control.timing.PeriodClock``), so a late
tick costs the loop feedback samples, not machine time against the
setpoints.

What a slow host may and may not change.  A stall of a process of the loop
longer than a few periods is a real fault for a machine (its drives hold a
stale voltage): the controller must then stop it safely (a setpoint-jump
hold or a following-error trip), and it does, here as on a real machine.
So a run may end in such a stop only when the recording shows the stall
(plant ticks more than STALL periods apart); the tests then check the stop
was the safe one and skip the accuracy figures, saying why.  Without a
stall the run must go through and the bounds hold.  The fixture tries twice
before accepting a stopped run.  Lockstep (test_demo.py) checks the
accuracy deterministically, whatever the host.

The bounds.  At 4 ms the default gains are designed for 25 Hz · 1 ms / 4 ms
= 6.25 Hz (control.default_gains).  Feedback alone then lags by
about a/ω_n² = 1 m/s² / (2π·6.25 Hz)² ≈ 650 µm at the ramps of the circle's
profile; with the computed-torque feedforward the feedback only corrects
what the model misses, here mostly the real-time loop's own faults (the
voltage applied a period late, late ticks, feedback and setpoint of
different instants).  We require the feedforward run's contour error below
half that lag scale, and the feedback-only run's below twice it (still a
closed loop); their ratio is not compared: in real time the loop's timing,
not the model, makes most of the error left.
"""
import json
import math
import os
import subprocess

import pytest

from hexapod_control.control import design_bandwidth
from ros_helpers import fail_unless_demo_ok, LIB, require_install

RATE = 250.0


STALL = 5          # plant ticks more than this many periods apart: the host stalled the loop
SAFE_STOPS = ('refused setpoint jumps', 'tripped on following error')


@pytest.fixture(scope='module')
def demo_rt(tmp_path_factory):
    require_install('demo', 'plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')
    for attempt in range(2):
        out = tmp_path_factory.mktemp('demo_rt')
        r = subprocess.run([str(LIB / 'demo'), '--realtime', '--quick', '--rate', f'{RATE:g}',
                            '--out', str(out), '--no-setup', '--no-plots', '--quiet'],
                           capture_output=True, text=True, timeout=600, env=dict(os.environ))
        if not (r.returncode == 1 and any(m in r.stderr for m in SAFE_STOPS)):
            break
    return out, r


def _largest_tick_gap_periods(s) -> float:
    gaps = [r['loop'].get('tick_interval_ms', {}).get('max') for r in s['runs'].values()]
    gaps = [g for g in gaps if g is not None]
    return max(gaps) * 1e-3 * RATE if gaps else math.inf


def _summary(demo_rt, accuracy=False):
    """The run's summary.json.  A run the controller stopped safely is
    accepted only with a stall in its recording; tests of ``accuracy`` then
    skip (with the stall's figures) and test_realtime_stop_is_safe checks the stop.
    """
    out, r = demo_rt
    stopped = r.returncode == 1 and any(m in r.stderr for m in SAFE_STOPS)
    if not stopped:
        fail_unless_demo_ok(out, r)
        return json.loads((out / 'summary.json').read_text())
    s = json.loads((out / 'summary.json').read_text())
    gap = _largest_tick_gap_periods(s)
    if not gap > STALL:
        fail_unless_demo_ok(out, r)                 # a stop without a stall: a fault of ours
    if accuracy:
        pytest.skip(f'the host stalled the loop twice ({gap:.1f} periods between plant '
                    f'ticks) and the controller stopped the machine safely '
                    f'({s["feedforward_final"]["fault"] or "setpoint jump hold"}): accuracy '
                    f'not judged on this run')
    return s


def test_realtime_demo_runs_through_and_writes_every_file(demo_rt):
    s = _summary(demo_rt)
    out, r = demo_rt
    assert s['mode'] == 'realtime' and s['control_period_s'] == pytest.approx(1 / RATE)
    if r.returncode == 0:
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


def test_realtime_stop_is_safe(demo_rt):
    """When the controller stopped the machine (only after a stall, see
    _summary), it did so by the documented hold, and nothing crashed.
    """
    out, r = demo_rt
    s = _summary(demo_rt)
    if r.returncode == 0:
        assert s['feedforward_final']['fault'] == ''
        return
    ff = s['feedforward_final']
    # a documented stop: the hold at the trip (stage 1), or its zero voltage on
    # the brakes when even the hold lost the limit (stage 2), or a setpoint-jump hold
    assert ff['fault'] in ('FOLLOWING_ERROR_HOLD', 'FOLLOWING_ERROR_STOP') or (
        ff['fault'] == '' and s['feedforward_rejected']), ff
    for f in ('demo.mcap', 'summary.json'):
        assert (out / f).exists()


def test_realtime_summary_has_every_column(demo_rt):
    s = _summary(demo_rt, accuracy=True)
    for run in ('feedforward', 'feedback_only'):
        r = s['runs'][run]
        for k in ('contour_error_um', 'tracking_error_um', 'fk_position_error_um'):
            assert r[k]['rms'] is not None and r[k]['max'] is not None, (run, k)
        assert r['orientation_error_arcsec']['max'] is not None
        assert r['peak_voltage_V'] is not None and len(r['peak_voltage_V']) == 6
        assert r['peak_current_A'] is not None and len(r['peak_current_A']) == 6
        loop = r['loop']
        assert loop['real_time_factor'] == 1.0
        assert 0.5 * RATE < loop['rate_hz'] < 1.05 * RATE, loop    # feedback of most periods
        assert isinstance(loop['late_cycles'], int)
        assert r['fk_position_error_um']['max'] < 1.0              # FK as in lockstep


def test_realtime_contour_error_bound(demo_rt):
    s = _summary(demo_rt, accuracy=True)
    ff, fb = s['runs']['feedforward'], s['runs']['feedback_only']
    wn = 2 * math.pi * design_bandwidth(1 / RATE)
    lag_um = 1.0 / wn ** 2 * 1e6                                     # a/ω² ≈ 650 µm
    assert ff['contour_error_um']['rms'] < 0.5 * lag_um, ff['contour_error_um']
    assert fb['contour_error_um']['rms'] < 2.0 * lag_um, (                     # still a loop
        ff['contour_error_um'], fb['contour_error_um'])
