"""The node plumbing in one import, for the nodes and for anyone writing one.

Each concern lives in its own module; this one only re-exports them:

- :mod:`.params` — ``ParamSpec``, ``declare_parameters``, the common and
  stamp-window parameters;
- :mod:`.reporting` — ``/diagnostics`` (``Diagnostics``), ``ThrottledLog``,
  the status levels;
- :mod:`.inputs` — ``RawInput`` (servo-rate messages parsed by offset),
  ``clock_refusal``;
- :mod:`.base` — ``HexapodNode``, the base class of every node;
- :mod:`.runner` — ``run``, every node's ``main``;
- the core's :mod:`hexapod_control.process` (stop signals, scheduling, GC
  pauses) and :mod:`hexapod_control.timing` (watchdogs, late ticks, window
  statistics), which need no rclpy.
"""
from ..process import (GcPauses, StopSignals, parse_cpu_list, set_cpu_affinity,
                       set_realtime_priority)
from ..timing import LateTicks, Watchdog, WindowSamples, WindowStats
from .base import HexapodNode
from .inputs import BAD_CLOCK, CLOCK_MAX_STEP, RawInput, clock_refusal
from .params import (COMMON_PARAMS, STAMP_PARAMS, ParameterError, Params, ParamSpec,
                     declare_parameters, machine_file_spec)
from .reporting import (ERROR, INTERNAL_ERROR, OK, STALE, WARN, Diagnostics, ThrottledLog,
                        friction_report)
from .runner import EXECUTOR_ERROR_WINDOW, MAX_EXECUTOR_ERRORS, run

__all__ = [
    'OK', 'WARN', 'ERROR', 'STALE', 'ParamSpec', 'Params', 'ParameterError',
    'declare_parameters', 'machine_file_spec', 'COMMON_PARAMS', 'HexapodNode', 'Diagnostics',
    'ThrottledLog', 'Watchdog', 'LateTicks', 'GcPauses', 'RawInput', 'WindowSamples',
    'WindowStats', 'STAMP_PARAMS', 'run', 'StopSignals', 'INTERNAL_ERROR', 'BAD_CLOCK',
    'CLOCK_MAX_STEP', 'clock_refusal', 'friction_report', 'set_realtime_priority',
    'set_cpu_affinity', 'parse_cpu_list', 'MAX_EXECUTOR_ERRORS', 'EXECUTOR_ERROR_WINDOW',
]
