"""Plumbing shared by the operator tools (target, monitor, record, demo).

A tool is a short-lived rclpy program: ``--ros-args`` (namespace, remaps,
``use_sim_time``) go to ``rclpy.init``; everything before them to argparse.
It spins an EventsExecutor with a *finite* timeout (its untimed spin never
dispatches timers and ignores SIGTERM in this rclpy build, ROS_NOTES) until
its own condition, a deadline, SIGINT or SIGTERM.  Signals are the tool's
own (``process.StopSignals``, rclpy's handlers off): a signal only sets
``stopped``; the tool leaves its loop, destroys its node and only then shuts
the context down, so nothing runs on a dead context and no traceback is
printed.

Servo-rate topics are taken *raw* (CDR bytes, no deserialisation in the
callback) and only the newest sample is deserialised when it is shown:
a Python subscriber cannot afford to deserialise a dozen 1 kHz streams.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Callable, Optional, Sequence

__all__ = ['split_ros_args', 'ToolContext', 'Latest', 'EXIT_OK', 'EXIT_REJECTED', 'EXIT_USAGE',
           'EXIT_TIMEOUT', 'EXIT_INTERRUPTED']

EXIT_OK = 0
EXIT_REJECTED = 1          # the graph answered no (target rejected, ...)
EXIT_USAGE = 2             # bad command line
EXIT_TIMEOUT = 3           # nobody answered in time (no ik_node, no data)
EXIT_INTERRUPTED = 130     # SIGINT / SIGTERM


def split_ros_args(argv: Optional[Sequence[str]] = None):
    """(tool_args, full_argv): the arguments for argparse (ROS arguments
    removed) and the full argv for ``rclpy.init``.
    """
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if argv is None else argv)
    return remove_ros_args(argv)[1:], argv


def parse_args(parser: argparse.ArgumentParser, argv: Optional[Sequence[str]] = None):
    """(namespace, full_argv); argparse errors exit with EXIT_USAGE (2)."""
    tool_args, full = split_ros_args(argv)
    return parser.parse_args(tool_args), full


class Latest:
    """The newest raw sample of one topic, deserialised on demand.

    ``count`` messages seen, ``stamp`` the steady time of the last one.
    """

    __slots__ = ('msg_type', 'raw', 'count', 'stamp', '_msg', '_msg_of')

    def __init__(self, msg_type):
        self.msg_type = msg_type
        self.raw = None
        self.count = 0
        self.stamp = None
        self._msg = None
        self._msg_of = -1

    def __call__(self, raw):
        self.raw = raw
        self.count += 1
        self.stamp = time.monotonic()

    @property
    def msg(self):
        """The newest message (deserialised once per new sample), or None."""
        if self.raw is None:
            return None
        if self._msg_of != self.count:
            from rclpy.serialization import deserialize_message
            self._msg = deserialize_message(self.raw, self.msg_type)
            self._msg_of = self.count
        return self._msg

    def age(self) -> float:
        return float('inf') if self.stamp is None else time.monotonic() - self.stamp


class ToolContext:
    """rclpy context + one node + an EventsExecutor, with SIGINT/SIGTERM
    turned into a ``stopped`` flag.  Use as a context manager::

        with ToolContext('target', argv) as t:
            t.spin_until(lambda: ..., timeout=5.0)

    The handlers are installed before ``rclpy.init``; on exit the previous
    ones are put back, or, when a signal came, further ones are ignored (a
    second Ctrl-C while the tool stops).
    """

    def __init__(self, node_name: str, argv: Sequence[str], node_factory: Optional[Callable] = None):
        self.node_name = node_name
        self.argv = list(argv)
        self.node_factory = node_factory
        self.stopped = False
        self.signal = None
        self.node = None
        self.executor = None
        self._signals = None

    def __enter__(self):
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        from ..process import StopSignals
        self._signals = StopSignals().install()
        self._signals.on_stop = self._on_signal
        rclpy.init(args=self.argv, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = (self.node_factory() if self.node_factory is not None
                         else rclpy.create_node(self.node_name))
            self.executor = EventsExecutor()
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.try_shutdown()
            self._signals.restore()
            raise
        return self

    def _on_signal(self):
        self.stopped = True
        self.signal = self._signals.signum

    def __exit__(self, *exc):
        import rclpy
        try:
            if self.executor is not None:
                if self.node is not None:
                    self.executor.remove_node(self.node)
                self.executor.shutdown()
            if self.node is not None:
                self.node.destroy_node()
        finally:
            rclpy.try_shutdown()
            self._signals.restore()
        return False

    @property
    def interrupted(self) -> bool:
        return self.stopped

    def spin_once(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=max(1e-3, float(timeout)))

    def spin_until(self, predicate: Callable[[], bool], timeout: Optional[float] = None,
                   step: float = 0.05) -> bool:
        """Spin until ``predicate()`` (True), the timeout or a signal (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.stopped:
            if predicate():
                return True
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return bool(predicate())
                self.spin_once(min(step, left))
            else:
                self.spin_once(step)
        return False

    def spin_for(self, seconds: float, step: float = 0.05) -> bool:
        """Spin for ``seconds`` (wall); False when interrupted."""
        self.spin_until(lambda: False, timeout=seconds, step=step)
        return not self.stopped
