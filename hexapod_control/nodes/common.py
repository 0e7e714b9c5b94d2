"""Plumbing shared by the nodes: parameters, diagnostics, watchdogs, main loop.

Parameters are declared once, declaratively, as :class:`ParamSpec` entries
(name, default, description, unit, range, read-only, array length, choices,
extra check).  :func:`declare_parameters` declares them with descriptors,
validates every later change in an on-set callback that answers
``SetParametersResult(successful=False, reason=...)``, and keeps a
:class:`Params` bag of the current values for the hot path.  A bad value at
start-up (params file or ``-p``) raises :class:`ParameterError`: the node
logs the reason and exits with status 2.

:class:`HexapodNode` is the base of every node: contract, parameters
(``machine_file`` first, then the node's ``PARAMS``), the machine model,
diagnostics on ``/diagnostics`` and input rejection bookkeeping.

:func:`run` is every node's ``main``: ``rclpy.init`` (without rclpy's
signal handlers: :class:`StopSignals`) → node → the EventsExecutor spun with
a *finite* timeout (its untimed spin never fires timers and ignores SIGTERM
in this rclpy build) until SIGINT/SIGTERM or an external shutdown →
``destroy_node`` → ``rclpy.try_shutdown``.  Every callback of a node is
guarded: an exception is counted and reported, the node goes on.
"""
from __future__ import annotations

import gc
import math
import signal
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from .. import conversions as cv
from ..contract import ContractError, load_contract
from ..loader import load_model
from ..model import ModelError, default_machine_file
from ..plausibility import InputBounds
from ..timing import ClockGuard, LateTicks, Watchdog, WindowSamples, WindowStats

__all__ = [
    'OK', 'WARN', 'ERROR', 'STALE', 'ParamSpec', 'Params', 'ParameterError',
    'declare_parameters', 'HexapodNode', 'Diagnostics', 'ThrottledLog', 'Watchdog', 'LateTicks',
    'GcPauses', 'RawInput', 'WindowSamples', 'WindowStats', 'STAMP_PARAMS',
    'run', 'StopSignals',
    'INTERNAL_ERROR', 'BAD_CLOCK', 'set_realtime_priority', 'set_cpu_affinity', 'parse_cpu_list',
]

OK = int.from_bytes(DiagnosticStatus.OK, 'little')
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
ERROR = int.from_bytes(DiagnosticStatus.ERROR, 'little')
STALE = int.from_bytes(DiagnosticStatus.STALE, 'little')
INTERNAL_ERROR = 'INTERNAL_ERROR'
BAD_CLOCK = 'BAD_CLOCK'         # a /clock message that is not a time (negative, nanosec >= 1e9)
CLOCK_MAX_STEP = 1.0            # s: a /clock further ahead of the node clock is refused

_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
          str: Parameter.Type.STRING}


# ----------------------------------------------------------- parameters ----

class ParameterError(ValueError):
    """A parameter value was refused at start-up (name + reason)."""

    def __init__(self, name: str, reason: str):
        super().__init__(f'parameter {name!r}: {reason}')
        self.name = name
        self.reason = reason


