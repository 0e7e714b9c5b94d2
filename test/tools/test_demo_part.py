"""The demo with a model that is not the machine, then the part, in one
lockstep run: ``demo --quick --part --runs feedback_only,feedforward
--true-machine config/true_machines/payload_20.yaml`` (the part follows a
feedforward run, as in the full demo: no switch of the feedforward, and the
transient of the feedback's integrator it brings, just before the part).

Payload.  The plant's platform is 20 % heavier (and its inertia), its centre
of mass 32 mm away from the controller's.  The lockstep run is
deterministic: on the quarter circle it gives 0.17 µm RMS contour error with
the feedforward against 2.11 µm with feedback only, a ratio of 12.3 (44 with
the exact model; docs/demo.md has the table; run in the order feedforward,
feedback_only; the other order changes the feedforward's start, not its
circle).  The test asks for half of that ratio (6): a model 20 % off must
still leave the feedforward far ahead, and the margin covers another
platform's floating point, not the host's speed (lockstep does not depend on
it).

The part.  config/programs/part_pocket.ngc after the circle's runs, with the
feedforward, from where the circle program left the machine: every line of
it run and windowed, its contour error (tool tip against the planned path)
within the bound the circle's feedforward meets (a tenth of a/ω_n², ≈ 4 µm;
the pocket's path accelerations stay below the circle's 1 m/s²; measured
0.24 µm RMS, 1.2 µm max on this machine), part_feed.png and its figures in
summary.json.
"""
import json
import math
import os
import subprocess

import pytest

from hexapod_control.control import DESIGN_BANDWIDTH_HZ
from hexapod_control.model import share_file
from hexapod_control.tools._plots import line_labels
from ros_helpers import fail_unless_demo_ok, LIB, require_install


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    require_install('demo', 'plant_node', 'ik_node', 'fk_node', 'feedforward_node', 'record')
    out = tmp_path_factory.mktemp('demo_part')
    payload = share_file('config', 'true_machines', 'payload_20.yaml')
    r = subprocess.run([str(LIB / 'demo'), '--quick', '--part', '--runs', 'feedback_only,feedforward',
                        '--true-machine', payload, '--out', str(out), '--no-setup'],
                       capture_output=True, text=True, timeout=1200, env=dict(os.environ))
    fail_unless_demo_ok(out, r)
    return out, json.loads((out / 'summary.json').read_text()), r.stdout


def _scale_um(s):
    return s['circle']['accel_m_s2'] / (2 * math.pi * DESIGN_BANDWIDTH_HZ) ** 2 * 1e6   # ≈ 41 µm


def test_payload_feedforward_still_beats_feedback_only(demo):
    _out, s, stdout = demo
    assert s['true_machine'].endswith('payload_20.yaml')
    assert 'plant ' in stdout.split('Summary:', 1)[1].splitlines()[0]
    ff, fb = s['runs']['feedforward'], s['runs']['feedback_only']
    assert s['contour_rms_ratio_feedback_over_feedforward'] >= 6, (ff['contour_error_um'],
                                                                   fb['contour_error_um'])
    assert ff['contour_error_um']['rms'] < 0.1 * _scale_um(s)
    # feedback alone errs on the scale of its bandwidth, model or no model
    assert 0.1 * _scale_um(s) < fb['contour_error_um']['max'] < 10 * _scale_um(s)
    assert s['friction_simulated'] is False and s['friction_compensated'] is False


def test_the_part_runs_after_the_circle(demo):
    _out, s, _ = demo
    runs = [p['run'] for p in s['phases']]
    assert list(dict.fromkeys(runs)) == ['feedback_only', 'feedforward', 'part']
    part = [p for p in s['phases'] if p['run'] == 'part']
    assert not any(p['phase'] == 'circle' for p in part)
    # every motion line of the program has its window, in program order
    text = (_out / 'part.ngc').read_text()
    labels = line_labels(text)
    ran = [labels[p['line']] for p in part]
    for n in ('N10', 'N30', 'N40', 'N60', 'N70', 'N90', 'N100', 'N120', 'N140', 'N150'):
        assert n in ran, (n, ran)
    t = [(p['t0_ns'], p['t1_ns']) for p in part]
    assert all(a <= b for a, b in t) and t == sorted(t)
    circle_end = max(p['t1_ns'] for p in s['phases'] if p['run'] != 'part')
    assert t[0][0] > circle_end
    assert s['program_duration_s']['jerk_limited'] > 0


def test_the_part_is_machined_within_the_bound(demo):
    _out, s, stdout = demo
    r = s['runs']['part']
    ce, te = r['contour_error_um'], r['tracking_error_um']
    assert r['samples'] > 10_000                                 # 14 s of program at 1 kHz
    assert 0 < ce['rms'] <= ce['max'] < _scale_um(s)
    assert ce['rms'] < 0.1 * _scale_um(s)
    # the path's distance can only be below the same tick's setpoint's
    assert ce['rms'] <= te['rms'] * 1.01 and ce['max'] <= te['max'] * 1.01
    assert max(r['peak_voltage_V']) <= 150.0
    p = s['part']
    assert p['program'].endswith('part_pocket.ngc') and p['lines'] > 20
    assert 0 < p['peak_strut_speed_usage'] <= 1.01
    assert 0 < p['peak_strut_acceleration_usage'] <= 1.01
    assert len(p['current_margin']) == 6 and 0 < max(p['voltage_margin']) <= 1.0
    assert 'part (ff)' in stdout


def test_part_figure_written(demo):
    out, s, _ = demo
    for name in ('part_feed.png', 'path.png', 'part.ngc', 'program.ngc'):
        assert (out / name).is_file() and (out / name).stat().st_size > 200, name
    assert (out / 'part_feed.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'part_feed.png' in s['files']
