"""Helpers for the node tests: installed executables as processes, a probe node.

``NodeProcess`` starts ``<repo>/install/hexapod_control/lib/hexapod_control/<exe>
--ros-args ...`` exactly as ``ros2 run hexapod_control <exe>`` would, in the
environment of scripts/env.sh (scripts/test.sh exported it: unique
ROS_DOMAIN_ID, LOCALHOST discovery, ROS_LOG_DIR in a temp dir), with its
output in a log file (``prefix``: a command that execs it elsewhere, e.g. on
another host, ``ip netns exec NS``: test_two_hosts.py).  ``stop()`` sends SIGINT, then SIGTERM and SIGKILL
after timeouts.  The ``launcher`` fixtures stop every process they started
in a finalizer, also when the test fails (conftest.py).

``Probe`` is an rclpy node in a private Context (so it never touches the
default context of anything else), spun by an EventsExecutor (finite timeouts) in the
test's thread: ``wait_for(pred)`` spins until ``pred()`` is true, and the
matching helpers wait for discovery instead of sleeping.
"""
from __future__ import annotations

from collections import deque
import itertools
import os
from pathlib import Path
import signal
import subprocess
import tempfile
import time

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = 'hexapod_control'
PREFIX = ROOT / 'install' / PKG
LIB = PREFIX / 'lib' / PKG
SHARE = PREFIX / 'share' / PKG
_counter = itertools.count()


def require_install(*executables):
    for exe in executables or ('ik_node',):
        if not (LIB / exe).is_file():
            pytest.skip(f'{LIB / exe} not built (run scripts/setup.sh / make setup)')
    if not os.environ.get('AMENT_PREFIX_PATH'):
        pytest.skip('run via scripts/test.sh (sources scripts/env.sh)')


def fail_unless_demo_ok(out: Path, r) -> None:
    """pytest.fail with the demo's output and its processes' log tails unless
    the demo run ``r`` (subprocess.CompletedProcess) exited 0.
    """
    if r.returncode != 0:
        import pytest
        logs = ''
        for f in sorted((out / 'logs').glob('*.log')):
            logs += f'\n--- {f.name}\n' + f.read_text(errors='replace')[-1500:]
        pytest.fail(f'demo exited {r.returncode}\nstdout:\n{r.stdout[-4000:]}\nstderr:\n'
                    f'{r.stderr[-3000:]}{logs}')


def log_dir() -> Path:
    base = os.environ.get('HEXAPOD_TEST_TMP') or tempfile.gettempdir()
    d = Path(base) / 'node_logs'
    d.mkdir(parents=True, exist_ok=True)
    return d


