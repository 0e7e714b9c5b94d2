"""Part programs through the ROS graph: the four installed nodes in the lockstep
loop (shipped params files), programs on ik_node's ``program`` topic.

A program runs to done on the programmed path; feed hold stops on the path
and resume finishes it; override 0.5 halves the commanded feed; abort stops
and leaves ik_node idle; a second program during a run, an unreachable and a
malformed program are refused with their line; the run_program tool's exit
codes, live and dry-run.
"""
import os
import subprocess
import time

import numpy as np
import pytest

from hexapod_control import conversions as cv
from hexapod_control.executive import program_id
from hexapod_control.model import load_model
from hexapod_control.toolpath import load_setup, W_R_M
from hexapod_control.tools._analysis import segment_distance
from ros_helpers import Launcher, LIB, Probe, require_install, SHARE

NODES = ('ik_node', 'fk_node', 'feedforward_node', 'plant_node')
CONTOUR_TOL = 10e-6      # m: the closed loop stays this close to the programmed path

# A frame of its own (G55 at the home point, unrotated), no tool: the tool tip is pₒ.
PREAMBLE = 'G21 G90 G94 G17 G91.1 G49 G61\nG10 L2 P2 X0 Y0 Z0 A0 B0 C0\nG55\n'
SQUARE = PREAMBLE + 'G1 X20 Y0 Z0 F3000\nG3 X30 Y10 I0 J10\nG1 Y20\nG1 X0 Y0\nM2\n'
LONG = PREAMBLE + 'G1 X{x} Y0 Z0 F6000\nG1 X0\nM2\n'


def long_program(x_mm=150.0, tag=''):
    """A there-and-back line along X of M (0.1 m/s); ``tag`` (a comment) makes
    the text, and so the program id, unique.
    """
    return LONG.format(x=x_mm) + (f'({tag})\n' if tag else '')


class Graph:
    def __init__(self, probe, procs, model, setup):
        self.probe = probe
        self.procs = procs
        self.model = model
        self.setup = setup

    def send(self, text):
        since = time.monotonic()
        from std_msgs.msg import String
        self.probe.pub('program').publish(String(data=text))
        return program_id(text), since

    def status(self, pid, states, since, timeout=120.0):
        m = self.probe.wait_message(
            'motion_status', lambda m: cv.status_values(m).get('program') == pid
            and cv.status_values(m).get('state') in states, timeout=timeout, since=since)
        return cv.status_values(m)

    def wait_fraction(self, pid, since, fraction, timeout=60.0):
        """Wait until program ``pid`` reports more than ``fraction`` of its path done."""
        self.probe.wait_message(
            'motion_status', lambda m: cv.status_values(m).get('program') == pid
            and float(cv.status_values(m).get('fraction', 0)) > fraction, timeout=timeout, since=since)

    def trigger(self, key):
        from std_srvs.srv import Trigger
        c = self.probe.contract
        return self.probe.call(Trigger, c.service_name(key), Trigger.Request(), timeout=20.0)

    def tip_M(self, since):
        """Tool tip (= pₒ, no tool) of every true pose received since ``since``, in M [m]."""
        ps = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                       for t, m in self.probe.sub('true_pose') if t >= since]).reshape(-1, 3)
        return (ps - self.setup.machine_origin) @ W_R_M

    def setpoints_M(self, since):
        """(positions in M, speeds [m/s]) of the Cartesian setpoints received since ``since``."""
        pts = [m.points[0] for t, m in self.probe.sub('setpoint_cartesian') if t >= since]
        p = np.array([pt.positions[:3] for pt in pts]).reshape(-1, 3)
        v = np.array([pt.velocities[:3] for pt in pts]).reshape(-1, 3)
        return (p - self.setup.machine_origin) @ W_R_M, np.linalg.norm(v, axis=-1)


