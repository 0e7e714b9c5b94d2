"""Node parameters, declared once: :class:`ParamSpec` entries (name, default,
description, unit, range, read-only, array length, choices, extra check).

:func:`declare_parameters` declares them with descriptors, validates every
later change in an on-set callback that answers
``SetParametersResult(successful=False, reason=...)``, and keeps a
:class:`Params` bag of the current values for the hot path.  A bad value at
start-up (params file or ``-p``) raises :class:`ParameterError`: the node
logs the reason and exits with status 2.  ``COMMON_PARAMS`` every node has,
``STAMP_PARAMS`` the nodes with stamped inputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Sequence

from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from .. import conversions as cv
from ..model import default_machine_file
from ..process import check_cpu_list

__all__ = ['ParameterError', 'ParamSpec', 'Params', 'declare_parameters', 'machine_file_spec',
           'COMMON_PARAMS', 'STAMP_PARAMS']

_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
          str: Parameter.Type.STRING}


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
              check=check_cpu_list, read_only=True),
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