class NodeProcess:
    """One installed executable started as ``ros2 run`` would start it."""

    def __init__(self, exe: str, params: dict | None = None, params_files=(), remaps=None,
                 ros_args=(), name: str | None = None, env: dict | None = None, argv=(),
                 prefix=()):
        self.exe = exe
        # prefix: a command that runs the node elsewhere and execs it (``ip netns
        # exec <ns>``: another host, hexapod_control.tools.hosts), the pid its own
        args = [*prefix, str(LIB / exe), *argv, '--ros-args']  # argv: a tool's own arguments
        if name:
            args += ['-r', f'__node:={name}']
        for f in params_files:
            args += ['--params-file', str(f)]
        for k, v in (params or {}).items():
            args += ['-p', f'{k}:={_param_str(v)}']
        for k, v in (remaps or {}).items():
            args += ['-r', f'{k}:={v}']
        args += list(ros_args)
        self.args = args
        self.log_path = log_dir() / f'{exe}-{os.getpid()}-{next(_counter)}.log'
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT,
                                     env={**os.environ, **(env or {})},
                                     start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit status."""
        for sig, t in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(t)
            except subprocess.TimeoutExpired:
                continue
        self._log.close()
        return self.proc.returncode

    def __repr__(self):
        return f'<NodeProcess {self.exe} pid={self.pid} rc={self.proc.returncode}>'


def _param_str(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_param_str(x) for x in v) + ']'
    return str(v)


class Launcher:
    """Starts NodeProcesses and stops them all in ``shutdown`` (a finalizer)."""

    def __init__(self):
        self.procs: list[NodeProcess] = []

    def start(self, exe: str, **kwargs) -> NodeProcess:
        p = NodeProcess(exe, **kwargs)
        self.procs.append(p)
        return p

    def shutdown(self) -> dict:
        return {p.exe: p.stop() for p in reversed(self.procs)}


# ------------------------------------------------------------------ probe ----

class Probe:
    """A test node in a private Context.

    ``sub(key)`` records every message of a contract topic in a deque (with
    its arrival time, ``time.monotonic()``); ``pub(key)`` makes a publisher;
    ``wait_for(pred, timeout)`` spins until pred() is true.
    """

    def __init__(self, name: str = 'probe', use_sim_time: bool = False):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.parameter import Parameter

        from hexapod_control.contract import load_contract

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'{name}_{os.getpid()}_{next(_counter)}',
                                      context=self.context,
                                      parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)])
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.contract = load_contract()
        self.msgs: dict[str, deque] = {}
        self._subs = {}
        self._pubs = {}
        self.executor_errors: list[str] = []

    # -- endpoints
    def sub(self, key: str, maxlen: int = 50000, depth: int = 1000, **fields) -> deque:
        """Record ``key`` (the newest ``maxlen`` messages: a module of tests
        recording seven servo-rate streams for minutes otherwise holds millions
        of message objects, and the collector's passes over them slowed the
        probe until its waits timed out); the reader keeps ``depth`` samples
        (the contract's QoS otherwise), so a test busy computing loses nothing.
        """
        topic = self.contract.name(key, **fields)
        if topic in self.msgs:
            return self.msgs[topic]
        q = deque(maxlen=maxlen)
        self.msgs[topic] = q
        c = self.contract
        qos = c.qos(key)
        qos.depth = max(qos.depth, depth)
        self._subs[topic] = self.node.create_subscription(
            c.msg_type(key), topic, lambda m, q=q: q.append((time.monotonic(), m)), qos)
        return q

    def pub(self, key: str, **fields):
        topic = self.contract.name(key, **fields)
        if topic not in self._pubs:
            c = self.contract
            self._pubs[topic] = self.node.create_publisher(c.msg_type(key), topic, c.qos(key))
        return self._pubs[topic]

    # -- spinning
    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin_once(min(0.02, max(0.0, end - time.monotonic())))

    def spin_once(self, timeout: float) -> None:
        try:
            self.executor.spin_once(timeout_sec=timeout)
        except RuntimeError as e:
            # the experimental EventsExecutor occasionally fails to hand one event
            # to Python under load ("Unable to convert call argument"; runner.run
            # survives it the same way): that message is lost, the probe goes on
            if not self.rclpy.ok(context=self.context):
                raise
            self.executor_errors.append(str(e))

    def wait_for(self, pred, timeout: float = 10.0, what: str = 'condition', poll: float = 0.05):
        """Spin until ``pred()`` is true (returns its value), checking it every
        ``poll`` s of spinning: spin_once takes one message, and a predicate
        over a recorded window (milliseconds) checked after every message kept
        the probe at ~35 messages/s per topic while the lockstep loop wrote
        ~500: the writers' history (1000) wrapped and most of a move was lost.
        """
        end = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            now = time.monotonic()
            if now > end:
                raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
            self.spin(min(poll, end - now))

    def wait_matched(self, key: str, timeout: float = 15.0, n: int = 1, **fields):
        """Wait until our publisher of ``key`` has >= n subscribers besides our own."""
        p = self.pub(key, **fields)
        own = 1 if self.contract.name(key, **fields) in self.msgs else 0
        self.wait_for(lambda: p.get_subscription_count() >= n + own, timeout,
                      f'{n} subscriber(s) of {self.contract.name(key, **fields)}')
        return p

    def wait_publishers(self, key: str, timeout: float = 15.0, n: int = 1, **fields):
        """Wait until our subscription of ``key`` sees >= n publishers (the
        writers may not have matched our reader yet: for a stream that flows,
        wait_message is the sure sign).
        """
        self.sub(key, **fields)
        topic = self.contract.name(key, **fields)
        self.wait_for(lambda: self.node.count_publishers(topic) >= n, timeout,
                      f'{n} publisher(s) of {topic}')

    def wait_message(self, key: str, pred=lambda m: True, timeout: float = 10.0, since=None,
                     **fields):
        """First message of ``key`` received after ``since`` (monotonic) with pred(m)."""
        q = self.sub(key, **fields)
        since = time.monotonic() if since is None else since

        def find():
            for t, m in reversed(q):
                if t < since:
                    break
                if pred(m):
                    return m
            return None
        return self.wait_for(find, timeout, f'a message on {self.contract.name(key, **fields)}')

    # -- services
    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        cli = self.node.create_client(srv_type, name)
        try:
            self.wait_for(cli.service_is_ready, timeout, f'service {name}')
            fut = cli.call_async(request)
            self.wait_for(fut.done, timeout, f'response of {name}')
            return fut.result()
        finally:
            self.node.destroy_client(cli)

    def set_parameters(self, node_name: str, **values):
        """Call SetParameters on ``node_name``; returns the list of SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self.call(SetParameters, f'/{node_name}/set_parameters', req).results

    def get_parameters(self, node_name: str, *names):
        """Current values of ``names`` on ``node_name`` (python values)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        req = GetParameters.Request()
        req.names = list(names)
        res = self.call(GetParameters, f'/{node_name}/get_parameters', req)
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def diagnostics_of(probe: Probe, node_name: str):
    """The newest DiagnosticStatus of ``node_name`` received so far (or None)."""
    for _, arr in reversed(probe.sub('diagnostics')):
        for st in arr.status:
            if st.name.split('/')[-1] == node_name:
                return st
    return None


def diagnostic_values(probe: Probe, node_name: str):
    """(the newest DiagnosticStatus of ``node_name``, its values as a dict), or (None, {})."""
    from hexapod_control import conversions as cv
    d = diagnostics_of(probe, node_name)
    return (None, {}) if d is None else (d, cv.status_values(d))
