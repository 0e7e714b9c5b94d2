"""The base class of every node, :class:`HexapodNode`: contract, parameters
(``machine_file`` first, then the node's ``PARAMS``), the machine model,
diagnostics on ``/diagnostics``, input rejection bookkeeping and guarded
callbacks (an exception is counted and reported, the node goes on).
"""
from __future__ import annotations

import time
import traceback
from collections import Counter

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from .. import conversions as cv
from ..contract import load_contract
from ..model import ModelError, load_model
from ..plausibility import InputBounds
from ..process import GcPauses, parse_cpu_list, set_cpu_affinity, set_realtime_priority
from ..timing import ClockGuard
from .inputs import BAD_CLOCK, CLOCK_MAX_STEP, clock_refusal
from .params import COMMON_PARAMS, ParameterError, Params, declare_parameters, machine_file_spec
from .reporting import ERROR, INTERNAL_ERROR, OK, WARN, Diagnostics, ThrottledLog

__all__ = ['HexapodNode']

class HexapodNode(Node):
    """Base of the four nodes: contract, parameters, model, diagnostics.

    Subclasses set ``PARAMS`` (tuple of ParamSpec), may override
    ``check_params(values) -> reason | None`` (combinations),
    ``params_changed(params, names)`` and ``diagnostic_status() -> (level,
    message, values)``.
    """

    PARAMS: tuple = ()

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.contract = load_contract()
        # stage 1: the machine file (other defaults may follow from it)
        self.p = declare_parameters(self, (machine_file_spec(), *COMMON_PARAMS),
                                    on_change=self._params_changed)
        try:
            self.model = load_model(self.p.machine_file)
        except ModelError as e:
            raise ParameterError('machine_file', f'{self.p.machine_file}: {e}') from None
        # stage 2: the node's own parameters
        # (a default may follow parameters declared before it: ParamSpec.uses)
        declare_parameters(self, self.PARAMS, cross_check=self.check_params,
                           on_change=self._params_changed, bag=self.p,
                           resolve=lambda s, values: s.resolved(self.model, values))
        self.log = ThrottledLog(self.get_logger(), self.p.log_throttle)
        self.faults: Counter = Counter()
        self.scheduling = 'normal'          # set by apply_scheduling()
        # a stop signal came (set by run() from the signal handler): no input is
        # acted on any more, the node's state stays the one it had at the signal
        self.stopping = False
        self.scheduling_refused = ''
        self.affinity = 'any'               # CPUs, set by apply_scheduling()
        self.gc_pauses = GcPauses()
        self.diag = Diagnostics(self, self._reported_status, self.p.diagnostics_period,
                                hardware_id=self.model.name)
        self.bounds = InputBounds.from_model(self.model)      # plausibility of every input field
        self._sim_clock = bool(self.get_parameter('use_sim_time').value)

    def destroy_node(self):
        self.gc_pauses.close()
        return super().destroy_node()

    # -- parameters
    def check_params(self, values: dict) -> str | None:
        return None

    def params_changed(self, params: Params, names: set) -> None:
        pass

    def _params_changed(self, params: Params, names: set) -> None:
        if 'log_throttle' in names:
            self.log.period = params.log_throttle
        if 'diagnostics_period' in names:
            self.diag.set_period(params.diagnostics_period)
        self.params_changed(params, names)

    # -- endpoints from the contract
    def publisher(self, key: str, **fields):
        c = self.contract
        return self.create_publisher(c.msg_type(key), c.name(key, **fields), c.qos(key))

    def subscription(self, key: str, callback, raw_errors: bool = False, raw: bool = False):
        """Subscription of contract topic ``key`` (``raw``: the callback gets the
        serialized bytes; see :class:`RawInput`); ``callback(msg)`` is guarded:
        an InputError is counted and reported, any other exception is logged
        with its traceback (throttled) and reported as INTERNAL_ERROR; the
        node keeps running either way."""
        c = self.contract
        if key == 'clock' and not raw:
            # the node's own /clock ticks (use_sim_time): a Clock that is not a
            # time is refused, and counted once, by the TimeSource's guard
            # (_clock_guard) that gets the same message
            tick = callback

            def callback(msg):
                if clock_refusal(msg) is None:
                    tick(msg)

        def guarded(msg):
            if self.stopping:
                return
            try:
                callback(msg)
            except cv.InputError as e:
                self.reject(key, e.code, e.reason)
            except Exception as e:  # noqa: BLE001 - a control node must survive its own bugs
                self.fault(key, e)
        guarded.guarded = True

        # on sim time (the lockstep loop) every sample counts and a node that is
        # not in the loop's critical path (fk_node) may fall behind and catch
        # up: the writer's depth; in real time a backlog is only latency: the
        # profile's reader_depth
        lossless = bool(self.get_parameter('use_sim_time').value)
        return self.create_subscription(c.msg_type(key), c.name(key, **{}), guarded,
                                        c.qos(key, reader=not lossless), raw=raw)

    def servo_timer(self, period: float, callback, phase: float = 0.0):
        """Timer of the node clock at ``period`` [s] whose ticks fall ``phase``
        [0, 1) of a period after each whole multiple of the period on that clock
        (system time when not on sim time): the nodes of one machine agree on
        where in the servo period each of them runs (plant_node's and ik_node's
        ``timer_phase``), so their work does not pile up on the same instant of
        every cycle.  rcl timers keep the phase of their creation time (a late
        tick skips the missed periods, it does not shift the grid), so the timer
        is created at that instant: sleep, spin on the clock for the last 0.2
        ms, create, and check — a process preempted there (a loaded machine)
        tries again, up to 5 times, and says so if it never got within
        max(0.1 period, 0.3 ms) (at most a quarter period)."""
        callback = self._timer_guard(callback)
        clock = self.get_clock()
        P = int(round(period * 1e9))
        at = int(round((phase % 1.0) * P))
        tol = min(P // 4, max(P // 10, 300_000))
        for _ in range(5):
            wait = (at - clock.now().nanoseconds) % P
            if wait > 200_000:
                time.sleep((wait - 200_000) * 1e-9)
            while True:                  # to the instant: at most ~0.2 ms of spinning
                d = (at - clock.now().nanoseconds) % P
                if d == 0 or d > P - 20_000 or d > wait:
                    break
                wait = d
            timer = self.create_timer(period, callback)
            late = (clock.now().nanoseconds - at) % P
            if late <= tol:
                return timer
            self.destroy_timer(timer)
        self.get_logger().warning(f'servo timer {late * 1e-6:.3f} ms past its phase '
                                  f'{phase:g} of the {period * 1e3:g} ms period (machine busy)')
        return self.create_timer(period, callback)

    def service(self, key: str, callback):
        """Server of contract service ``key``; ``callback(request, response)``
        fills and returns the response.  Guarded: any exception is logged
        with its traceback (throttled) and reported as INTERNAL_ERROR, and
        answers a failed response with the reason (``success``/``message``
        fields, when the type has them)."""
        c = self.contract

        def guarded(request, response):
            try:
                return callback(request, response)
            except Exception as e:  # noqa: BLE001 - a control node must survive its own bugs
                self.fault(key, e)
                if hasattr(response, 'success'):
                    response.success = False
                    response.message = f'internal error {type(e).__name__}: {e}'
                return response

        return self.create_service(c.srv_type(key), c.service_name(key), guarded)

    def steady_timer(self, period: float, callback):
        """Timer on the steady clock (fires in wall time also with use_sim_time);
        ``callback()`` guarded as the servo timer's."""
        return self.create_timer(period, self._timer_guard(callback),
                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _timer_guard(self, callback):
        """``callback()`` (no argument: the executor passes a TimerInfo to a
        callback that takes one) with any exception counted and reported as
        an INTERNAL_ERROR of ``timer`` (:meth:`fault`): the timer goes on."""
        def guarded():
            try:
                callback()
            except Exception as e:  # noqa: BLE001 - a control node must survive its own bugs
                self.fault('timer', e)
        return guarded

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        """rclpy's ``Node.create_subscription`` with the callback guarded: a
        callback that :meth:`subscription` did not wrap already has its
        exceptions counted as INTERNAL_ERROR of the topic (and is not called
        once the node is ``stopping``); rclpy's own /clock
        subscription (the TimeSource's, created with ``use_sim_time``) goes
        through :meth:`_clock_guard`."""
        from rclpy.time_source import TimeSource
        if isinstance(getattr(callback, '__self__', None), TimeSource):
            callback = self._clock_guard(callback)
        elif not getattr(callback, 'guarded', False):
            inner = callback

            def callback(msg):
                if self.stopping:
                    return
                try:
                    inner(msg)
                except Exception as e:  # noqa: BLE001 - a control node must survive its own bugs
                    self.fault(topic, e)
        return super().create_subscription(msg_type, topic, callback, *args, **kwargs)

    def _clock_guard(self, set_clock):
        """The /clock callback of rclpy's TimeSource (``set_clock(msg)`` sets
        the node clock) behind checks: a Clock that is not a time (sec < 0 or
        nanosec >= 1e9; rclpy raises ValueError on a negative one) is refused
        as BAD_CLOCK on /diagnostics, and one that jumps back or more than
        CLOCK_MAX_STEP ahead (anyone on the domain can publish /clock: one
        stray message would move every stamp window with it) as
        STAMP_BACKWARDS / STAMP_AHEAD — the node clock stays where it was
        (a clock that restarted is adopted after a few consistent ticks:
        ``hexapod_control.timing.ClockGuard``); any other exception is an
        INTERNAL_ERROR of ``clock``.  Installed while the node is being built
        (before ``self.diag`` exists); a message can only come once it spins."""
        guard = ClockGuard(int(CLOCK_MAX_STEP * 1e9))

        def on_clock(msg):
            reason = clock_refusal(msg)
            code = BAD_CLOCK
            if reason is None:
                t = cv.clock_from_msg(msg)
                if guard.step(t) is None:
                    reason = guard.reason
                    code = cv.STAMP_BACKWARDS if t < guard.last_ns else cv.STAMP_AHEAD
            if reason is not None:
                if hasattr(self, 'diag'):
                    self.reject('clock', code, f'{reason}; the node clock stays at '
                                f'{self.get_clock().now().nanoseconds * 1e-9:.9f} s')
                return
            try:
                set_clock(msg)
            except Exception as e:  # noqa: BLE001 - bytes from the wire
                if hasattr(self, 'diag'):
                    self.fault('clock', e)
        on_clock.guarded = True
        return on_clock

    # -- reporting
    def reject(self, topic: str, code: str, reason: str) -> None:
        """Count, log (throttled) and report a refused input."""
        self.log.error(f'{topic}.{code}', f'{topic}: refused ({code}): {reason}')
        self.diag.reject(topic, code, reason)

    def fault(self, where: str, exc: BaseException) -> None:
        self.faults[where] += 1
        self.log.error(f'fault.{where}', f'{where}: internal error {type(exc).__name__}: {exc}\n'
                       + ''.join(traceback.format_exception(exc)))
        self.diag.reject(where, INTERNAL_ERROR, f'{type(exc).__name__}: {exc}')

    def apply_scheduling(self) -> None:
        """``cpu_affinity`` and ``realtime_priority`` for all the node's threads
        (called by :func:`run` before it spins; the executor's timer thread,
        created by the first spin, inherits both)."""
        cpus = parse_cpu_list(self.p.cpu_affinity)
        if cpus:
            reason = set_cpu_affinity(cpus)
            if reason is None:
                self.affinity = ','.join(map(str, sorted(cpus)))
            else:
                self.scheduling_refused = reason
                self.get_logger().warning(reason)
        prio = int(self.p.realtime_priority)
        if prio <= 0:
            return
        reason = set_realtime_priority(prio)
        if reason is None:
            self.scheduling = f'SCHED_FIFO {prio}'
        else:
            self.scheduling_refused = '; '.join(filter(None, (self.scheduling_refused, reason)))
            self.get_logger().warning(reason)

    def _reported_status(self):
        """The node's own status, raised to WARN when the real-time priority was
        refused and to ERROR while internal errors exist."""
        level, msg, vals = self.diagnostic_status()
        vals = {**vals, 'scheduling': self.scheduling, 'cpus': self.affinity,
                **self.gc_pauses.values()}
        if self.scheduling_refused and level < WARN:
            level, msg = WARN, f'{msg}; {self.scheduling_refused}'
        if self.faults:
            level, msg = ERROR, f'{msg}; internal errors: {dict(self.faults)}'
        return level, msg, vals

    def diagnostic_status(self):
        return OK, 'ok', {}

    # -- stamped inputs
    def now_ns(self) -> int:
        """The node's clock [ns]: /clock with use_sim_time, else the system
        clock (what rclpy's clock reads then, without its ~µs of objects)."""
        return self.get_clock().now().nanoseconds if self._sim_clock else time.time_ns()

    def stamp_guard(self, allow_zero: bool = False) -> cv.StampGuard:
        """A StampGuard with the node's stamp window (STAMP_PARAMS in PARAMS)."""
        return cv.StampGuard(allow_zero, lead=self.p.max_stamp_lead, age=self.p.max_stamp_age)


