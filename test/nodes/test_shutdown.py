"""Clean stops: every node and tool, every way of stopping, under load, repeatedly.

The four nodes run the real-time loop at 1 kHz (shipped params files,
control_period 0.001): every node's callbacks publish when the signal comes,
which is what made rclpy's own SIGINT handler (it shuts the context down
from the signal) end them with ``[FATAL] ... publisher's context is
invalid`` and tracebacks.  Each round starts the graph, waits until every
node publishes, and stops all of them with one kind of signal:

* ``SIGINT-group``: SIGINT to each process group (Ctrl-C in its terminal),
* ``SIGINT``: SIGINT to the process (``ros2 launch``'s shutdown),
* ``SIGTERM``: SIGTERM to the process (``kill``, systemd, launch's escalation),

and in every other round (alternating between the kinds, so that one round
each has both) a second signal 20 ms after the first: a second Ctrl-C while
the node stops.  Each node must exit 0, log ``stopping
(<signal>)``, and print nothing but INFO lines from the signal on; no
``Traceback`` or ``FATAL`` anywhere.  The plant is signalled first, then fk,
feedforward and ik, and the watchdogs are wide (plant_node's
command_timeout, feedforward_node's feedback_timeout 2 s): none of a node
still running can expire between the signals, so a WARN after the signal
would be the stop's own.  Lines before the signal may hold WARN/ERROR of the real-time start-up
on a loaded host; they are not this test's subject.

In the first round of each kind the tools run too (monitor, record, target
waiting for an ik_node that is not in its namespace): they exit with their
documented codes (0, 0, 130) and no traceback.

The same through the real ``ros2 run`` (Ctrl-C to its process group) when
``../shared/tools`` (the real ros2 CLI) is there.

``HEXAPOD_SHUTDOWN_ROUNDS`` (default 1 per kind and 1 under ``ros2 run``,
with a double Ctrl-C: ~5 s of start-up each on a quiet host) sets the
number of rounds for a longer soak.
"""
import os
import re
import shutil
import signal
import subprocess
import time

import pytest

from ros_helpers import LIB, log_dir, NodeProcess, Probe, require_install, ROOT, SHARE

NODES = ('plant_node', 'fk_node', 'feedforward_node', 'ik_node')    # signalling order
ROUNDS = int(os.environ.get('HEXAPOD_SHUTDOWN_ROUNDS', '1'))
KINDS = ('SIGINT-group', 'SIGINT', 'SIGTERM')
ACTIVE_KEYS = ('strut_feedback', 'pose_estimate', 'motor_voltages', 'setpoint_cartesian')  # NODES'
REQUIRED_KEYS = ('strut_feedback', 'setpoint_cartesian')
# the loop at 1 kHz; the watchdogs wide, so that a start-up on a loaded host
# (a late first command: the plant coasts, sags, fk loses the pose) does not
# stop the loop before the test stops it
PARAMS = {'plant_node': {'control_period': 0.001, 'command_timeout': 2.0},
          'ik_node': {'control_period': 0.001},
          'fk_node': {},
          'feedforward_node': {'control_period': 0.001, 'feedback_timeout': 2.0}}
LINE = re.compile(r'^\[(DEBUG|INFO|WARN|ERROR|FATAL)\] \[(\d+\.\d+)\]')


def stop_problems(text: str, t_signal: float, signame: str | None) -> list:
    """What is wrong with a process's output around a stop: a Traceback or
    FATAL anywhere, anything but INFO lines from the first line stamped at or
    after ``t_signal`` (time.time()), no ``stopping (<signame>)`` line.
    """
    problems = [f'{bad!r} in the output' for bad in ('Traceback', 'FATAL', 'context is invalid')
                if bad in text]
    after = False
    for line in text.splitlines():
        m = LINE.match(line)
        if m and float(m.group(2)) >= t_signal:
            after = True
        if after and line.strip() and not (m and m.group(1) == 'INFO'):
            problems.append(f'after the signal: {line[:300]}')
    if signame is not None and f'stopping ({signame})' not in text:
        problems.append(f'no "stopping ({signame})" line')
    return problems


def _signal(proc: subprocess.Popen, kind: str) -> str:
    sig = signal.SIGTERM if kind == 'SIGTERM' else signal.SIGINT
    try:
        if kind == 'SIGINT-group':
            os.killpg(proc.pid, sig)       # the process leads its own session (start_new_session)
        else:
            proc.send_signal(sig)
    except ProcessLookupError:
        pass
    return sig.name


