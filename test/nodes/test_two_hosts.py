"""Controller and drives on two hosts, and the link between them cut (issue 15 §1-2).

Two hosts on this machine (hexapod_control.tools.hosts): network
namespaces, plant_node on the ``drives`` host, ik_node, fk_node and
feedforward_node on the ``controller`` host, DDS over UDPv4 on the veth
link between them; the probe (this process, the root namespace) reaches
each host on a leg of its own, so it sees both sides also while the link is
down.  Skipped with the reason where namespaces cannot be made (not root,
no ``ip``, ``ip netns add`` refused).

* ``test_lockstep_demo_across_two_hosts_gives_the_one_host_summary`` — the
  lockstep demo (an arc of the circle, feedforward run; the quarter circle
  in bench/two_hosts_demo.py) with plant_node on the drives host gives the
  same contour errors as on one host: the lockstep loop is deterministic
  whatever carries its messages.
* ``test_partition`` — the real-time graph of test_restart.py (250 Hz, its
  Machine: the shipped graph, the probe's records, the operator's
  procedure) moves the platform 150 mm along X at 0.2 m/s; mid-move the
  link goes down for 0.2 s, 1 s or 5 s, then up again.  What happens
  (docs/safety.md, "A cut link"):

  - the drives (plant side): no voltages for ``command_timeout`` (0.1 s):
    their watchdog stops the struts on the brakes (COMMAND_TIMEOUT_STOP,
    category 1, latched), in every case: the platform runs on at most about
    v · (command_timeout + 2 periods) after the cut (the report of that stop
    is looked for among all since the cut: the controller's drive_enable
    false after the link is back may replace the plant's reason);
  - the controller: no feedback for ``feedback_timeout`` (0.5 s) — in the
    1 s and 5 s cases, not the 0.2 s one — its watchdog: zero voltage,
    integrator reset, ``drive_enable`` false, ERROR (category 0: the drives
    are on their brakes already);
  - the link back: the feedback returns, the setpoint (ik_node went on with
    the move) is beyond following_error_limit of the standing struts:
    feedforward_node trips into the hold at the measured lengths
    (FOLLOWING_ERROR_HOLD); the plant stays on its brakes (0.2 s: no
    drive_enable true came after the stop) or releases into that hold
    (1 s, 5 s: the watchdog's recovery sent true): nothing moves;
  - the operator's procedure (docs/safety.md): a pose_target at the
    pose_estimate, ``feedforward/reset_fault``; a target is reached.

  No process dies, nothing the probe receives is non-finite.  Only state and
  physics bounds: a stop of the loop BEFORE the cut (a stall of this shared
  host) starts the case again on a fresh graph (at most 3
  attempts, then a skip with the reasons), as test_restart.py does.
"""
import atexit
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import test_restart as restart        # its Machine, the model of this test's partition

from hexapod_control import conversions as cv
from hexapod_control.tools import graph
from hexapod_control.tools import hosts as hostlib
from ros_helpers import diagnostic_values, fail_unless_demo_ok, Launcher, Probe, require_install

PERIOD = restart.PERIOD
SPEED = restart.SPEED
LONG = restart.LONG
DURATIONS = (0.2, 1.0, 5.0)                             # s, the link down
ATTEMPTS = 3
HELD = ('FOLLOWING_ERROR_HOLD', 'FOLLOWING_ERROR_STOP')


def _make_hosts():
    why = hostlib.unavailable()
    if why:
        return None, why
    try:
        h = hostlib.Hosts('t').up()
    except hostlib.HostsError as e:
        return None, str(e)
    atexit.register(h.close)
    return h, None


# Fast DDS scans the network interfaces once per process, at its first
# participant: the probe's legs must exist before any probe of this pytest
# process (another module's tests may have made one), so the hosts are made
# at collection, once for the module, and removed by the fixture (or at exit)
HOSTS, WHY = _make_hosts()