@pytest.fixture(scope='module')
def graph(request):
    require_install(*NODES, 'run_program')
    model = load_model()
    la = Launcher()
    request.addfinalizer(la.shutdown)
    procs = {}
    for n in NODES:
        params = {'mode': 'lockstep'} if n == 'plant_node' else {'use_sim_time': True}
        procs[n] = la.start(n, params_files=[SHARE / 'config' / f'{n}.yaml'], params=params)
    probe = Probe('test_programs')
    request.addfinalizer(probe.close)
    for key in ('true_pose', 'setpoint_cartesian', 'motion_status', 'diagnostics', 'motor_voltages'):
        probe.sub(key)
    probe.wait_matched('program', timeout=30)
    probe.wait_matched('feed_override', timeout=30)
    vq = probe.sub('motor_voltages')
    probe.wait_for(lambda: len(vq) > 20, 60, 'the lockstep loop to run')
    g = Graph(probe, procs, model, load_setup(SHARE / 'config' / 'setup.yaml'))
    yield g
    for n, p in procs.items():
        assert p.alive(), f'{n} died:\n{p.output()[-3000:]}'
    codes = la.shutdown()
    assert all(rc == 0 for rc in codes.values()), codes


def test_a_program_runs_to_done_on_the_programmed_path(graph):
    pid, since = graph.send(SQUARE)
    st = graph.status(pid, ('running', 'rejected'), since)
    assert st['state'] == 'running', st
    done = graph.status(pid, ('done', 'rejected', 'aborted'), since)
    assert done['state'] == 'done', done
    assert float(done['fraction']) == pytest.approx(1.0)
    graph.probe.spin(0.5)
    tip = graph.tip_M(since) * 1e3                      # mm in G55 = M
    # the programmed geometry: X0→X20 line, the arc about (20, 10) r 10, X30 Y10→Y20, back to 0
    d_lines = np.min(np.stack([
        segment_distance(tip, np.array([0, 0, 0.]), np.array([20, 0, 0.])),
        segment_distance(tip, np.array([30, 10, 0.]), np.array([30, 20, 0.])),
        segment_distance(tip, np.array([30, 20, 0.]), np.array([0, 0, 0.]))]), axis=0)
    rel = tip - np.array([20.0, 10.0, 0.0])
    on_arc = (rel[:, 0] >= -1e-3) & (rel[:, 1] <= 1e-3)          # the quarter from (20,0) to (30,10)
    d_arc = np.where(on_arc, np.hypot(np.hypot(rel[:, 0], rel[:, 1]) - 10.0, rel[:, 2]), np.inf)
    contour = np.minimum(d_lines, d_arc) * 1e-3              # m
    assert len(contour) > 500
    assert float(np.max(contour)) < CONTOUR_TOL, float(np.max(contour))
    np.testing.assert_allclose(tip[-1], [0, 0, 0], atol=CONTOUR_TOL * 1e3)


def test_feed_hold_stops_on_the_path_and_resume_finishes(graph):
    pid, since = graph.send(long_program(150, 'hold'))
    assert graph.status(pid, ('running', 'rejected'), since)['state'] == 'running'
    graph.wait_fraction(pid, since, 0.15)
    r = graph.trigger('program_hold')
    assert r.success, r.message
    held = graph.status(pid, ('held',), since, timeout=60)
    t_held = time.monotonic()
    graph.probe.spin(1.0)
    p, v = graph.setpoints_M(t_held)
    assert len(p) > 10
    assert float(np.max(v)) < 1e-9                          # standing still
    assert float(np.max(np.abs(p[:, 1:]))) < 1e-9            # on the line (Y = Z = 0 in M)
    assert 0.0 < p[-1, 0] < 0.150
    assert 0.0 < float(held['fraction']) < 1.0
    r = graph.trigger('program_resume')
    assert r.success, r.message
    done = graph.status(pid, ('done', 'aborted'), since)
    assert done['state'] == 'done'
    # the whole way, hold included, on the line
    p, _ = graph.setpoints_M(since)
    assert float(np.max(np.abs(p[:, 1:]))) < 1e-9


def test_override_half_halves_the_feed(graph):
    from std_msgs.msg import Float64
    pub = graph.probe.pub('feed_override')
    pub.publish(Float64(data=0.5))
    try:
        graph.probe.spin(0.5)
        pid, since = graph.send(long_program(150, 'override'))
        assert graph.status(pid, ('running', 'rejected'), since)['state'] == 'running'
        graph.status(pid, ('done', 'aborted'), since)
        _p, v = graph.setpoints_M(since)
        assert float(np.max(v)) == pytest.approx(0.05, rel=0.01)     # 6000 mm/min × 0.5
    finally:
        pub.publish(Float64(data=1.0))
        graph.probe.spin(0.5)