@dataclass(frozen=True)
class ParamSpec:
    """One parameter, declared once.

    default: bool, int, float, str, or a list/tuple of floats (DOUBLE_ARRAY;
    6×3 tables travel flat, row-major, with ``length=18``); or a callable
    ``default(model)`` for values that follow the machine file (home pose), or
    ``default(model, *values)`` with ``uses`` naming parameters declared before
    it whose values it takes (feedforward_node's gains follow its
    control_period; without values, e.g. for documentation, the callable's own
    defaults apply).  unit: SI unit shown in the description.  range: inclusive (lo, hi) for numbers, per
    element for arrays (None: unbounded; use ``positive`` for > 0).
    length: required array length.  choices: allowed strings.  check:
    callable(value) -> None or a reason string, for anything else.
    """
    name: str
    default: Any
    description: str
    unit: str = ''
    range: tuple | None = None
    read_only: bool = False
    length: int | None = None
    choices: tuple | None = None
    positive: bool = False
    check: Callable[[Any], str | None] | None = None
    uses: tuple = ()

    def resolved(self, model, values: Mapping[str, Any] | None = None) -> 'ParamSpec':
        """This spec with a callable default evaluated for ``model`` (and, with
        ``values``, the values of the parameters it ``uses``)."""
        if callable(self.default):
            args = [values[n] for n in self.uses] if values is not None else []
            return replace(self, default=self.default(model, *args))
        return self

    @property
    def type(self) -> Parameter.Type:
        if isinstance(self.default, (list, tuple)):
            return Parameter.Type.DOUBLE_ARRAY
        return _TYPES[type(self.default)]

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor()
        d.description = self.description + (f' [{self.unit}]' if self.unit else '')
        d.read_only = self.read_only
        notes = []
        if self.range is not None:
            lo, hi = self.range
            notes.append(f'range [{lo}, {hi}]' + (' per element' if self.length else ''))
            if self.type == Parameter.Type.DOUBLE and math.isfinite(lo) and math.isfinite(hi):
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                             step=0.0)]
            elif self.type == Parameter.Type.INTEGER:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        if self.positive:
            notes.append('> 0')
        if self.length is not None:
            notes.append(f'length {self.length}')
        if self.choices:
            notes.append('one of ' + ', '.join(self.choices))
        d.additional_constraints = '; '.join(notes)
        return d

    def validate(self, value) -> str | None:
        """None if ``value`` is acceptable, else the reason."""
        t = self.type
        if t == Parameter.Type.DOUBLE_ARRAY:
            vals = list(value)
            if self.length is not None and len(vals) != self.length:
                return f'expected {self.length} values, got {len(vals)}'
        elif t in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
            vals = [value]
        else:
            vals = []
        for v in vals:
            if not math.isfinite(v):
                return f'non-finite value {v}'
            if self.positive and not v > 0:
                return f'must be > 0 (got {v})'
            if self.range is not None and not self.range[0] <= v <= self.range[1]:
                return f'{v} outside [{self.range[0]}, {self.range[1]}]'
        if self.choices is not None and value not in self.choices:
            return f'{value!r} is not one of {list(self.choices)}'
        if self.check is not None:
            return self.check(value)
        return None


