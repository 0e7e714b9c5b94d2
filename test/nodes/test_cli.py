"""What a user types, through the real command line: ``ros2 run``, ``ros2
launch``, ``ros2 topic pub/echo/hz``, ``ros2 param describe/set``, ``ros2
service call``, ``ros2 node list`` (the real ros2cli and launch, jazzy; scripts/
test.sh installs them from ../shared/tools where that exists, else these
tests skip), and ``bringup`` + ``target`` + ``monitor`` (the PyPI path; no
ros2 needed).  The commands of docs/quickstart.md are these.

Each graph is waited for on conditions (node list, messages), never a fixed
time, and stopped as Ctrl-C in its terminal stops it: SIGINT to its process
group.  The environment is scripts/test.sh's (own ROS_DOMAIN_ID, LOCALHOST
discovery, ROS_LOG_DIR in a temp dir); the ros2 daemon it starts is stopped
at the end.
"""
from __future__ import annotations

import importlib.util
import itertools
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from hexapod_control import conversions as cv
from ros_helpers import LIB, log_dir, Probe, require_install, SHARE

NODES = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node')
CFG = SHARE / 'config'
# docs/quickstart.md's target: 20 mm along X from home, platform horizontal
TARGET = ('{header: {frame_id: world}, pose: {position: {x: 0.02, y: 0.3, z: 0.0}, '
          'orientation: {x: -0.7071068, y: 0.0, z: 0.0, w: 0.7071068}}}')
TARGET_Q = np.array([0.02, 0.3, 0.0, 0.0, -np.pi / 2, 0.0])
POS_TOL = 1e-4           # m: the loop settles within 10 µm (test_nodes); the estimate here is a snapshot
_counter = itertools.count()


def need_ros2(launch: bool = False):
    require_install(*NODES)
    if shutil.which('ros2') is None:
        pytest.skip('no ros2 CLI: scripts/test.sh installs it from ../shared/tools, absent here')
    if launch and any(importlib.util.find_spec(m) is None
                      for m in ('launch_ros', 'ros2launch', 'composition_interfaces')):
        pytest.skip('no ros2 launch: scripts/test.sh installs it from ../shared/tools, absent here')


class Terminal:
    """One command as if typed in its own terminal: own process group, output
    in a log file; ``ctrl_c()`` is SIGINT to the group.
    """

    def __init__(self, *argv: str, env: dict | None = None):
        self.argv = [str(a) for a in argv]
        name = re.sub(r'\W+', '_', ' '.join(self.argv[:3]))[:60]
        self.log_path = log_dir() / f'cli-{os.getpid()}-{next(_counter)}-{name}.log'
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     env={**os.environ, **(env or {})})

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def alive(self) -> bool:
        return self.proc.poll() is None

    def ctrl_c(self, timeout: float = 30.0) -> int:
        """SIGINT to the process group (the terminal's Ctrl-C); the exit status."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(timeout)
        finally:
            self.kill()

    def kill(self):
        """Whatever is left of the group: SIGTERM, then SIGKILL."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.proc.pid, 0)
            except (ProcessLookupError, PermissionError):
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(5)
            except (ProcessLookupError, PermissionError, subprocess.TimeoutExpired):
                pass
        if not self._log.closed:
            self._log.close()

    def wait_output(self, pattern: str, timeout: float = 90.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.output())
            if m:
                return m
            if not self.alive():
                break
            time.sleep(0.2)
        pytest.fail(f'{" ".join(self.argv)}: no {pattern!r} in its output (status '
                    f'{self.proc.poll()}):\n{self.output()[-3000:]}')


@pytest.fixture
def terminals(request):
    opened = []

    def open_(*argv, env=None):
        t = Terminal(*argv, env=env)
        opened.append(t)
        return t
    yield open_
    for t in opened:
        t.kill()