@pytest.fixture(scope='module')
def two_hosts():
    """The two hosts (removed at the end, also on failure)."""
    if HOSTS is None:
        pytest.skip(f'no network namespaces here: {WHY}')
    try:
        yield HOSTS
    finally:
        HOSTS.close()


def test_without_root_the_reason_is_one_line(monkeypatch):
    """What a user's fresh clone sees without root: a one-line reason, nothing made."""
    monkeypatch.setattr(os, 'geteuid', lambda: 1000)
    why = hostlib.unavailable()
    assert why and '\n' not in why and 'root' in why


def test_exec_prefix_names_a_node_and_a_command():
    from hexapod_control.tools.demo import exec_prefixes
    assert exec_prefixes(['plant_node=ip netns exec hx1d', 'record=nice -n 5']) == {
        'plant_node': ['ip', 'netns', 'exec', 'hx1d'], 'record': ['nice', '-n', '5']}
    for bad in ('plant_node', 'plant_node=', 'nobody=ip netns exec x'):
        with pytest.raises(ValueError):
            exec_prefixes([bad])


# ---------------------------------------------------------------- lockstep --

FRACTION = 0.05        # of the circle: the arc's contour errors, two demo runs in ~75 s


def _demo(out, prefix_args=()):
    # one host: the environment of scripts/test.sh (LOCALHOST, shared memory); two: hosts.ENV
    env = {**os.environ, **(hostlib.ENV if prefix_args else {}), 'MPLCONFIGDIR': str(out / 'mpl')}
    r = subprocess.run([sys.executable, '-m', 'hexapod_control.tools.demo', '--circle-fraction',
                        str(FRACTION), '--runs', 'feedforward', '--no-plots', '--no-setup', '-q',
                        '--out', str(out), *prefix_args],
                       env=env, capture_output=True, text=True, timeout=600)
    fail_unless_demo_ok(out, r)
    return json.loads((out / 'summary.json').read_text())


def test_lockstep_demo_across_two_hosts_gives_the_one_host_summary(two_hosts, tmp_path):
    """Same contour errors, bit for bit, with plant_node on the other host
    (the quarter circle, ~150 s: bench/two_hosts_demo.py).
    """
    require_install(*graph.SIM_NODES)
    h = two_hosts
    one = _demo(tmp_path / 'one')
    two = _demo(tmp_path / 'two', h.demo_args())
    a, b = one['runs']['feedforward'], two['runs']['feedforward']
    keys = [k for k in a if 'contour' in k or 'error' in k]
    assert keys, sorted(a)
    print('contour error [µm], one host', a['contour_error_um'], 'two hosts', b['contour_error_um'])
    for k in keys:
        assert a[k] == b[k], (k, a[k], b[k])


# ---------------------------------------------------------------- partition --

class Machine(restart.Machine):
    """test_restart's Machine with the plant on the drives host and the
    controller on the controller host.
    """

    def __init__(self, launcher, probe, hosts):
        self.hosts = hosts
        super().__init__(launcher, probe)

    def logs(self):
        seen = sorted({n for n, _ in self.probe.node.get_node_names_and_namespaces()})
        return f'\n--- hosts: {self.hosts.describe()}; the probe sees {seen}{super().logs()}'

    def start(self, exe, extra=()):
        self.procs[exe] = self.la.start(exe, ros_args=[*self.specs[exe].ros_args(), *extra],
                                        prefix=self.hosts.node_prefix(exe), env=hostlib.ENV)
        return self.procs[exe]


@pytest.mark.parametrize('down', DURATIONS)
def test_partition(down, two_hosts, monkeypatch):
    """The link between controller and drives down for ``down`` s mid-move."""
    require_install(*graph.SIM_NODES)
    for k, v in hostlib.ENV.items():          # the probe's: SUBNET discovery, UDPv4 only
        monkeypatch.setenv(k, v)
    why = []
    h = two_hosts
    for _ in range(ATTEMPTS):
        if h.is_cut:
            h.restore()
        la = Launcher()
        probe = Probe('partition')
        try:
            _run_partition(down, Machine(la, probe, h))
            return
        except restart._Stalled as e:
            why.append(str(e))
        finally:
            if h.is_cut:
                h.restore()
            probe.close()
            la.shutdown()
    pytest.skip(f'the host stalled the loop before the cut in {ATTEMPTS} attempts: {why}')