def _wait_active(graph: dict, timeout: float = 90.0) -> list:
    """Every node publishing (``graph``: name -> process with ``output()``):
    plant feedback and ik setpoints must flow; fk's estimate and
    feedforward's voltages are waited for too, but a node that latched a stop
    at the real-time start-up on a loaded host (a following-error trip: no
    voltages; a lost pose: no estimate) only has to report on /diagnostics.
    Returns the quiet topics.
    """
    from ros_helpers import diagnostics_of
    probe = Probe('shutdown')
    quiet = []
    try:
        probe.sub('diagnostics')
        for key in ACTIVE_KEYS:
            probe.sub(key, depth=10)
        since = time.monotonic()
        for key, node in zip(ACTIVE_KEYS, NODES):
            try:
                probe.wait_message(key, timeout=timeout if key in REQUIRED_KEYS else 20.0,
                                   since=since)
            except TimeoutError as e:
                if key in REQUIRED_KEYS or not diagnostics_of(probe, node):
                    logs = ''.join(f'\n--- {n}\n{p.output()[-1500:]}' for n, p in graph.items())
                    pytest.fail(f'{e}{logs}')
                quiet.append(key)
    finally:
        probe.close()
    return quiet


def _start_graph(start):
    return {n: start(n) for n in NODES}


def _stop_and_check(procs: dict, kind: str, second: bool, wait=lambda p, t: p.wait(t)) -> dict:
    """Signal every process (``procs``: name -> Popen-like with .pid), a second
    signal 20 ms later if ``second``; returns name -> (rc, t_signal).
    """
    t_sig = {}
    for name, p in procs.items():
        t_sig[name] = time.time()
        _signal(p, kind)
    if second:
        time.sleep(0.02)
        for p in procs.values():
            _signal(p, kind)
    out = {}
    for name, p in procs.items():
        try:
            rc = wait(p, 30)
        except subprocess.TimeoutExpired:
            rc = 'hung'
        out[name] = (rc, t_sig[name])
    return out


