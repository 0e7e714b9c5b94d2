"""What a node says: ``/diagnostics`` (:class:`Diagnostics`, one status per
node with its refusal counts) and its log (:class:`ThrottledLog`).
"""
from __future__ import annotations

from collections import Counter
import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from .. import conversions as cv

__all__ = ['OK', 'WARN', 'ERROR', 'STALE', 'INTERNAL_ERROR', 'Diagnostics', 'ThrottledLog',
           'friction_report']

OK = int.from_bytes(DiagnosticStatus.OK, 'little')
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
ERROR = int.from_bytes(DiagnosticStatus.ERROR, 'little')
STALE = int.from_bytes(DiagnosticStatus.STALE, 'little')
INTERNAL_ERROR = 'INTERNAL_ERROR'


def friction_report(model, used: bool, param: str, verb: str) -> str:
    """Which joint friction a node uses, for its start-up log (/diagnostics
    carries ``friction``: used).  ``param``: the node's switch, ``verb``:
    simulated / compensated.
    """
    mu = float(model.friction.coefficient)
    if used:
        return f'joint friction {verb} (μ = {mu:g}, {param}: true)'
    if mu > 0:
        return f'joint friction not {verb} ({param}: false; the machine file has μ = {mu:g})'
    return 'no joint friction (the machine file has μ = 0)'


class ThrottledLog:
    """At most one log line per key per ``period`` seconds (steady clock); the
    next line says how many were suppressed.

    rclpy binds a severity to each call site of a logger (a second severity
    from the same line raises ``ValueError: Logger severity cannot be changed
    between calls``): every severity is emitted from its own line
    (``_EMIT``), whatever method or ``__call__`` level asked for it.
    """

    _EMIT = {
        'debug': lambda logger, text: logger.debug(text),
        'info': lambda logger, text: logger.info(text),
        'warning': lambda logger, text: logger.warning(text),
        'error': lambda logger, text: logger.error(text),
        'fatal': lambda logger, text: logger.fatal(text),
    }
    _ALIASES = {'warn': 'warning'}

    def __init__(self, logger, period: float = 2.0):
        self.logger = logger
        self.period = period
        self._last: dict = {}
        self._suppressed: Counter = Counter()

    def __call__(self, level: str, key: str, message: str) -> bool:
        """Log ``message`` at ``level`` (debug, info, warn/warning, error,
        fatal) unless ``key`` logged less than ``period`` s ago; True if logged.
        """
        emit = self._EMIT[self._ALIASES.get(level, level)]
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            self._suppressed[key] += 1
            return False
        self._last[key] = now
        n = self._suppressed.pop(key, 0)
        emit(self.logger, message + (f' ({n} similar suppressed)' if n else ''))
        return True

    def error(self, key: str, message: str) -> bool:
        return self('error', key, message)

    def warn(self, key: str, message: str) -> bool:
        return self('warning', key, message)

    def info(self, key: str, message: str) -> bool:
        return self('info', key, message)


class Diagnostics:
    """One ``DiagnosticStatus`` per node on /diagnostics.

    ``status_fn() -> (level, message, values)`` gives the node's own state;
    added to it: counts of refused inputs per topic and code
    (``rejected.<topic>.<CODE>``), their total and the last reason.  The
    level is raised to WARN for ``recent`` seconds after a refusal.  Published
    every ``period`` s (steady timer) and, at most every 0.1 s, right after a
    refusal or a fault.  A node with a servo cycle calls :meth:`after_cycle`
    at the end of each one: while it does, a periodic report waits for the end
    of the next cycle, so that its Python work falls in the idle
    part of the servo period instead of delaying the next tick or setpoint.
    """

    def __init__(self, node: Node, status_fn, period: float, hardware_id: str,
                 recent: float = 5.0):
        self.node = node
        self.status_fn = status_fn
        self.hardware_id = hardware_id
        self.recent = recent
        self.rejections: Counter = Counter()
        self.last_rejection = ''
        self._last_reject_t = -math.inf
        self._last_pub_t = -math.inf
        self._last_cycle = -math.inf
        self.pending = False
        c = node.contract
        self.pub = node.create_publisher(c.msg_type('diagnostics'), c.name('diagnostics'),
                                         c.qos('diagnostics'))
        self.timer = node.steady_timer(period, self.on_timer)

    def set_period(self, period: float) -> None:
        self.timer.cancel()
        self.node.destroy_timer(self.timer)
        self.timer = self.node.steady_timer(period, self.on_timer)

    def reject(self, topic: str, code: str, reason: str) -> None:
        self.rejections[f'rejected.{topic}.{code}'] += 1
        self.last_rejection = f'{topic}: {code}: {reason}'
        self._last_reject_t = time.monotonic()
        self.soon()

    def soon(self) -> None:
        """A report now unless one went out in the last 0.1 s (a flood of
        rejections stays a few reports); a state change that must be seen even
        when the next one follows within 0.1 s (a latched stop replaced by
        another) calls :meth:`publish`.
        """
        if time.monotonic() - self._last_pub_t > 0.1:
            self.publish()

    def on_timer(self) -> None:
        """The report period: published now, or right after the next servo
        cycle while the node's cycles run (one within the last 0.1 s).
        """
        if time.monotonic() - self._last_cycle < 0.1:
            self.pending = True
        else:
            self.publish()

    def after_cycle(self) -> None:
        """End of one servo cycle of the node: a waiting report goes out now."""
        self._last_cycle = time.monotonic()
        if self.pending:
            self.publish()

    def publish(self) -> None:
        self._last_pub_t = time.monotonic()
        self.pending = False
        level, message, values = self.status_fn()
        vals = dict(values)
        if self.rejections:
            vals['rejected_total'] = sum(self.rejections.values())
            vals.update(sorted(self.rejections.items()))
            vals['last_rejection'] = self.last_rejection
            if time.monotonic() - self._last_reject_t < self.recent:
                if level < WARN:
                    level = WARN
                    message = f'{message}; input refused: {self.last_rejection}'
        st = cv.diagnostic_status(self.node.get_fully_qualified_name(), level, message,
                                  self.hardware_id, vals)
        self.pub.publish(cv.diagnostic_array(self.node.get_clock().now().nanoseconds, [st]))
