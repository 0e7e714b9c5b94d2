"""Nodes never die from their own code or bad input in a callback.

* ThrottledLog logs every severity through one key (rclpy binds a severity
  to each call site and raised ``ValueError: Logger severity cannot be
  changed between calls``).
* A callback's exception is caught at the callback, counted as
  INTERNAL_ERROR and the node goes on (in-process node, private context).
* One /clock at -1 s (rclpy's TimeSource raised ``ValueError: Seconds value
  must not be negative`` and killed ik, fk and feedforward_node) is refused
  as BAD_CLOCK, the node clock does not go back, the nodes keep ticking.
"""
import contextlib
import os
import signal
import time

import pytest

from ros_helpers import diagnostics_of, Probe, require_install, SHARE


class _Recorder:
    """A logger that records (severity, text)."""

    def __init__(self):
        self.lines = []

    def debug(self, text):
        self.lines.append(('debug', text))

    def info(self, text):
        self.lines.append(('info', text))

    def warning(self, text):
        self.lines.append(('warning', text))

    def error(self, text):
        self.lines.append(('error', text))

    def fatal(self, text):
        self.lines.append(('fatal', text))


def test_throttled_log_takes_every_severity_through_one_key():
    import rclpy.logging
    from hexapod_control.nodes.reporting import ThrottledLog
    log = ThrottledLog(rclpy.logging.get_logger(f'throttled_log_test_{os.getpid()}'), period=0.0)
    for _ in range(2):                         # each severity twice: the call sites are reused
        assert log.warn('k', 'warn line')
        assert log.error('k', 'error line')
        assert log.info('k', 'info line')
        assert log('warning', 'k', 'warning line')
        assert log('fatal', 'other', 'fatal line')
        assert log('debug', 'other', 'debug line')


def test_throttled_log_throttles_per_key_and_counts_the_suppressed():
    from hexapod_control.nodes.reporting import ThrottledLog
    rec = _Recorder()
    log = ThrottledLog(rec, period=3600.0)
    assert log.warn('a', 'first')
    assert not log.error('a', 'second')          # same key within the period: suppressed
    assert not log.info('a', 'third')
    assert log.error('b', 'other key')
    log._last['a'] -= 7200.0                     # the period has passed for key a
    assert log.info('a', 'fourth')
    assert rec.lines == [('warning', 'first'), ('error', 'other key'),
                         ('info', 'fourth (2 similar suppressed)')]
    with pytest.raises(KeyError):
        log('loud', 'c', 'no such severity')


def test_stop_signals_record_the_first_signal_and_count_the_rest():
    from hexapod_control.process import StopSignals
    before = {s: signal.getsignal(s) for s in StopSignals.SIGNALS}
    calls = []
    try:
        stop = StopSignals().install()
        stop.on_stop = lambda: calls.append(stop.signum)
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 5.0
        while stop.count < 2 and time.monotonic() < deadline:
            time.sleep(0.01)                     # Python runs the handler between bytecodes
        assert stop.count == 2 and stop.signum == signal.SIGTERM and stop.name == 'SIGTERM'
        assert calls == [signal.SIGTERM, signal.SIGTERM]
        fresh = StopSignals().install()
        fresh.restore()                          # no signal: the previous ones come back
        assert signal.getsignal(signal.SIGINT) == stop._handle
        stop.restore()                           # a signal came: further ones are ignored
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        for s, h in before.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _private_node(prefix: str):
    """A HexapodNode on its own rclpy context (no process, no other node on it):
    yields (node, context); the node is destroyed and the context shut down after.
    """
    import rclpy
    from rclpy.context import Context

    from hexapod_control.nodes.base import HexapodNode

    ctx = Context()
    rclpy.init(context=ctx, args=[])
    try:
        node = HexapodNode(f'{prefix}_{os.getpid()}', context=ctx)
        try:
            yield node, ctx
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_an_exception_in_a_callback_is_counted_and_the_node_goes_on():
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Bool

    from hexapod_control.nodes.reporting import ERROR, INTERNAL_ERROR

    with _private_node('guard_test') as (node, ctx):
        topic = f'/guard_test_{os.getpid()}'
        got = []

        def broken(msg):
            got.append(msg.data)
            raise ZeroDivisionError('a bug in a subscription callback')

        ticks = []

        def broken_timer():
            ticks.append(1)
            raise KeyError('a bug in a timer callback')

        node.create_subscription(Bool, topic, broken, 10)     # plain rclpy API: guarded too
        node.steady_timer(0.01, broken_timer)
        pub = node.create_publisher(Bool, topic, 10)
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 20.0
        while (len(got) < 3 or len(ticks) < 3) and time.monotonic() < deadline:
            pub.publish(Bool(data=True))
            ex.spin_once(timeout_sec=0.02)            # raises if a callback's exception escaped
        assert len(got) >= 3 and len(ticks) >= 3, (got, ticks)
        assert node.faults[topic] == len(got) and node.faults['timer'] == len(ticks)
        assert node.diag.rejections[f'rejected.{topic}.{INTERNAL_ERROR}'] == len(got)
        level, msg, _ = node._reported_status()
        assert level == ERROR and 'internal errors' in msg
        ex.shutdown()