def _controller_during(probe, t0_ns, t1_ns):
    """What feedforward_node said on /diagnostics between two stamps (all the
    probe recorded, however late it read them): its faults and its watchdog.
    """
    seen = {'watchdog': False, 'zero': False, 'reset': False, 'enable_false': False,
            'ff_error': False, 'faults': []}
    for _, arr in list(probe.sub('diagnostics')):
        if not t0_ns <= cv.header_stamp_ns(arr) <= t1_ns:
            continue
        for d in arr.status:
            if d.name.split('/')[-1] != 'feedforward_node':
                continue
            v = cv.status_values(d)
            if v.get('fault') and v['fault'] not in seen['faults']:
                seen['faults'].append(v['fault'])
            if 'no strut_feedback' in d.message:
                seen['watchdog'] = True
                seen['ff_error'] |= cv.status_level(d) == 2
                seen['enable_false'] |= v.get('drive_enable') == 'false'
                seen['zero'] |= _zeros(v.get('last_voltages_V'))
                seen['reset'] |= _zeros(v.get('integral_force_N'))
    return seen


def _zeros(text):
    """A diagnostic value '[0, 0, ...]' (six zeros)?"""
    try:
        x = json.loads(text)
    except (TypeError, ValueError):
        return False
    return isinstance(x, list) and len(x) == 6 and not any(x)


def _finite(msgs, values):
    for _, m in msgs:
        assert all(math.isfinite(x) for x in values(m)), m