def _tools():
    """monitor, record and target as a user starts them; target waits for an
    ik_node in a namespace that has none (so it is still waiting when stopped).
    """
    mcap = log_dir() / f'shutdown-{os.getpid()}-{time.monotonic_ns()}.mcap'
    specs = {
        'monitor': (['--plain', '--rate', '5'], [], '--- frame 1'),
        'record': (['-o', str(mcap)], [], 'record: '),
        'target': (['0', '0.3', '0', '--wait', '--timeout', '120'],
                   ['--ros-args', '-r', '__ns:=/nobody_here'], 'target: '),
    }
    procs = {}
    for exe, (args, ros, ready) in specs.items():
        log = log_dir() / f'{exe}-shutdown-{os.getpid()}-{time.monotonic_ns()}.log'
        f = open(log, 'wb')
        p = subprocess.Popen([str(LIB / exe), *args, *ros], stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        procs[exe] = (p, log, f, ready)
    return procs, mcap


TOOL_CODES = {'monitor': 0, 'record': 0, 'target': 130}


@pytest.mark.parametrize('kind', KINDS)
def test_every_node_stops_cleanly_at_1khz(kind):
    require_install(*NODES, 'monitor', 'record', 'target')
    failures = []
    for r in range(ROUNDS):
        def start(n):
            return NodeProcess(n, params_files=[SHARE / 'config' / f'{n}.yaml'], params=PARAMS[n])
        graph = _start_graph(start)
        tools, mcap = ({}, None)
        try:
            quiet = _wait_active(graph)
            if r == 0:
                tools, mcap = _tools()
                for exe, (p, log, f, ready) in tools.items():
                    deadline = time.monotonic() + 60
                    while ready not in log.read_text(errors='replace') and p.poll() is None \
                            and time.monotonic() < deadline:
                        time.sleep(0.05)
            procs = {**{n: p.proc for n, p in graph.items()}, **{e: t[0] for e, t in tools.items()}}
            for n, p in graph.items():
                assert p.alive(), f'{n} died before the stop:\n{p.output()[-3000:]}'
            result = _stop_and_check(procs, kind, second=bool((r + KINDS.index(kind)) % 2))
        finally:
            for p in graph.values():
                p.stop()
            for p, _log, f, _ready in tools.values():
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
                f.close()
        signame = 'SIGTERM' if kind == 'SIGTERM' else 'SIGINT'
        codes = {k: v[0] for k, v in result.items()}
        print(f'round {r} {kind}: exit {codes}'
              + (f'; quiet before the stop: {quiet}' if quiet else ''))
        for n, p in graph.items():
            rc, t = result[n]
            bad = stop_problems(p.output(), t, signame)
            if rc != 0 or bad:
                # the others' ends too: what one node logs may come from another's stop
                others = ''.join(f'\n--- {m}:\n{q.output()[-1200:]}'
                                 for m, q in graph.items() if m != n)
                failures.append(f'round {r} {n}: exit {rc}; ' + '; '.join(bad)
                                + '\n' + p.output()[-2000:] + others)
        for exe, (p, log, _f, _ready) in tools.items():
            rc, _t = result[exe]
            text = log.read_text(errors='replace')
            bad = [w for w in ('Traceback', 'FATAL', 'context is invalid') if w in text]
            if rc != TOOL_CODES[exe] or bad:
                failures.append(f'round {r} {exe}: exit {rc} (documented {TOOL_CODES[exe]}); '
                                f'{bad}\n{text[-2000:]}')
        if mcap is not None:
            mcap.unlink(missing_ok=True)
    assert not failures, '\n\n'.join(failures)


def _ros2():
    tools = ROOT.parent / 'shared' / 'tools'
    if not tools.is_dir():
        pytest.skip(f'no {tools} (the real ros2 CLI): ros2 run not tested')
    exe = shutil.which('ros2')
    if exe is None:
        pytest.skip(f'ros2 not in this venv: run {tools}/install-ros2-tools.sh')
    return exe


class _Ros2Run:
    """``ros2 run hexapod_control <exe> --ros-args ...`` in its own session (a terminal)."""

    def __init__(self, ros2: str, exe: str):
        self.exe = exe
        self.log_path = log_dir() / f'ros2run-{exe}-{os.getpid()}-{time.monotonic_ns()}.log'
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(
            [ros2, 'run', 'hexapod_control', exe, '--ros-args', '--params-file',
             str(SHARE / 'config' / f'{exe}.yaml'),
             *[a for k, v in PARAMS[exe].items() for a in ('-p', f'{k}:={v!r}')]],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def stop(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        self._log.close()


def test_ros2_run_nodes_stop_cleanly_on_ctrl_c():
    ros2 = _ros2()
    require_install(*NODES)
    failures = []
    for r in range(ROUNDS):
        graph = {n: _Ros2Run(ros2, n) for n in NODES}
        try:
            quiet = _wait_active(graph)
            result = _stop_and_check({n: g.proc for n, g in graph.items()}, 'SIGINT-group',
                                     second=not r % 2)
        finally:
            for g in graph.values():
                g.stop()
        codes = {k: v[0] for k, v in result.items()}
        print(f'round {r} ros2 run Ctrl-C: exit {codes}'
              + (f'; quiet before the stop: {quiet}' if quiet else ''))
        for n, g in graph.items():
            rc, t = result[n]
            bad = stop_problems(g.output(), t, 'SIGINT')
            if rc != 0 or bad:
                failures.append(f'round {r} ros2 run {n}: exit {rc}; ' + '; '.join(bad)
                                + '\n' + g.output()[-2000:])
    assert not failures, '\n\n'.join(failures)


class _Composed(NodeProcess):
    """The four nodes in one ``composed`` process, as each runs in the others
    (the 1 kHz loop, the wide watchdogs); ``output()`` holds all their lines.
    """

    def __init__(self):
        wide = {k: v for p in PARAMS.values() for k, v in p.items()}
        super().__init__('composed', params=wide, argv=['--rate', '1000'])


@pytest.mark.parametrize('kind', KINDS)
def test_composed_nodes_stop_cleanly_at_1khz(kind):
    """The ``composed`` executable: one signal (and a second one 20 ms later)
    stops its four nodes; exit 0, each node logs ``stopping (<signal>)``, and
    nothing but INFO lines from the signal on.
    """
    require_install('composed')
    failures = []
    for r in range(ROUNDS):
        one = _Composed()
        try:
            quiet = _wait_active({'composed': one})
            result = _stop_and_check({'composed': one.proc}, kind,
                                     second=bool((r + KINDS.index(kind)) % 2))
        finally:
            one.stop()
        rc, t = result['composed']
        signame = 'SIGTERM' if kind == 'SIGTERM' else 'SIGINT'
        out = one.output()
        print(f'round {r} composed {kind}: exit {rc}' + (f'; quiet: {quiet}' if quiet else ''))
        bad = stop_problems(out, t, signame)
        bad += [f'no "[{n}]: stopping ({signame})"' for n in NODES
                if not re.search(rf'\[{n}\]: stopping \({signame}\)', out)]
        if rc != 0 or bad:
            failures.append(f'round {r}: exit {rc}; ' + '; '.join(bad) + '\n' + out[-3000:])
    assert not failures, '\n\n'.join(failures)