def test_a_stopping_node_acts_on_no_more_input():
    """After the stop signal (run() sets ``stopping``) a message that arrives
    before the executor returns is not acted on: a drive_enable false that
    reaches the plant between its signal and its stop must not change its
    state (and log a WARN after the signal).
    """
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Bool

    with _private_node('stopping_test') as (node, ctx):
        topic = f'/stopping_test_{os.getpid()}'
        got = []
        node.create_subscription(Bool, topic, lambda m: got.append(m.data), 10)
        pub = node.create_publisher(Bool, topic, 10)
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 20.0
        while not got and time.monotonic() < deadline:
            pub.publish(Bool(data=True))
            ex.spin_once(timeout_sec=0.02)
        assert got == [True] * len(got) and got, got
        node.stopping = True
        n = len(got)
        for _ in range(20):
            pub.publish(Bool(data=False))
            ex.spin_once(timeout_sec=0.02)
        assert len(got) == n and False not in got, got
        ex.shutdown()


def _clock(ns: int, sec: int | None = None):
    from rosgraph_msgs.msg import Clock
    m = Clock()
    m.clock.sec = ns // 10**9 if sec is None else sec
    m.clock.nanosec = ns % 10**9 if sec is None else 0
    return m


def _value(status, key):
    for kv in status.values:
        if kv.key == key:
            return kv.value
    return None


SIM_NODES = ('ik_node', 'fk_node', 'feedforward_node')


def test_a_negative_clock_is_refused_and_the_nodes_keep_ticking(launcher):
    require_install(*SIM_NODES)
    procs = {n: launcher.start(n, params_files=[SHARE / 'config' / f'{n}.yaml'],
                               params={'use_sim_time': True}) for n in SIM_NODES}
    probe = Probe('clock_test')
    try:
        probe.sub('diagnostics')
        setpoints = probe.sub('setpoint_cartesian')
        # every node's TimeSource reads /clock, and ik_node ticks on its own reader too
        clock = probe.wait_matched('clock', n=len(SIM_NODES) + 1, timeout=60)
        probe.wait_for(lambda: all(diagnostics_of(probe, n) for n in SIM_NODES), 60,
                       'every node reporting')
        t = [1_000_000_000]

        def tick(n=1):
            for _ in range(n):
                t[0] += 1_000_000
                clock.publish(_clock(t[0]))
                probe.spin(0.002)

        def stamp_ns(m):
            return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

        # the loop runs on our clock: ik_node ticks (setpoints stamped with it)
        probe.wait_for(lambda: tick(20) or (setpoints and stamp_ns(setpoints[-1][1]) > 10**9),
                       30, 'setpoints on the probe clock')
        before = t[0]
        clock.publish(_clock(0, sec=-1))                   # the bad one
        probe.spin(0.3)
        since = time.monotonic()
        probe.wait_for(lambda: tick(20) or any(stamp_ns(m) > before + 10_000_000
                                               for ts, m in setpoints if ts >= since),
                       30, 'setpoints after the bad clock')
        after = [stamp_ns(m) for ts, m in setpoints if ts >= since]
        assert min(after) >= before, 'ik_node stamped a setpoint before the last good clock'
        assert after == sorted(after)
        for n, p in procs.items():
            assert p.alive(), f'{n} died:\n{p.output()[-3000:]}'

        def counted():
            out = {}
            for n in SIM_NODES:
                st = diagnostics_of(probe, n)
                out[n] = st and _value(st, 'rejected.clock.BAD_CLOCK')
            return out if all(v is not None for v in out.values()) else None
        try:
            counts = probe.wait_for(lambda: tick() or counted(), 30, 'BAD_CLOCK on /diagnostics')
        except TimeoutError:
            for n in SIM_NODES:
                st = diagnostics_of(probe, n)
                print(n, st and [(kv.key, kv.value) for kv in st.values if 'reject' in kv.key])
                print(procs[n].output()[-1500:])
            raise
        assert counts == dict.fromkeys(SIM_NODES, '1'), counts   # counted once per node
        # the node clocks did not go back: reports stamped on them come after the good clock
        for n in SIM_NODES:
            st_time = probe.wait_for(lambda n=n: tick() or _diag_stamp_after(probe, n, since), 30,
                                     f'a report of {n}')
            assert st_time >= before, (n, st_time, before)
        for n, p in procs.items():
            assert p.alive(), f'{n} died:\n{p.output()[-3000:]}'
            out = p.output()
            assert 'Traceback' not in out and 'FATAL' not in out, out[-3000:]
            assert 'BAD_CLOCK' in out                        # said so in the log (ERROR, once)
    finally:
        probe.close()


def _diag_stamp_after(probe, node_name, since):
    for ts, arr in reversed(probe.msgs.get('/diagnostics', ())):
        if ts < since:
            break
        if any(st.name.split('/')[-1] == node_name for st in arr.status):
            return arr.header.stamp.sec * 10**9 + arr.header.stamp.nanosec
    return None