def _run_partition(down, m):
    model = m.model
    home = model.home_pose
    timeout = float(graph._file_param('plant_node', 'command_timeout'))
    fb_timeout = float(graph._file_param('feedforward_node', 'feedback_timeout'))
    m.ready()
    m.record_all()
    m.to_middle_of_move(home)

    # ---- the cut
    m.hosts.cut()
    t_cut_ns, t_cut = time.time_ns(), time.monotonic()
    m.probe.spin(down)
    # the voltages feedforward_node sent while the link was down (the probe's leg),
    # from its first zero one on
    v_cut = [list(msg.data) for t, msg in m.volts if t > t_cut]
    v_cut = v_cut[next((i for i, v in enumerate(v_cut) if not any(v)), len(v_cut)):]
    m.hosts.restore()
    t_back_ns, t_back = time.time_ns(), time.monotonic()
    seen = _controller_during(m.probe, t_cut_ns, t_back_ns)

    # ---- the drives: the watchdog's brakes (the probe saw them across its leg), in
    # any plant report since the cut: the controller's drive_enable false, once the
    # link is back, may already have replaced the latched reason (DRIVE_DISABLED)
    def watchdog_stop():
        for t, arr in list(m.probe.sub('diagnostics')):
            for st in arr.status if t >= t_cut else ():
                if (st.name.split('/')[-1] == 'plant_node'
                        and cv.status_values(st).get('stop') == 'COMMAND_TIMEOUT'):
                    return st
        return None
    d = m.wait(watchdog_stop, 'the brakes')
    assert cv.status_level(d) == 2 and 'COMMAND_TIMEOUT_STOP' in d.message, d.message
    assert cv.status_values(d)['stop_category'] == '1'
    m.caught_up(t_back_ns)
    before = [(t, p) for t, p in m.true_samples() if t <= t_cut_ns]
    p_cut = before[-1][1]
    s = [(t, p) for t, p in before if t >= before[-1][0] - int(10 * PERIOD * 1e9)]
    v_cut_speed = float(np.linalg.norm(s[-1][1] - s[0][1]) / ((s[-1][0] - s[0][0]) * 1e-9))
    assert 0.5 * SPEED < v_cut_speed < 1.5 * SPEED, v_cut_speed          # at the cruise speed
    during = [(t, p) for t, p in m.true_samples(t_cut_ns) if t <= t_back_ns]
    # when the platform stood still (the plant's clock; reported: a stalled plant is
    # late by the wall clock, and its motion is bounded below all the same)
    t_still = restart._still_since(during)
    brake_s = None if t_still is None else round((t_still - t_cut_ns) * 1e-9, 3)
    # physics: the last command acts for command_timeout (plus the plant's period
    # and the one in flight) at most at the speed of the cut, then the brakes
    bound = 1.5 * v_cut_speed * (timeout + 2 * PERIOD) + 1e-3

    # ---- the controller during the cut
    if down > fb_timeout:
        assert seen['watchdog'] and seen['ff_error'] and seen['enable_false'], seen
        assert seen['zero'] and seen['reset'], seen
        assert all(not any(v) for v in v_cut), v_cut[-3:]
    # (a shorter cut: the watchdog only if the host stalled the feedback's return, reported)

    # ---- the link back: nothing moves until the operator's procedure
    rest = max(m.true_samples(), key=lambda x: x[0])[1]
    # the feedback back, the setpoint far on: a hold at the measured lengths (re-anchored
    # after the watchdog), or, when the hold latched at the stale lengths of the cut
    # (no watchdog: 0.2 s), its stage 2 at the first true lengths: zero voltage
    m.diag('feedforward_node', lambda d, v: v.get('fault') in HELD and
           'no strut_feedback' not in d.message,
           'feedforward_node holding or stopped once the feedback is back')
    t_hold = time.monotonic()
    # longer than brake_release_delay: a release into the hold would show by now
    m.probe.spin(1.5)
    d, v = diagnostic_values(m.probe, 'feedforward_node')
    ff_after = f'{v.get("fault")} (drive_enable {v.get("drive_enable")})'
    d, w = diagnostic_values(m.probe, 'plant_node')
    plant_after = f'{w.get("stop") or "released"} (brakes {w.get("brakes")})'
    new = m.true_samples(t_back_ns)
    assert new, 'no true poses after the link came back'
    drift = max(float(np.linalg.norm(p - rest)) for _, p in new)
    assert drift < 5e-4, (drift, rest, new[0], new[-1])
    motion_cut = max(float(np.linalg.norm(p - p_cut)) for _, p in m.true_samples(t_cut_ns))
    assert motion_cut < bound, (motion_cut, bound)

    # ---- the operator's procedure (docs/safety.md)
    t_proc = time.monotonic()
    q_est = m.estimate_after(t_hold)
    _finite(m.est, lambda x: [x.pose.position.x, x.pose.position.y, x.pose.position.z,
                              x.pose.orientation.w])
    _finite(m.sp, lambda x: [*x.points[0].positions, *x.points[0].velocities])
    _finite(m.volts, lambda x: list(x.data))
    m.operator_procedure(q_est, home)
    t_done = time.monotonic()
    _finite(m.true, lambda x: [x.pose.position.x, x.pose.position.y, x.pose.position.z])
    m.check_alive()
    fig = {'down_s': down, 'v_cut_m_s': round(v_cut_speed, 4), 'brakes_after_s': brake_s,
           'motion_after_cut_mm': round(1e3 * motion_cut, 3), 'bound_mm': round(1e3 * bound, 1),
           'controller_watchdog': seen['watchdog'], 'faults_during_cut': seen['faults'],
           'feedforward_after': ff_after,
           'plant_after': plant_after, 'drift_after_link_mm': round(1e3 * drift, 4),
           'link_back_to_hold_s': round(t_hold - t_back, 2),
           'procedure_s': round(t_done - t_proc, 2), 'cut_to_recovered_s': round(t_done - t_cut, 2)}
    print('partition', fig)