def test_abort_stops_on_the_path_then_idle(graph):
    pid, since = graph.send(long_program(150, 'abort'))
    assert graph.status(pid, ('running', 'rejected'), since)['state'] == 'running'
    graph.wait_fraction(pid, since, 0.1)
    r = graph.trigger('program_abort')
    assert r.success, r.message
    st = graph.status(pid, ('aborted', 'done'), since)
    assert st['state'] == 'aborted'
    assert float(st['fraction']) < 0.9
    p, v = graph.setpoints_M(since)
    assert float(np.max(np.abs(p[:, 1:]))) < 1e-9
    # idle: a program control now has nothing to act on, a new program is accepted
    assert not graph.trigger('program_hold').success
    pid2, since2 = graph.send(PREAMBLE + 'G1 X0 Y0 Z0 F3000\nM2\n')
    assert graph.status(pid2, ('done', 'rejected'), since2)['state'] == 'done'


def test_a_second_program_during_a_run_is_refused(graph):
    pid, since = graph.send(long_program(100, 'first'))
    assert graph.status(pid, ('running', 'rejected'), since)['state'] == 'running'
    text2 = long_program(50, 'second')
    pid2, since2 = graph.send(text2)
    st = graph.status(pid2, ('rejected', 'running'), since2)
    assert (st['state'], st['reason']) == ('rejected', 'BUSY')
    assert graph.status(pid, ('done', 'aborted'), since)['state'] == 'done'


@pytest.mark.parametrize('text, line, code', [
    (PREAMBLE + 'G1 X0 Y0 Z0 F3000\nG1 X2000\nM2\n', 5, 'UNREACHABLE'),   # leaves the workspace
    (PREAMBLE + 'G1 X10 F3000\nG1 X5 Q7\nM2\n', 5, None),             # a word not supported
])
def test_infeasible_and_malformed_programs_are_rejected_with_their_line(graph, text, line, code):
    pid, since = graph.send(text)
    st = graph.status(pid, ('rejected', 'running'), since)
    assert st['state'] == 'rejected', st
    assert int(st['line']) == line, st
    if code:
        assert st['reason'].startswith(code), st


def _run_program(*args, timeout=300):
    return subprocess.run([str(LIB / 'run_program'), *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))


def test_run_program_exit_codes(graph, tmp_path):
    good = tmp_path / 'good.ngc'
    good.write_text(PREAMBLE + 'G1 X10 F3000\nG1 X0\nM2\n(run_program)\n')
    bad = tmp_path / 'bad.ngc'
    bad.write_text(PREAMBLE + 'G1 X10 F3000\nG81 X0\nM2\n')
    r = _run_program(str(good), '--wait')
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert 'done' in r.stdout
    r = _run_program(str(bad), '--wait')
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert '5:' in r.stderr                        # line:col of the G81
    r = _run_program(str(good), '--wait', '--timeout', '3', '--ros-args', '-r', '__ns:=/nobody')
    assert r.returncode == 3, (r.stdout, r.stderr)


def test_run_program_dry_run_needs_no_graph(tmp_path):
    require_install('run_program')
    good = tmp_path / 'good.ngc'
    good.write_text(PREAMBLE + 'G1 X30 F3000\nG3 X40 Y10 I0 J10\nG1 X0 Y0\nM2\n')
    out = tmp_path / 'out'
    r = _run_program(str(good), '--dry-run', '--out', str(out),
                     '--ros-args', '-r', '__ns:=/nobody')
    assert r.returncode == 0, (r.stdout, r.stderr)
    for text in ('duration', 'peak strut speed', 'drive margins', 'current', 'voltage'):
        assert text in r.stdout
    assert (out / 'program.csv').stat().st_size > 1000
    assert (out / 'program.png').stat().st_size > 1000
    data = np.genfromtxt(out / 'program.csv', delimiter=',', names=True)
    assert float(np.max(data['feed_m_s'])) <= 0.05 * 1.01            # F3000 mm/min
    bad = tmp_path / 'bad.ngc'
    bad.write_text(PREAMBLE + 'G1 X2000 F3000\nM2\n')
    r = _run_program(str(bad), '--dry-run', '--out', str(out))
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert 'REJECTED' in r.stdout + r.stderr
