"""What a process of this package does with its operating system: stop
signals, scheduling (CPU affinity, SCHED_FIFO) and the garbage collector's
pauses.

Pure Python (signal, os, gc): no rclpy, so it is unit-tested without a ROS
context.  :class:`StopSignals` replaces rclpy's signal handlers in every node
and tool; :func:`set_cpu_affinity` and :func:`set_realtime_priority` act on
every thread of the process; :class:`GcPauses` counts the collections of the
loop; :class:`ExitDeadline` bounds how long a stopping process may take to
exit.
"""
from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading
import time
from typing import Any, Callable

__all__ = ['StopSignals', 'ExitDeadline', 'GcPauses', 'parse_cpu_list', 'check_cpu_list',
           'set_cpu_affinity', 'set_realtime_priority']


def parse_cpu_list(text: str) -> set[int]:
    """The CPUs of a Linux cpu list ('1', '0-1', '0,2-3'; '' = none) as a set;
    ValueError with the reason when malformed.
    """
    cpus: set[int] = set()
    for part in filter(None, (p.strip() for p in str(text).split(','))):
        lo, _, hi = part.partition('-')
        a, b = int(lo), int(hi) if hi else int(lo)
        if a < 0 or b < a:
            raise ValueError(f'bad CPU range {part!r}')
        cpus.update(range(a, b + 1))
    return cpus


def check_cpu_list(value) -> str | None:
    """None if ``value`` is a CPU list of this machine, else the reason."""
    try:
        cpus = parse_cpu_list(value)
    except ValueError as e:
        return f'{value!r} is not a CPU list like "1", "0-1" or "0,2" ({e})'
    have = os.cpu_count() or 1
    if cpus and max(cpus) >= have:
        return f'CPU {max(cpus)} does not exist (this machine has {have})'
    return None


def _each_thread(apply, refused: str) -> str | None:
    """``apply(tid)`` for every thread of this process (Linux; threads created
    later inherit what their creator has).  None on success, else ``refused``
    with the OS's reason.
    """
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            apply(tid)
        except ProcessLookupError:
            continue                    # the thread ended meanwhile
        except (OSError, AttributeError) as e:
            return refused.format(e)
    return None


def set_cpu_affinity(cpus: set[int]) -> str | None:
    """Pin every thread of this process to ``cpus``.  None on success, else the reason."""
    return _each_thread(lambda tid: os.sched_setaffinity(tid, cpus),
                        f'CPU affinity {sorted(cpus)} refused ({{}}); running on every CPU')


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO ``priority`` for every thread of this process.  None on
    success, else the reason.  0 restores normal scheduling (SCHED_OTHER).
    """
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    return _each_thread(lambda tid: os.sched_setscheduler(tid, policy, os.sched_param(priority)),
                        f'SCHED_FIFO {priority} refused ({{}}); running with normal scheduling')


class GcPauses:
    """Collections of Python's cyclic garbage collector in this process and the
    longest pause [s] (``gc.callbacks``; costs nothing between collections).
    ``nodes.runner.run`` freezes the start-up heap (``gc.freeze``), so in the loop a
    collection scans only what the loop allocated; these counters on
    /diagnostics show whether that holds.
    """

    def __init__(self):
        self.count = 0
        self.longest = 0.0
        self.frozen = 0
        self._t0 = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._t0 = time.perf_counter()
        else:
            self.count += 1
            self.longest = max(self.longest, time.perf_counter() - self._t0)

    def reset(self) -> None:
        """Start counting (after the freeze); reads the frozen count once: it is a
        walk over the frozen objects, too slow for every report.
        """
        self.count, self.longest = 0, 0.0
        self.frozen = gc.get_freeze_count()

    def values(self) -> dict:
        return {'gc_collections': self.count, 'gc_longest_pause_ms': round(1e3 * self.longest, 3),
                'gc_frozen_objects': self.frozen}

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


class StopSignals:
    """SIGINT and SIGTERM as a request to stop, for a process whose rclpy
    context is initialised with ``signal_handler_options=SignalHandlerOptions.NO``.

    rclpy's own handler shuts the context down from the signal, while the
    executor still runs callbacks that publish (``publisher's context is
    invalid``).  This one (Python's handler, run in the main thread between
    two bytecodes) only records the first signal (``signum``), counts them
    (``count``) and calls ``on_stop()`` (at every signal: a tool may treat a
    second one as "now"): it takes no lock, touches no ROS entity and logs
    nothing.  The owner then stops spinning, destroys its node and shuts the
    context down, in that order.

    ``install()`` before ``rclpy.init``; ``restore()`` puts the previous
    handlers back — unless a signal came: then the process is on its way
    out and further ones are ignored (SIG_IGN: a second Ctrl-C while it
    stops).  SIG_IGN rather than a Python handler: the interpreter's
    finalization resets Python handlers to SIG_DFL, where a second signal
    would end the process by the signal after its clean stop.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self.count = 0
        self.on_stop: Callable[[], Any] | None = None
        self._previous: dict = {}

    def install(self) -> 'StopSignals':
        for s in self.SIGNALS:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum
        if self.on_stop is not None:
            try:
                self.on_stop()
            except Exception:  # noqa: BLE001 - nothing may escape a signal handler
                pass

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ''

    def restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, signal.SIG_IGN if self.requested else h)
        self._previous.clear()


class ExitDeadline:
    """A stopping process exits within ``seconds`` whatever its cleanup does.

    ``arm()`` once the process has decided to stop (its work done, its state
    final): if it has not exited ``seconds`` later — a middleware call in its
    cleanup or in the interpreter's finalization that never returns — a
    daemon thread writes ``message`` (one line, to stderr) and ends the
    process with ``os._exit(status)``.  Should that thread never run (a hang
    that holds the interpreter lock), faulthandler's own thread dumps every
    thread's stack to stderr ``grace`` s later and exits with status 1: the
    stack says where it hung.  Nothing is cancelled: a process that exits in
    time takes both with it.
    """

    def __init__(self, seconds: float, status: int = 0, message: str = '', grace: float = 2.0):
        self.seconds = float(seconds)
        self.status = int(status)
        self.message = message
        self.grace = float(grace)
        self.armed = False

    def arm(self) -> 'ExitDeadline':
        if self.armed:
            return self
        self.armed = True
        try:
            faulthandler.dump_traceback_later(self.seconds + self.grace, exit=True,
                                              file=sys.__stderr__)
        except (RuntimeError, ValueError, AttributeError, OSError):
            pass                        # no usable stderr: the thread below still acts
        threading.Thread(target=self._expire, name='exit-deadline', daemon=True).start()
        return self

    def _expire(self) -> None:
        time.sleep(self.seconds)
        if self.message:
            try:
                os.write(2, (self.message.rstrip('\n') + '\n').encode())
            except OSError:
                pass
        os._exit(self.status)
