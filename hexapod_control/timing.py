"""Servo timing that needs no ROS: how a real-time simulation keeps its
simulated time on the wall clock, which clock ticks to believe, and the
watchdogs and timing statistics the nodes report (steady clock).

A real machine does not pause when its computer is late: between two
controller cycles the drives hold the last voltage and the physics goes on.
A simulated plant ticked by a timer must do the same, or every late tick
loses the machine one period against the setpoints (which are stamped with
the wall clock) and the loss shows up as following error that no real
machine would have.
"""
from __future__ import annotations

import bisect
from collections.abc import Sequence
import math
import time

__all__ = ['PeriodClock', 'ClockGuard', 'Watchdog', 'LateTicks', 'WindowStats', 'WindowSamples']


class PeriodClock:
    """Simulated time on a grid of whole periods that follows a wall clock.

    ``advance(now_ns)`` at each timer tick returns how many periods the
    simulation steps (the voltage held over all of them, a zero-order hold)
    so that the simulated time ``t_ns`` stays within half a period of
    ``now_ns``: 1 for a tick on time, n for a tick n − 1 periods late, at
    least 1 (a tick always steps, so a timer firing early never stalls the
    feedback), at most ``max_periods``.  A gap beyond that (the process was
    stopped, or the host stalled longer than the drive watchdog allows) is
    not simulated: the clock steps ``max_periods`` and then jumps to
    ``now_ns``, and ``lost_ns`` adds up the time skipped so.

    period_ns: servo period [ns], > 0.  t0_ns: the simulated time at start
    [ns] (the grid's origin).  max_periods: >= 1.
    """

    __slots__ = ('period_ns', 't_ns', 'max_periods', 'caught_up', 'lost_ns')

    def __init__(self, period_ns: int, t0_ns: int, max_periods: int):
        if period_ns <= 0 or max_periods < 1:
            raise ValueError(f'period_ns ({period_ns}) must be > 0 and max_periods '
                             f'({max_periods}) >= 1')
        self.period_ns = int(period_ns)
        self.t_ns = int(t0_ns)
        self.max_periods = int(max_periods)
        self.caught_up = 0          # periods stepped beyond one per tick
        self.lost_ns = 0            # wall time not simulated (gaps beyond max_periods)

    def advance(self, now_ns: int) -> int:
        """Periods to step at a tick at ``now_ns`` [ns]; ``t_ns`` moves on by
        them (and to ``now_ns`` after a gap beyond ``max_periods``).
        """
        P = self.period_ns
        n = (now_ns - self.t_ns + P // 2) // P
        if n < 1:
            n = 1
        elif n > self.max_periods:
            self.t_ns += self.max_periods * P
            self.lost_ns += now_ns - self.t_ns
            self.t_ns = now_ns
            self.caught_up += self.max_periods - 1
            return self.max_periods
        self.t_ns += n * P
        self.caught_up += n - 1
        return int(n)

    def resync(self, now_ns: int) -> None:
        """Put the simulated time at ``now_ns`` without stepping (the machine
        stands still: on its brakes).
        """
        self.t_ns = int(now_ns)


class ClockGuard:
    """The ticks of a servo clock that anyone on the network can publish
    (ROS /clock): a tick moves time on only by a plausible increment.

    ``step(t_ns)`` returns the increment [ns] to advance by, or None for a
    refused tick (nothing advances, nothing is published for it): a tick
    before the last accepted one, or more than ``max_step_ns`` after it.  A
    clock that genuinely restarted or jumped (a simulation started again)
    is adopted once ``adopt_after`` refused ticks in a row agree with each
    other (each within (0, max_step_ns] of the one before): one stray
    message never moves the time, a new timeline does within a few ticks.
    The first tick is accepted with increment 0.  ``reason`` says why the
    last tick was refused.

    max_step_ns: > 0; adopt_after: >= 2.
    """

    __slots__ = ('max_step_ns', 'adopt_after', 'last_ns', 'reason', 'refused', 'adopted',
                 '_run_last', '_run_len')

    def __init__(self, max_step_ns: int, adopt_after: int = 5):
        if max_step_ns <= 0 or adopt_after < 2:
            raise ValueError(f'max_step_ns ({max_step_ns}) must be > 0 and adopt_after '
                             f'({adopt_after}) >= 2')
        self.max_step_ns = int(max_step_ns)
        self.adopt_after = int(adopt_after)
        self.last_ns: int | None = None
        self.reason = ''
        self.refused = 0            # ticks refused so far
        self.adopted = 0            # new timelines adopted so far
        self._run_last: int | None = None     # the refused ticks that agree with each other
        self._run_len = 0

    def step(self, t_ns: int) -> int | None:
        t_ns = int(t_ns)
        if self.last_ns is None:
            self.last_ns = t_ns
            return 0
        dt = t_ns - self.last_ns
        if 0 <= dt <= self.max_step_ns:
            self.last_ns = t_ns
            self._run_last, self._run_len = None, 0
            return dt
        self.refused += 1
        self.reason = (f'clock went back {-dt * 1e-9:.9f} s' if dt < 0 else
                       f'clock jumped {dt * 1e-9:.9f} s ahead (at most '
                       f'{self.max_step_ns * 1e-9:g} s per tick)')
        r = self._run_last
        if r is not None and 0 < t_ns - r <= self.max_step_ns:
            self._run_len += 1
        else:
            self._run_len = 1
        self._run_last = t_ns
        if self._run_len >= self.adopt_after:
            self.last_ns = t_ns                 # a new timeline: from here, no motion for the jump
            self._run_last, self._run_len = None, 0
            self.adopted += 1
            self.reason = f'clock restarted at {t_ns * 1e-9:.9f} s: adopted'
            return 0
        return None


class Watchdog:
    """Time since the last ``feed()`` on ``clock`` [s] (default the steady
    clock; a simulation's clock stops with the simulation): ``expired`` once
    ``timeout`` [s] passed without one (never expired before the first feed
    unless ``armed``).  ``longest_gap`` [s]: the longest interval between two
    feeds so far (0 before the second; the arming instant is not a feed), what
    the fed side actually went without, whatever the sender did.
    """

    def __init__(self, timeout: float, armed: bool = False, clock=None):
        self.timeout = timeout
        self.clock = clock or time.monotonic
        self.last = self.clock() if armed else None
        self.tripped = False      # latched by the owner when it acted on expiry
        self.longest_gap = 0.0
        self._fed_at = None

    def feed(self) -> None:
        now = self.clock()
        if self._fed_at is not None:
            self.longest_gap = max(self.longest_gap, now - self._fed_at)
        self._fed_at = self.last = now
        self.tripped = False

    @property
    def fed(self) -> bool:
        return self.last is not None

    def age(self) -> float:
        return math.inf if self.last is None else self.clock() - self.last

    @property
    def expired(self) -> bool:
        return self.last is not None and self.age() > self.timeout


class LateTicks:
    """Counts the ticks of a ``period`` [s] timer that came more than 1.5
    periods after the previous one (steady clock): ``tick()`` in the timer's
    callback, ``count`` the late ones so far.
    """

    def __init__(self, period: float):
        self.period = period
        self.count = 0
        self._last = None

    def tick(self) -> None:
        now = time.monotonic()
        if self._last is not None and now - self._last > 1.5 * self.period:
            self.count += 1
        self._last = now


class WindowStats:
    """Mean and largest of a duration [s] over one /diagnostics report window:
    ``add(x)`` on the hot path (three operations), ``report(name)`` ->
    {name_mean_ms, name_max_ms} and a new window.
    """

    __slots__ = ('n', 'total', 'largest')

    def __init__(self):
        self.n, self.total, self.largest = 0, 0.0, 0.0

    def add(self, x: float) -> None:
        self.n += 1
        self.total += x
        if x > self.largest:
            self.largest = x

    def report(self, name: str) -> dict:
        out = {f'{name}_mean_ms': round(1e3 * self.total / self.n, 4) if self.n else float('nan'),
               f'{name}_max_ms': round(1e3 * self.largest, 4) if self.n else float('nan')}
        self.n, self.total, self.largest = 0, 0.0, 0.0
        return out


class WindowSamples:
    """Every sample of a latency [ns] over one /diagnostics report window
    (``add(x)``: one list append on the hot path, at most ``cap`` per window)
    and ``report(name, over_ns)`` -> {name_p50_ms, name_p99_ms, name_max_ms,
    name_n, name_over_period}: percentiles with numpy's default (linear)
    interpolation, on Python ints — np.percentile's first call imports
    numpy.ma, a stall of the servo loop at its first report — and the
    count of samples over ``over_ns``; an empty window reports nothing.
    """

    __slots__ = ('samples', 'cap')

    def __init__(self, cap: int = 20000):
        self.samples: list = []
        self.cap = cap

    def add(self, x: int) -> None:
        if len(self.samples) < self.cap:
            self.samples.append(x)

    @staticmethod
    def quantile(sorted_samples: Sequence, q: float) -> float:
        """The q-quantile of an ascending sequence, as numpy.quantile with method 'linear'."""
        h = (len(sorted_samples) - 1) * q
        i = int(h)
        lo = sorted_samples[i]
        return lo if i + 1 >= len(sorted_samples) else lo + (h - i) * (sorted_samples[i + 1] - lo)

    def report(self, name: str, over_ns: int) -> dict:
        a, self.samples = sorted(self.samples), []
        if not a:
            return {}
        return {f'{name}_p50_ms': round(self.quantile(a, 0.5) * 1e-6, 4),
                f'{name}_p99_ms': round(self.quantile(a, 0.99) * 1e-6, 4),
                f'{name}_max_ms': round(a[-1] * 1e-6, 4),
                f'{name}_n': len(a),
                f'{name}_over_period': len(a) - bisect.bisect_right(a, over_ns)}