class Params:
    """Attribute bag of current parameter values (``p.kp``); arrays as tuples."""

    def __init__(self, values: Mapping[str, Any]):
        self.__dict__.update(values)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _plain(value):
    return tuple(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') else value


def declare_parameters(node: Node, specs: Sequence[ParamSpec],
                       cross_check: Callable[[dict], str | None] | None = None,
                       on_change: Callable[[Params, set], None] | None = None,
                       bag: Params | None = None,
                       resolve: Callable[[ParamSpec, dict], ParamSpec] | None = None) -> Params:
    """Declare ``specs`` on ``node`` and return their :class:`Params`.

    Every later set is validated per parameter (:meth:`ParamSpec.validate`)
    and, with the others' current values, by ``cross_check(values) ->
    reason | None``; refused sets answer ``successful=False`` with the
    reason.  ``on_change(params, names)`` runs after an accepted set.
    ``bag``: an existing Params to add the values to (declaring in stages).
    ``resolve(spec, values)``: evaluates a callable default just before the
    spec is declared, with the values declared so far (bag's and this call's).
    Raises :class:`ParameterError` when an override is refused at start-up.
    """
    by_name = {s.name: s for s in specs}
    values = {}
    declaring = [True]
    bag = Params({}) if bag is None else bag

    def on_set(params: list) -> SetParametersResult:
        proposal = dict(values)
        for prm in params:
            spec = by_name.get(prm.name)
            if spec is None:
                continue            # use_sim_time and friends: rclpy's business
            if prm.type_ != spec.type:
                hint = ' (write doubles with a dot, e.g. 1.0)' if spec.type in (
                    Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY) else ''
                return SetParametersResult(successful=False, reason=(
                    f'{prm.name}: expected {spec.type.name}, got {prm.type_.name}{hint}'))
            reason = spec.validate(prm.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=f'{prm.name}: {reason}')
            proposal[prm.name] = _plain(prm.value)
        if cross_check is not None and not declaring[0]:
            reason = cross_check({**bag.as_dict(), **proposal})
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def post_set(params: list) -> None:
        changed = set()
        for prm in params:
            if prm.name in by_name:
                values[prm.name] = _plain(prm.value)
                changed.add(prm.name)
        if changed and not declaring[0]:
            bag.__dict__.update({k: values[k] for k in changed})
            if on_change is not None:
                on_change(bag, changed)

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    for spec in specs:
        if resolve is not None:
            spec = resolve(spec, {**bag.as_dict(), **values})
            by_name[spec.name] = spec
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        try:
            p = node.declare_parameter(spec.name, default, spec.descriptor())
        except InvalidParameterTypeException as e:
            hint = ' (write doubles with a dot, e.g. 1.0)' if spec.type in (
                Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY) else ''
            raise ParameterError(spec.name, f'{e}{hint}') from None
        except InvalidParameterValueException as e:
            raise ParameterError(spec.name, str(e)) from None
        values[spec.name] = _plain(p.value)
    declaring[0] = False
    bag.__dict__.update(values)
    if cross_check is not None:
        reason = cross_check(bag.as_dict())
        if reason is not None:
            raise ParameterError('<combination>', reason)
    return bag


def machine_file_spec() -> ParamSpec:
    """``machine_file``: the one machine description every node loads."""
    return ParamSpec('machine_file', default_machine_file(),
                     'machine description YAML (geometry, masses, drives, motors, limits); '
                     'default: the installed share/hexapod_control/config/hexapod.yaml',
                     read_only=True)


def friction_report(model, used: bool, param: str, verb: str) -> str:
    """Which joint friction a node uses, for its start-up log (/diagnostics
    carries ``friction``: used).  ``param``: the node's switch, ``verb``:
    simulated / compensated."""
    mu = float(model.friction.coefficient)
    if used:
        return f'joint friction {verb} (μ = {mu:g}, {param}: true)'
    if mu > 0:
        return f'joint friction not {verb} ({param}: false; the machine file has μ = {mu:g})'
    return 'no joint friction (the machine file has μ = 0)'


def parse_cpu_list(text: str) -> set[int]:
    """CPUs of a Linux cpu list ('1', '0-1', '0,2-3'; '' = none) as a set;
    ValueError with the reason when malformed."""
    cpus: set[int] = set()
    for part in filter(None, (p.strip() for p in str(text).split(','))):
        lo, _, hi = part.partition('-')
        a, b = int(lo), int(hi) if hi else int(lo)
        if a < 0 or b < a:
            raise ValueError(f'bad CPU range {part!r}')
        cpus.update(range(a, b + 1))
    return cpus


def _check_cpu_list(value) -> str | None:
    try:
        cpus = parse_cpu_list(value)
    except ValueError as e:
        return f'{value!r} is not a CPU list like "1", "0-1" or "0,2" ({e})'
    import os
    have = os.cpu_count() or 1
    if cpus and max(cpus) >= have:
        return f'CPU {max(cpus)} does not exist (this machine has {have})'
    return None


COMMON_PARAMS = (
    ParamSpec('diagnostics_period', 0.5, 'period of the /diagnostics report (wall clock)', 's',
              range=(0.01, 60.0)),
    ParamSpec('log_throttle', 2.0, 'shortest interval between two log lines of the same error '
              '(the count of suppressed ones is logged with the next)', 's', range=(0.0, 3600.0)),
    ParamSpec('realtime_priority', 0, 'SCHED_FIFO priority of every thread of the node, set when '
              'it starts spinning (1-99; 0: normal scheduling).  Needs CAP_SYS_NICE or an rtprio '
              'limit (ulimit -r); when refused the node runs normally and WARNs on /diagnostics',
              range=(0, 99), read_only=True),
    ParamSpec('cpu_affinity', '', 'CPUs every thread of the node runs on, a Linux CPU list such '
              'as "1", "0-1" or "0,2", set when it starts spinning (empty: any CPU).  With '
              'realtime_priority: the benchmark pins plant and fk to one core, ik and '
              'feedforward to the other (less migration, warm caches).  A '
              'string: in a params file cpu_affinity: "1", on the command line '
              '-p "cpu_affinity:=\'1\'"',
              check=_check_cpu_list, read_only=True),
)


# the stamp window of the nodes with stamped inputs (conversions.StampGuard)
STAMP_PARAMS = (
    ParamSpec('max_stamp_lead', cv.STAMP_LEAD, 'stamp window: an input stamped more than this '
              'ahead of the node\'s clock is refused (STAMP_AHEAD) and advances nothing, so '
              'one message stamped in the future cannot make the genuine stream "backwards"',
              's', range=(1e-3, 1e9), read_only=True),
    ParamSpec('max_stamp_age', cv.STAMP_AGE, 'stamp window: an input stamped more than this '
              'behind the node\'s clock is refused as stale (STAMP_STALE)', 's',
              range=(1e-3, 1e9), read_only=True),
)


def _each_thread(apply, refused: str) -> str | None:
    """``apply(tid)`` for every thread of this process (Linux; threads created
    later inherit what their creator has).  None on success, else ``refused``
    with the OS's reason."""
    import os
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
    import os
    return _each_thread(lambda tid: os.sched_setaffinity(tid, cpus),
                        f'CPU affinity {sorted(cpus)} refused ({{}}); running on every CPU')


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO ``priority`` for every thread of this process.  None on
    success, else the reason.  0 restores normal scheduling (SCHED_OTHER)."""
    import os
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    return _each_thread(lambda tid: os.sched_setscheduler(tid, policy, os.sched_param(priority)),
                        f'SCHED_FIFO {priority} refused ({{}}); running with normal scheduling')


# ------------------------------------------------------------- helpers ----

class ThrottledLog:
    """At most one log line per key per ``period`` seconds (steady clock); the
    next line says how many were suppressed.

    rclpy binds a severity to each call site of a logger (a second severity
    from the same line raises ``ValueError: Logger severity cannot be changed
    between calls``): every severity is emitted from its own line
    (``_EMIT``), whatever method or ``__call__`` level asked for it."""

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
        fatal) unless ``key`` logged less than ``period`` s ago; True if logged."""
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


class RawInput:
    """Parser of a raw subscription's message (serialized bytes) into
    ``(stamp_ns, values)``.

    The servo-rate streams between the nodes carry the canonical layout of
    :mod:`hexapod_control.cdr`'s writers: ``reader`` (a cdr.LayoutReader)
    parses those by their offsets, without building rclpy's message objects
    and converting them.  Anything else — another publisher's
    serializer, a wrong name, length, frame or a non-finite value — goes the
    general way: rclpy's deserializer and ``convert(msg) -> values``, the
    validating conversion, so every refusal keeps its code and reason.
    ``fields``: the reader's arrays, in the order ``convert`` returns them.
    ``bounds``: field name -> plausibility Box, checked on the offset path
    for every array of the layout (also one not returned, such as an effort
    nobody reads); ``convert`` must check the same boxes (the constructors
    :meth:`joint_state`, :meth:`trajectory`, :meth:`float_array` pass one
    mapping to both).  A message too short to hold a header, or one rclpy
    cannot deserialize, is refused as ``BAD_MESSAGE`` naming the expected
    type."""

    __slots__ = ('reader', 'msg_type', 'convert', 'fields', 'stamped', 'checks')

    def __init__(self, reader, msg_type, convert: Callable, fields: Sequence[str],
                 stamped: bool = True, bounds: Mapping | None = None):
        self.reader = reader
        self.msg_type = msg_type
        self.convert = convert
        self.fields = tuple(fields)
        self.stamped = stamped
        self.checks = tuple((name, box) for name, box in (bounds or {}).items()
                            if box is not None and name in {a[0] for a in reader.arrays})

    @classmethod
    def joint_state(cls, names: Sequence[str], msg_type, bounds: Mapping | None = None):
        """strut_feedback: (stamp, (position, velocity)); effort checked when present."""
        from .. import cdr
        return cls(cdr.JointStateWriter(names).reader(), msg_type,
                   lambda m: cv.joint_state_from_msg(m, names, velocity=True, bounds=bounds)[:2],
                   ('position', 'velocity'), bounds=bounds)

    @classmethod
    def trajectory(cls, names: Sequence[str], frame_id: str, msg_type, bounds: Mapping | None = None):
        """A one-point JointTrajectory: (stamp, (positions, velocities, accelerations))."""
        from .. import cdr
        return cls(cdr.TrajectoryWriter(names, frame_id).reader(), msg_type,
                   lambda m: cv.trajectory_from_msg(m, names, frame_id, bounds=bounds),
                   ('positions', 'velocities', 'accelerations'), bounds=bounds)

    @classmethod
    def float_array(cls, n: int, msg_type, bounds: Mapping | None = None):
        """motor_voltages: (None, (data,))."""
        from .. import cdr
        return cls(cdr.Float64ArrayWriter(n).reader(), msg_type,
                   lambda m: (cv.float_array_from_msg(m, n, bounds=bounds),), ('data',),
                   stamped=False, bounds=bounds)

    def __call__(self, raw):
        r = self.reader.read(raw)
        if r is not None:
            stamp, arrays = r
            for name, box in self.checks:
                cv.check_box(arrays[name], box, name)
            return stamp, tuple(arrays[f] for f in self.fields)
        from rclpy.serialization import deserialize_message
        what = f'{len(raw)} bytes as {self.msg_type.__name__}'
        if self.stamped and len(raw) < 12:
            # encapsulation + the header stamp: rclpy would take a few bytes for a message
            raise cv.InputError(cv.BAD_MESSAGE, f'cannot deserialize {what}: too short for a header')
        try:
            msg = deserialize_message(raw, self.msg_type)
        except Exception as e:  # noqa: BLE001 - bytes from the wire
            # (rmw's own text can be a stale error of another type: ours names this one)
            raise cv.InputError(cv.BAD_MESSAGE, f'cannot deserialize {what} '
                                                f'({type(e).__name__})') from None
        return (cv.header_stamp_ns(msg) if self.stamped else None), self.convert(msg)


class GcPauses:
    """Collections of Python's cyclic garbage collector in this process and the
    longest pause [s] (``gc.callbacks``; costs nothing between collections).
    :func:`run` freezes the start-up heap (``gc.freeze``), so in the loop a
    collection scans only what the loop allocated; these counters on
    /diagnostics show whether that holds."""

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
        walk over the frozen objects, too slow for every report."""
        self.count, self.longest = 0, 0.0
        self.frozen = gc.get_freeze_count()

    def values(self) -> dict:
        return {'gc_collections': self.count, 'gc_longest_pause_ms': round(1e3 * self.longest, 3),
                'gc_frozen_objects': self.frozen}

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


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

    def __init__(self, node: 'HexapodNode', status_fn, period: float, hardware_id: str,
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
        if time.monotonic() - self._last_pub_t > 0.1:
            self.publish()

    def on_timer(self) -> None:
        """The report period: published now, or right after the next servo
        cycle while the node's cycles run (one within the last 0.1 s)."""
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


# ---------------------------------------------------------------- node ----

def clock_refusal(msg) -> str | None:
    """None if the rosgraph_msgs/Clock ``msg`` is a time (sec >= 0, 0 <= nanosec
    < 1e9), else the reason it is not."""
    t = msg.clock
    if t.sec < 0 or t.nanosec >= 1_000_000_000:
        return f'/clock sec {t.sec}, nanosec {t.nanosec} is not a time (sec >= 0, nanosec < 1e9)'
    return None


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


# ---------------------------------------------------------------- main ----

MAX_EXECUTOR_ERRORS = 100     # executor failures within EXECUTOR_ERROR_WINDOW that end a node
EXECUTOR_ERROR_WINDOW = 10.0  # s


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


def run(node_factory: Callable[[], Node], args: Sequence[str] | None = None,
        spin_timeout: float = 0.2) -> int:
    """init → node → EventsExecutor loop → clean shutdown; returns the exit status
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
    come within EXECUTOR_ERROR_WINDOW s (a FATAL line, status 1)."""
    from collections import deque

    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    stop = StopSignals().install()
    rclpy.init(args=sys.argv if args is None else list(args),
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    status = 0
    try:
        try:
            node = node_factory()
        except (ParameterError, ContractError) as e:
            rclpy.logging.get_logger(getattr(node_factory, 'NODE_NAME', 'hexapod_control')).fatal(
                f'refusing to start: {e}')
            return 2
        except ExternalShutdownException:
            return 0
        except Exception:
            if not rclpy.ok():          # shut down from elsewhere while starting
                return 0
            raise
        executor = EventsExecutor()
        executor.add_node(node)
        if hasattr(node, 'apply_scheduling'):
            node.apply_scheduling()
        # everything built so far (modules, rclpy, the model, the node) lives as
        # long as the process: out of the collector's sight, a collection scans
        # only what the loop itself allocates (a full collection of the start-up
        # objects would be a pause of many servo periods)
        gc.collect()
        gc.freeze()
        if hasattr(node, 'gc_pauses'):
            node.gc_pauses.reset()          # count the loop's collections, not that one
        done = Future()

        def complete():                     # a task: runs in the executor, between callbacks
            if not done.done():
                done.set_result(stop.signum)

        def on_stop():                      # in the signal handler: set a flag, queue the task
            node.stopping = True
            executor.create_task(complete)

        stop.on_stop = on_stop
        if stop.requested:                  # a signal while the node was being built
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
                if hasattr(node, 'fault'):
                    node.fault('executor', e)
                if len(failures) > MAX_EXECUTOR_ERRORS:
                    node.get_logger().fatal(
                        f'giving up: {len(failures)} executor failures within '
                        f'{EXECUTOR_ERROR_WINDOW:g} s, the last {type(e).__name__}: {e}')
                    status = 1
                    break
        if stop.requested:
            node.get_logger().info(f'stopping ({stop.name})')
    finally:
        stop.on_stop = None
        if executor is not None:
            if node is not None:
                executor.remove_node(node)
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return status
