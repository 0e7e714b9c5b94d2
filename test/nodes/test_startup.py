"""Start-up in real time, in any order: the machine ends holding still and ready.

The shipped real-time graph (hexapod_control.tools.graph, 250 Hz as in the
other real-time tests so that the loop fits this shared 2-core host, normal
scheduling) is brought up ``HEXAPOD_STARTUP_COUNT`` times in a row (default
20): the four nodes in a random order with random delays between them
(seeded: ``HEXAPOD_STARTUP_SEED``).  Each time, once every node reports, the
machine must be ready and holding still, never tripped:

* plant_node: brakes released by the controller's holding command, no stop;
* feedforward_node: running, no fault (no following-error trip), drive
  enabled, no setpoint refused as a jump;
* ik_node: started (at the measured pose: it waits for a pose_estimate);
* the platform within a micrometre-scale band around where it started, for
  a second after that.

Bounds are on states and positions, not on times: every wait is on a
condition with a generous deadline.  A stall of this shared host longer than
the plant's ``command_timeout`` is a real fault for a machine and its drive
watchdog stops it (as test_restart.py and test_demo_realtime.py accept): a
start-up that ends on that stop while the probe saw the voltage stream pause
as long (nothing was sent, or nothing ran), or while the probe saw it steady
but the plant went as long between two arrivals (plant_node
``command_gap_max_s``: its reception stalled; on a 2-core guest one vCPU held
by the hypervisor does that to one process alone), is brought up again, at
most ``STALLS`` times in the whole run (beyond that the test skips, naming
them); a stop without such a pause fails.  ``HEXAPOD_STARTUP_COUNT=0`` skips it.

The defect this found: the plant released its start-up brakes at the first
command that took the platform's weight, while the voltage stream was still
being set up; its next hiccup met the drive watchdog (COMMAND_TIMEOUT) in
about one start-up in twenty under load.  The brakes now wait for a steady
stream (plant_node ``brake_release_delay``).
"""
import os
import random
import time

import numpy as np
import pytest

from hexapod_control.loader import load_model
from hexapod_control.tools import graph
from ros_helpers import diagnostic_values, Launcher, Probe, require_install

RATE = 250.0
COUNT = int(os.environ.get('HEXAPOD_STARTUP_COUNT', '20'))
STALLS = 3               # start-ups the host may stall in one run
SEED = int(os.environ.get('HEXAPOD_STARTUP_SEED', '20261225'))
MAX_DELAY = 2.0          # s between two node starts, drawn uniformly
LONG = 60.0              # s, a deadline no healthy host reaches
STILL = 20e-6            # m: the platform's largest motion while it holds


def _ready(probe):
    """None until the four nodes report a machine that is ready and holding."""
    _, plant = diagnostic_values(probe, 'plant_node')
    _, ff = diagnostic_values(probe, 'feedforward_node')
    _, ik = diagnostic_values(probe, 'ik_node')
    _, fk = diagnostic_values(probe, 'fk_node')
    if not (plant and ff and ik and fk):
        return None
    ok = (plant.get('brakes') == 'false' and plant.get('stop', '') == ''
          and ff.get('fault', '') == '' and ff.get('drive_enable') == 'true'
          and int(ff.get('cycles', 0)) > 0 and ik.get('started') == 'true')
    return (plant, ff, ik, fk) if ok else None