def run(*argv, timeout=90.0, env=None) -> subprocess.CompletedProcess:
    """A command that ends by itself (ros2 topic echo --once, param set, ...)."""
    return subprocess.run([str(a) for a in argv], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, stdin=subprocess.DEVNULL)


def until(cmd, ok, what: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    """Re-run ``cmd`` (a tuple) until ok(result) (discovery takes its time)."""
    deadline = time.monotonic() + timeout
    r = None
    while time.monotonic() < deadline:
        try:
            r = run(*cmd, timeout=max(5.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            continue
        if ok(r):
            return r
        time.sleep(0.5)
    pytest.fail(f'{what}: {" ".join(map(str, cmd))} never succeeded; last: '
                f'{None if r is None else (r.returncode, r.stdout[-1500:], r.stderr[-1500:])}')


def node_list() -> set:
    r = run('ros2', 'node', 'list', timeout=60)
    return {n for n in r.stdout.split() if n.startswith('/')} if r.returncode == 0 else set()


def wait_nodes(names, ns: str = '', timeout: float = 120.0):
    want = {f'{ns}/{n}' for n in names}
    deadline = time.monotonic() + timeout
    seen = set()
    while time.monotonic() < deadline:
        seen = node_list()
        if want <= seen:
            return seen
        time.sleep(0.5)
    pytest.fail(f'ros2 node list: {sorted(want - seen)} missing (saw {sorted(seen)})')


@pytest.fixture(scope='module', autouse=True)
def ros2_daemon():
    """The daemon the CLI starts on first use: stopped after this module."""
    yield
    if shutil.which('ros2'):
        run('ros2', 'daemon', 'stop', timeout=60)


@pytest.fixture
def probe(request):
    p = Probe('test_cli')
    request.addfinalizer(p.close)
    return p


def reached(probe: Probe, q, timeout: float = 120.0):
    """motion_status 'done', then pose_estimate within POS_TOL of q (root namespace)."""
    probe.wait_message('motion_status', lambda m: cv.status_values(m).get('state') == 'done',
                       timeout=timeout)

    def close():
        sub = probe.sub('pose_estimate')
        if not sub:
            return False
        qe = cv.pose_from_msg(sub[-1][1], 'world', q)
        return bool(np.max(np.abs(qe[:3] - q[:3])) < POS_TOL)
    probe.wait_for(close, timeout, f'pose_estimate within {POS_TOL} m of the target')


def at_target(r) -> bool:
    """The output of ``ros2 topic echo <pose_estimate> --once`` is within POS_TOL of TARGET_Q."""
    m = re.search(r'position:\s+x: (\S+)\s+y: (\S+)\s+z: (\S+)', r.stdout)
    return bool(r.returncode == 0 and m and np.max(np.abs(
        np.array([float(v) for v in m.groups()]) - TARGET_Q[:3])) < POS_TOL)


def diag_values(probe, fqn: str, key: str, timeout=60.0) -> dict:
    """The values of the newest /diagnostics status of node ``fqn`` that has ``key``."""
    def have():
        for _, arr in reversed(probe.sub('diagnostics')):
            for st in arr.status:
                if st.name == fqn and key in cv.status_values(st):
                    return cv.status_values(st)
        return None
    return probe.wait_for(have, timeout, f'{fqn} /diagnostics with {key}')


# --------------------------------------------------------------- ros2 run ----

def test_ros2_pkg_prefix_finds_the_params_files():
    """``CFG=$(ros2 pkg prefix hexapod_control)/share/hexapod_control/config``
    (the README's apt section) holds the params files its commands name.
    """
    need_ros2()
    r = run('ros2', 'pkg', 'prefix', 'hexapod_control', timeout=60)
    assert r.returncode == 0, r.stderr
    cfg = Path(r.stdout.strip()) / 'share' / 'hexapod_control' / 'config'
    assert cfg.resolve() == CFG.resolve(), (cfg, CFG)
    for n in NODES:
        assert (cfg / f'{n}.yaml').is_file(), n


# The ros2 commands of the README's apt section and the tests here that run them.
APT_COMMANDS = {
    'ros2 pkg prefix hexapod_control': 'test_ros2_pkg_prefix_finds_the_params_files',
    'ros2 run hexapod_control plant_node --ros-args --params-file': 'run_graph',
    'ros2 run hexapod_control ik_node --ros-args --params-file': 'run_graph',
    'ros2 run hexapod_control fk_node --ros-args --params-file': 'run_graph',
    'ros2 run hexapod_control feedforward_node --ros-args --params-file': 'run_graph',
    'ros2 run hexapod_control target 20 300 0 mm --wait': 'test_ros2_run_target_wait',
    'ros2 topic pub --once /pose_target geometry_msgs/msg/PoseStamped':
        'test_ros2_topic_pub_target_is_reached',
    'ros2 topic echo /motion_status': 'test_ros2_topic_pub_target_is_reached',
    'ros2 topic echo /feedforward/terms/gravity': 'test_ros2_topic_echo_a_feedforward_term_once',
    'ros2 param describe /feedforward_node kp': 'test_ros2_param_describe_and_a_refused_set',
    'ros2 launch hexapod_control sim.launch.py': 'test_ros2_launch_sim_real_time_default',
}


def test_every_ros2_command_of_the_readme_apt_section_is_run_here():
    """Each ``ros2`` command the README's apt section tells users to type is
    one of APT_COMMANDS, whose tests (in this file) run it.
    """
    readme = (Path(__file__).resolve().parents[2] / 'README.md').read_text()
    section = readme.split('## On an apt-installed ROS 2 Jazzy', 1)[1].split('\n## ', 1)[0]
    section = re.sub(r'(^|\s)# .*', '', section, flags=re.M)           # shell comments
    commands = [' '.join(c.split()) for c in re.findall(r'(ros2 [^`\n#\\$)"]+)', section)]
    assert len(commands) >= len(APT_COMMANDS), commands
    src = Path(__file__).read_text()
    for c in commands:
        covered = [k for k in APT_COMMANDS if c.startswith(k) or k.startswith(c.strip())]
        assert covered, f'the README tells users to type {c!r}, which no test here runs'
        for k in covered:
            assert f'def {APT_COMMANDS[k]}(' in src, APT_COMMANDS[k]


@pytest.fixture(scope='class')
def run_graph():
    """The four nodes by ``ros2 run`` with their params files, lockstep (the
    machine reaches a target at any machine load).
    """
    need_ros2()
    extra = {'plant_node': ['-p', 'mode:=lockstep']}
    terms = {n: Terminal('ros2', 'run', 'hexapod_control', n, '--ros-args', '--params-file',
                         CFG / f'{n}.yaml', *extra.get(n, ['-p', 'use_sim_time:=true']))
             for n in NODES}
    try:
        for n, t in terms.items():
            t.wait_output(rf'\[(\w+\.)?{n}\]: ready', timeout=120)
        yield terms
        for n, t in terms.items():
            assert t.alive(), f'{n} died:\n{t.output()[-3000:]}'
        codes = {n: t.ctrl_c() for n, t in terms.items()}
        assert all(c == 0 for c in codes.values()), (codes, {n: t.output()[-1500:]
                                                             for n, t in terms.items()})
    finally:
        for t in terms.values():
            t.kill()


class TestRos2Run:
    """The graph of run_graph (stopped before the launch tests: one graph at a time)."""

    def test_ros2_node_list_shows_the_four_nodes(self, run_graph):
        assert {f'/{n}' for n in NODES} <= wait_nodes(NODES)

    def test_ros2_topic_pub_target_is_reached(self, run_graph, probe, terminals):
        probe.sub('motion_status')
        probe.sub('pose_estimate')
        topic = probe.contract.name('motion_status')
        before = probe.node.count_subscribers(topic)
        status = terminals('ros2', 'topic', 'echo', '/motion_status')
        # subscribed: the events from now on reach it (the kept ones only when it
        # matched ik_node's writer before choosing its QoS, which a slow host may not)
        probe.wait_for(lambda: probe.node.count_subscribers(topic) > before, 90,
                       'ros2 topic echo subscribed to /motion_status')
        r = run('ros2', 'topic', 'pub', '--once', '-w', '1', '/pose_target',
                'geometry_msgs/msg/PoseStamped', TARGET)
        assert r.returncode == 0, r.stderr
        reached(probe, TARGET_Q)
        status.wait_output(r'value: moving(.|\n)*value: done', timeout=60)
        r = run('ros2', 'topic', 'echo', '/pose_estimate', '--once')
        assert at_target(r), r.stdout

    def test_ros2_run_target_wait(self, run_graph):
        """The README's ``ros2 run hexapod_control target 20 300 0 mm --wait``
        (after the topic pub test: the machine is there already, and the same
        target again must end in ``done`` too).
        """
        r = run('ros2', 'run', 'hexapod_control', 'target', '20', '300', '0', 'mm', '--wait',
                timeout=180)
        assert r.returncode == 0 and 'done' in r.stdout.lower(), (r.returncode, r.stdout, r.stderr)

    def test_ros2_topic_echo_a_feedforward_term_once(self, run_graph):
        r = until(('ros2', 'topic', 'echo', '/feedforward/terms/gravity', '--once'),
                  lambda r: r.returncode == 0 and 'effort:' in r.stdout, 'echo terms/gravity')
        assert '- strut_1' in r.stdout, r.stdout

    def test_ros2_topic_echo_joint_forces_once(self, run_graph):
        r = until(('ros2', 'topic', 'echo', '/feedforward/joint_forces', '--once'),
                  lambda r: r.returncode == 0 and 'effort:' in r.stdout, 'echo joint_forces')
        for field in ('name:', '- strut_1', 'position:', 'effort:'):
            assert field in r.stdout, r.stdout

    def test_ros2_topic_hz_of_the_feedback(self, run_graph, terminals):
        hz = terminals('ros2', 'topic', 'hz', '/strut_feedback')
        m = hz.wait_output(r'average rate: ([0-9.]+)', timeout=90)
        assert float(m.group(1)) > 0
        # no count option: Ctrl-C ends it (exit 2, or 1 when ros2cli's own wait set
        # races its context's shutdown: "failed to initialize wait set", its bug, not ours)
        assert hz.ctrl_c() in (0, 1, signal.SIGINT)

    def test_ros2_param_describe_and_a_refused_set(self, run_graph):
        r = until(('ros2', 'param', 'describe', '/feedforward_node', 'kp'),
                  lambda r: r.returncode == 0 and 'Parameter name: kp' in r.stdout, 'param describe')
        assert 'N/m' in r.stdout and 'Min value: 0.0' in r.stdout, r.stdout
        r = run('ros2', 'param', 'set', '/feedforward_node', 'kp', '-1.0')
        assert 'Setting parameter failed' in r.stdout + r.stderr, (r.stdout, r.stderr)
        r = run('ros2', 'param', 'get', '/feedforward_node', 'kp')
        assert '-1.0' not in r.stdout and 'Double value is' in r.stdout, r.stdout
        r = run('ros2', 'param', 'set', '/ik_node', 'linear_speed', '0.1')
        assert 'Set parameter successful' in r.stdout, (r.stdout, r.stderr)

    def test_ros2_service_call_reset_fault(self, run_graph):
        r = until(('ros2', 'service', 'call', '/feedforward/reset_fault', 'std_srvs/srv/Trigger'),
                  lambda r: r.returncode == 0 and 'Trigger_Response' in r.stdout, 'service call')
        assert re.search(r'success=(True|False)', r.stdout) and "message='" in r.stdout, r.stdout


# ------------------------------------------------------------- ros2 launch ----

def _clean_stop_output(out: str, n: int):
    """Every node of the launch finished cleanly, and no traceback."""
    assert 'Traceback' not in out, out[-3000:]
    assert out.count('process has finished cleanly') == n, out[-3000:]


def test_ros2_launch_sim_real_time_default(terminals, probe):
    """sim.launch.py as shipped: the four nodes in real time, friction on neither
    side (both say so), and controller.launch.py friction:=true beside it in its
    own namespace: the three controller nodes, no plant, the controller
    compensating μ = 0.1.  Ctrl-C: exit 0.
    """
    need_ros2(launch=True)
    sim = terminals('ros2', 'launch', 'hexapod_control', 'sim.launch.py')
    ctl = terminals('ros2', 'launch', 'hexapod_control', 'controller.launch.py', 'namespace:=/ctl',
                    'friction:=true')
    for n in NODES:
        sim.wait_output(rf'\[(\w+\.)?{n}\]: ready', timeout=120)
    for n in NODES[1:]:
        ctl.wait_output(rf'\[(\w+\.)?{n}\]: ready', timeout=120)
    seen = wait_nodes(NODES)
    wait_nodes(NODES[1:], ns='/ctl')
    assert '/ctl/plant_node' not in seen
    assert 'feedforward_node compensates μ = 0.1' in ctl.output()
    assert re.search(r'\[ctl.feedforward_node\]: ready: .*joint friction compensated \(μ = 0.1',
                     ctl.output())
    assert 'plant_node simulates none, feedforward_node compensates none' in sim.output()
    assert re.search(r'\[plant_node\]: ready: realtime.*joint friction not simulated', sim.output())
    assert re.search(r'\[feedforward_node\]: ready: sync=latest.*joint friction not compensated',
                     sim.output())
    pv = diag_values(probe, '/plant_node', 'friction')
    fv = diag_values(probe, '/feedforward_node', 'friction')
    assert pv['friction'].lower() == fv['friction'].lower() == 'false', (pv, fv)
    codes = {'sim': sim.ctrl_c(), 'controller': ctl.ctrl_c()}
    out = sim.output() + ctl.output()
    assert codes == {'sim': 0, 'controller': 0}, (codes, out[-4000:])
    _clean_stop_output(out, 7)


def test_ros2_launch_sim_lockstep_in_a_namespace_reaches_a_target(terminals):
    """mode:=lockstep namespace:=/cell1: a target published with ros2 topic pub
    is reached (motion_status done, pose_estimate at it); Ctrl-C: exit 0.
    """
    need_ros2(launch=True)
    sim = terminals('ros2', 'launch', 'hexapod_control', 'sim.launch.py', 'mode:=lockstep',
                    'namespace:=/cell1')
    for n in NODES:
        sim.wait_output(rf'\[(\w+\.)?{n}\]: ready', timeout=120)
    assert re.search(r'\[cell1.plant_node\]: ready: lockstep', sim.output())
    assert re.search(r'\[cell1.ik_node\]: ready: .*ticks from /clock', sim.output())
    out = _target_reached_then_ctrl_c(sim, terminals, '/cell1')
    _clean_stop_output(out, 4)


def _target_reached_then_ctrl_c(sim, terminals, ns: str) -> str:
    """The lockstep graph of ``sim`` (a launch terminal) in namespace ``ns``:
    a target published with ros2 topic pub is reached (motion_status done,
    pose_estimate at it); Ctrl-C to ``sim`` gives exit 0; returns its output.
    """
    wait_nodes(NODES, ns=ns)
    status = terminals('ros2', 'topic', 'echo', f'{ns}/motion_status')
    status.wait_output(r'value: idle', timeout=90)          # subscribed (the last events kept)
    r = run('ros2', 'topic', 'pub', '--once', '-w', '1', f'{ns}/pose_target',
            'geometry_msgs/msg/PoseStamped', TARGET)
    assert r.returncode == 0, r.stderr
    status.wait_output(r'value: done', timeout=120)
    status.ctrl_c()
    until(('ros2', 'topic', 'echo', f'{ns}/pose_estimate', '--once'), at_target,
          'pose_estimate at the target', timeout=120)
    rc = sim.ctrl_c()
    out = sim.output()
    assert rc == 0, out[-4000:]
    return out


def test_ros2_launch_sim_composed_reaches_a_target(terminals):
    """composed:=true mode:=lockstep: the four nodes in one process (they
    report as four nodes); a target published with ros2 topic pub is reached;
    Ctrl-C: each node logs its stop, the one process exits 0.
    """
    need_ros2(launch=True)
    sim = terminals('ros2', 'launch', 'hexapod_control', 'sim.launch.py', 'mode:=lockstep',
                    'composed:=true', 'namespace:=/cmp')
    for n in NODES:
        sim.wait_output(rf'\[composed-1\] .*\[(\w+\.)?{n}\]: ready', timeout=120)
    assert 'composed in one process' in sim.output()
    out = _target_reached_then_ctrl_c(sim, terminals, '/cmp')
    for n in NODES:
        assert re.search(rf'\[(\w+\.)?{n}\]: stopping \(SIGINT\)', out), out[-3000:]
    _clean_stop_output(out, 1)


# ----------------------------------------------------------------- bringup ----

def test_bringup_then_target_and_monitor(terminals):
    """The PyPI path of docs/quickstart.md: ``bringup`` in one terminal,
    ``target ... --wait`` and ``monitor`` in a second; Ctrl-C stops all.  In
    lockstep (``--mode lockstep``): the target is reached whatever the load of
    the host (in real time a loaded host's stall trips the drive watchdog, as
    it should; test_ros2_launch_sim_real_time_default starts and stops that
    graph).
    """
    require_install(*NODES, 'bringup', 'target', 'monitor')
    env = {'PATH': f'{LIB}{os.pathsep}{os.environ["PATH"]}'}      # scripts/env.sh does this
    up = terminals('bringup', '--mode', 'lockstep', env=env)
    for n in NODES:
        up.wait_output(rf'\[{n}\] .*\[{n}\]: ready', timeout=120)       # prefixed by node name
    assert 'plant_node simulates none, feedforward_node compensates none' in up.output()
    r = run('target', '20', '300', '0', 'mm', '--wait', env=env, timeout=180)
    assert r.returncode == 0 and 'done' in r.stdout.lower(), (r.returncode, r.stdout, r.stderr)
    mon = terminals('monitor', env=env)
    mon.wait_output(r'--- frame 2\n', timeout=90)        # plain frames when not on a terminal
    assert 'estimate (fk)' in mon.output(), mon.output()[-2000:]
    assert mon.ctrl_c() in (0, 130), mon.output()[-2000:]
    rc = up.ctrl_c()
    out = up.output()
    assert rc == 0, out[-4000:]
    assert re.search(r'\[bringup\] stopped \(feedforward_node 0, fk_node 0, ik_node 0, '
                     r'plant_node 0\)', out), out[-3000:]


def test_bringup_help_and_launch_show_args():
    require_install('bringup')
    r = run(LIB / 'bringup', '--help', timeout=60)
    assert r.returncode == 0
    for opt in ('--mode', '--namespace', '--machine-file', '--rate', '--friction', '--controller'):
        assert opt in r.stdout, r.stdout
    need_ros2(launch=True)
    r = run('ros2', 'launch', 'hexapod_control', 'sim.launch.py', '--show-args', timeout=120)
    assert r.returncode == 0, r.stderr
    for a in ('mode', 'namespace', 'machine_file', 'rate', 'friction'):
        assert f"'{a}':" in r.stdout, r.stdout
