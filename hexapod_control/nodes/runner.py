"""Every node's ``main``: :func:`run`.

``rclpy.init`` (without rclpy's signal handlers: :class:`StopSignals`) →
node → the EventsExecutor spun with a *finite* timeout (its untimed spin
never fires timers and ignores SIGTERM in this rclpy build) until
SIGINT/SIGTERM or an external shutdown → ``destroy_node`` →
``rclpy.try_shutdown``.
"""
from __future__ import annotations

import gc
import sys
import time
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .params import ParameterError
from ..contract import ContractError
from ..process import ExitDeadline, StopSignals

__all__ = ['run', 'run_nodes', 'MAX_EXECUTOR_ERRORS', 'EXECUTOR_ERROR_WINDOW', 'EXIT_DEADLINE']

MAX_EXECUTOR_ERRORS = 100     # executor failures within EXECUTOR_ERROR_WINDOW that end a node
EXECUTOR_ERROR_WINDOW = 10.0  # s
EXIT_DEADLINE = 4.0           # s from the end of the loop to the end of the process


def run(node_factory: Callable[[], Node], args: Sequence[str] | None = None,
        spin_timeout: float = 0.2) -> int:
    """Run a node: init → node → EventsExecutor loop → clean shutdown; returns the exit status
    (0; 2 when the node refused its parameters or machine file; 1 when the
    executor failed persistently).

    Stop (SIGINT, SIGTERM; :class:`StopSignals`, rclpy's handlers off): the
    handler marks the node ``stopping`` (its subscriptions act on no more
    input: the state at the signal is the last one) and queues a task that
    completes the stop future; the executor runs it between two callbacks
    and returns, no callback runs after that; the
    node logs ``stopping (SIGINT)`` (INFO), is destroyed, and only then is
    the context shut down: nothing can publish on a dead context.  A
    callback's exception is caught at the callback (HexapodNode's guards);
    one that escapes to the executor is counted as INTERNAL_ERROR of
    ``executor`` and the node goes on, unless more than MAX_EXECUTOR_ERRORS
    come within EXECUTOR_ERROR_WINDOW s (a FATAL line, status 1).  From the
    end of the loop the process has EXIT_DEADLINE s to end (``ExitDeadline``:
    a cleanup call that never returns costs a WARN line, not a hang).
    """
    name = getattr(node_factory, 'NODE_NAME', 'hexapod_control')
    return run_nodes([node_factory], args, spin_timeout, name)


def run_nodes(factories: Sequence[Callable[[], Node]], args: Sequence[str] | None = None,
              spin_timeout: float = 0.2, name: str = 'hexapod_control') -> int:
    """:func:`run` for several nodes in one process (the ``composed``
    executable): one context, one EventsExecutor, the nodes built in the order
    given and destroyed in reverse; a signal stops them all between two
    callbacks; an executor failure is reported by every node (they share it).
    ``name``: the logger of a refusal to start.
    """
    from collections import deque

    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    stop = StopSignals().install()
    rclpy.init(args=sys.argv if args is None else list(args),
               signal_handler_options=SignalHandlerOptions.NO)
    nodes: list = []
    executor = None
    status = 0
    try:
        try:
            for factory in factories:
                nodes.append(factory())
        except (ParameterError, ContractError) as e:
            rclpy.logging.get_logger(getattr(factory, 'NODE_NAME', name)).fatal(
                f'refusing to start: {e}')
            return 2
        except ExternalShutdownException:
            return 0
        except Exception:
            if not rclpy.ok():          # shut down from elsewhere while starting
                return 0
            raise
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        for node in nodes:
            if hasattr(node, 'apply_scheduling'):
                node.apply_scheduling()
        # everything built so far (modules, rclpy, the model, the node) lives as
        # long as the process: out of the collector's sight, a collection scans
        # only what the loop itself allocates (a full collection of the start-up
        # objects would be a pause of many servo periods)
        gc.collect()
        gc.freeze()
        for node in nodes:
            if hasattr(node, 'gc_pauses'):
                node.gc_pauses.reset()      # count the loop's collections, not that one
        done = Future()

        def complete():                     # a task: runs in the executor, between callbacks
            if not done.done():
                done.set_result(stop.signum)

        def on_stop():                      # in the signal handler: set a flag, queue the task
            for node in nodes:
                node.stopping = True
            executor.create_task(complete)

        stop.on_stop = on_stop
        if stop.requested:                  # a signal while the nodes were being built
            for node in nodes:
                node.stopping = True
            complete()
        failures: deque = deque()
        while rclpy.ok() and not done.done():
            try:
                executor.spin_until_future_complete(done, timeout_sec=spin_timeout)
            except ExternalShutdownException:
                break
            except Exception as e:  # noqa: BLE001 - a control node must survive its own bugs
                # a callback's exception escaped its guard (the guards cover every
                # callback of ours), or the experimental EventsExecutor failed to
                # hand an event to Python ("Unable to convert call argument ...",
                # seen under heavy load): that one event is lost, the node goes on
                # and reports it; only a persistent failure ends the node
                if not rclpy.ok() or done.done():
                    break
                now = time.monotonic()
                failures.append(now)
                while failures[0] < now - EXECUTOR_ERROR_WINDOW:
                    failures.popleft()
                for node in nodes:
                    if hasattr(node, 'fault'):
                        node.fault('executor', e)
                if len(failures) > MAX_EXECUTOR_ERRORS:
                    nodes[0].get_logger().fatal(
                        f'giving up: {len(failures)} executor failures within '
                        f'{EXECUTOR_ERROR_WINDOW:g} s, the last {type(e).__name__}: {e}')
                    status = 1
                    break
        if stop.requested:
            for node in nodes:
                node.get_logger().info(f'stopping ({stop.name})')
    finally:
        stop.on_stop = None
        if nodes:
            # the nodes' work is done and their state final: whatever the cleanup
            # below or the interpreter's exit does, the process ends in time
            # (before ros2 launch escalates to SIGTERM and SIGKILL)
            who = ', '.join(n.get_name() for n in nodes)
            ExitDeadline(EXIT_DEADLINE, status, (
                f'[WARN] [{time.time():.9f}] [{who}]: the middleware did not finish '
                f'its cleanup within {EXIT_DEADLINE:g} s; exiting now')).arm()
        if executor is not None:
            for node in reversed(nodes):
                executor.remove_node(node)
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return status