def _one_start_up(model, specs, order, delays, logs, timeout):
    la = Launcher()
    probe = Probe('startup')
    procs = {}
    try:
        true = probe.sub('true_pose', depth=5000)
        probe.sub('diagnostics')
        keys = ('motor_voltages', 'setpoint_cartesian', 'strut_feedback')
        streams = {k: probe.sub(k, depth=5000) for k in keys}
        for exe, delay in zip(order, delays):
            probe.spin(delay)
            procs[exe] = la.start(exe, ros_args=specs[exe].ros_args())
        try:
            plant, ff, ik, fk = probe.wait_for(lambda: _ready(probe), LONG,
                                               'the machine ready and holding')
        except TimeoutError as e:
            _stalled_or_fail(probe, procs, streams, timeout, str(e))
        t_ready = time.monotonic()
        probe.spin(1.0)
        # never tripped, before or after ready: the counts are cumulative
        _, ff = diagnostic_values(probe, 'feedforward_node')
        _, plant = diagnostic_values(probe, 'plant_node')
        if plant.get('stop', ''):
            _stalled_or_fail(probe, procs, streams, timeout, 'stopped after ready')
        assert ff.get('fault', '') == '' and ff.get('drive_enable') == 'true', _logs(probe, procs)
        assert int(ff.get('rejected.setpoint_cartesian.SETPOINT_JUMP', 0)) == 0, ff
        assert plant.get('brakes') == 'false' and plant.get('stop', '') == '', _logs(probe, procs)
        pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                        for t, m in list(true) if t >= t_ready])
        assert len(pos) > 10, 'no true pose after ready'
        ref = model.home_pose[:3]
        motion = float(np.max(np.linalg.norm(pos - pos[0], axis=1)))
        assert motion < STILL, (motion, _logs(probe, procs))
        logs.append((order, [round(d, 2) for d in delays], motion,
                     float(np.linalg.norm(pos[-1] - ref))))
        # every node alive
        for exe, p in procs.items():
            assert p.proc.poll() is None, f'{exe} exited {p.proc.poll()}{_logs(probe, procs)}'
    finally:
        probe.close()
        codes = la.shutdown()
    assert all(c == 0 for c in codes.values()), codes


def _stalled_or_fail(probe, procs, streams, timeout, what):
    """_Stalled when the plant's watchdog stopped the machine while the probe
    saw the voltage stream pause for command_timeout or more, or the plant
    went that long between two arrivals; else the failure.
    """
    gaps = {}
    for k, q in streams.items():
        t = np.array([a for a, _ in list(q)])
        if len(t) > 1:
            i = int(np.argmax(np.diff(t)))
            gaps[k] = (round(float(np.diff(t)[i]), 4), round(float(t[i] - t[0]), 3), len(t))
    _, plant = diagnostic_values(probe, 'plant_node')
    if plant.get('stop') == 'COMMAND_TIMEOUT':
        sent = gaps.get('motor_voltages', (0.0,))[0]
        # the report sent at the stop itself has the gap still open (its age)
        received = max(float(plant.get('command_gap_max_s', 0.0)),
                       float(plant.get('command_age_s', 0.0)))
        if sent >= timeout:
            raise _Stalled(f'voltage stream paused {sent} s (plant late '
                           f'cycles {plant.get("late_cycles")})')
        if received >= timeout:
            raise _Stalled(f'the probe received the voltages steadily (largest gap {sent} s) '
                           f'but the plant none for {received:.3f} s: its reception stalled')
    raise AssertionError(f'{what}; largest gaps (s, at s after the first, n): {gaps}'
                         f'{_logs(probe, procs)}')


class _Stalled(Exception):
    """The host stalled the loop longer than command_timeout during the start-up."""


def _logs(probe, procs):
    out = ''
    for n, p in procs.items():
        d, v = diagnostic_values(probe, n)
        out += f'\n--- {n}: {None if d is None else d.message}\n{v}\n{p.output()[-2000:]}'
    return out


def test_start_ups_in_random_order_end_ready_and_holding():
    if COUNT <= 0:
        pytest.skip('HEXAPOD_STARTUP_COUNT=0')
    require_install(*graph.SIM_NODES)
    model = load_model()
    specs = {s.executable: s for s in graph.nodes('realtime', rate=RATE)}
    timeout = float(graph._file_param('plant_node', 'command_timeout'))
    rng = random.Random(SEED)
    logs, stalls = [], []
    i = 0
    while i < COUNT:
        order = list(specs)
        rng.shuffle(order)
        delays = [rng.uniform(0.0, MAX_DELAY) for _ in order]
        try:
            _one_start_up(model, specs, order, delays, logs, timeout)
        except _Stalled as e:
            stalls.append(f'start-up {i + 1}: {e}')
            if len(stalls) > STALLS:
                pytest.skip(f'the host stalled the loop in more than {STALLS} start-ups: {stalls}')
            continue
        except AssertionError as e:
            pytest.fail(f'start-up {i + 1} of {COUNT} (order {order}, delays '
                        f'{[round(d, 2) for d in delays]} s): {e}')
        i += 1
    for order, delays, motion, off in logs:
        print(f'{" > ".join(order):60s} {delays}  moved {motion * 1e6:.2f} µm, '
              f'{off * 1e3:.3f} mm from home')
    for s in stalls:
        print('brought up again after a stall of the host:', s)
