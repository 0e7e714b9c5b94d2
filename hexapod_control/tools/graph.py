"""The node graph of the simulated machine: the one description that
``launch/sim.launch.py``, ``launch/controller.launch.py`` and ``bringup``
start.

Which nodes run, each with its shipped params file (``config/<node>.yaml``)
and the parameters the arguments set on top of it:

* ``mode`` — ``realtime`` (default: plant_node on a wall-clock timer, every
  node on the system clock) or ``lockstep`` (plant_node ``mode: lockstep``
  advances one control period per voltage command and publishes /clock; the
  other nodes ``use_sim_time: true``), as tools/demo.py starts its graph;
* ``namespace`` — every node in it ('' : the root namespace; /diagnostics and
  /clock stay absolute);
* ``machine_file`` — ``machine_file`` of every node ('' : the installed
  config/hexapod.yaml);
* ``rate`` — servo rate [Hz]: ``control_period = 1 / rate`` of plant_node,
  ik_node and feedforward_node ('' : the params files' 1 ms).  The plant
  integrates in whole ``integration_step`` s (its params file: 1 ms), so the
  rate is 1000 Hz divided by a whole number;
* where ik_node starts (``start_from``): at the machine's measured pose
  (``estimate``: it waits for fk_node's first acceptable pose_estimate) in
  real time and in the controller graph (the machine is wherever it stands);
  at ``start_pose`` in the lockstep simulation, whose plant starts at the
  same home pose (deterministic, no wait);
* ``friction`` — joint friction of the machine file (friction.coefficient):
  simulated by plant_node (``friction``) and compensated by feedforward_node
  (``enable_friction``), always both or neither — the controller compensates
  what the simulated machine has.  Default false (the shipped params files
  agree: friction costs ~10x per plant step).

``nodes(**arguments)`` gives the ``NodeSpec`` list; ``ARGUMENTS`` the
arguments with their defaults and descriptions (launch arguments and
bringup options alike).  The launch files call ``launch_description()``.
This module imports neither rclpy nor launch at module level.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from typing import Dict, List, Optional, Tuple

import yaml

from ..loader import load_model
from ..model import share_file

__all__ = ['PKG', 'SIM_NODES', 'CONTROLLER_NODES', 'MODES', 'Argument', 'ARGUMENTS', 'NodeSpec',
           'GraphError', 'format_param', 'parse_bool', 'nodes', 'params_file', 'friction_summary',
           'launch_description', 'COMPOSED', 'add_arguments', 'options', 'values_of']

PKG = 'hexapod_control'
SIM_NODES = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node')
CONTROLLER_NODES = ('ik_node', 'fk_node', 'feedforward_node')     # a real machine's drives replace the plant
MODES = ('realtime', 'lockstep')
SERVO_NODES = ('plant_node', 'ik_node', 'feedforward_node')       # those with control_period


class GraphError(ValueError):
    """An argument the graph cannot be started with (the message says why)."""


@dataclass(frozen=True)
class Argument:
    """A launch argument (``name:=value``) / bringup option (``--name value``)."""

    name: str
    default: str
    description: str
    choices: Optional[Tuple[str, ...]] = None

    @property
    def option(self) -> str:
        return '--' + self.name.replace('_', '-')


ARGUMENTS = (
    Argument('mode', 'realtime', 'realtime: the plant on a wall-clock timer; lockstep: the plant '
             'advances one control period per voltage command and publishes /clock, the other '
             'nodes use_sim_time (deterministic)', MODES),
    Argument('namespace', '', 'ROS namespace of every node (empty: the root namespace)'),
    Argument('machine_file', '', 'machine file of every node (empty: the installed '
             'config/hexapod.yaml)'),
    Argument('rate', '', 'servo rate in Hz, control_period = 1/rate of plant_node, ik_node and '
             'feedforward_node; 1000 Hz divided by a whole number (empty: the params files, '
             '1000 Hz)'),
    Argument('friction', 'false', 'joint friction of the machine file, simulated by plant_node '
             'AND compensated by feedforward_node (true), or neither (false)',
             ('true', 'false')),
)
DEFAULTS = {a.name: a.default for a in ARGUMENTS}
# how the graph runs, not what it is: sim.launch.py, controller.launch.py and
# bringup take it; the ``composed`` executable is the composed graph itself
COMPOSED = Argument('composed', 'false', 'the nodes in one process (the composed executable: '
                    'one executor, the same topics, parameters and params files) instead of '
                    'one process each', ('true', 'false'))


def add_arguments(parser, composed: bool = False) -> None:
    """The ARGUMENTS (and ``composed``: COMPOSED) as ``--name value`` options
    of an argparse parser; ``--friction`` alone means true, ``--composed``
    alone too.
    """
    for a in ARGUMENTS + ((COMPOSED,) if composed else ()):
        kw = {'choices': list(a.choices)} if a.choices else {}
        if a.name in ('friction', 'composed'):
            kw.update(nargs='?', const='true', type=str.lower)
        parser.add_argument(a.option, dest=a.name, default=a.default,
                            help=f'{a.description} (default: {a.default or "empty"})', **kw)


def values_of(parsed) -> Dict[str, str]:
    """The ARGUMENTS values of an add_arguments parser's result (name -> text):
    ``nodes(**values_of(args))``, ``options(values_of(args))``.
    """
    return {a.name: getattr(parsed, a.name) for a in ARGUMENTS}


def options(values: Dict[str, str]) -> List[str]:
    """ARGUMENTS values (name -> text, as launch arguments) as the options of
    add_arguments' parser (``--mode lockstep --rate 500``; empty ones left out):
    how sim.launch.py and bringup start the ``composed`` executable.
    """
    out: List[str] = []
    for a in ARGUMENTS:
        v = values.get(a.name, a.default)
        if v != '':
            out += [a.option, str(v)]
    return out


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: ``ros2 run hexapod_control <executable> --ros-args
    --params-file <params_file> -p k:=v ... -r __ns:=<namespace>``.
    """

    executable: str
    params_file: str
    parameters: Dict[str, object] = field(default_factory=dict)
    namespace: str = ''

    def ros_args(self) -> List[str]:
        """The ``--ros-args`` part of the command line (without '--ros-args')."""
        args = ['--params-file', self.params_file]
        for k, v in self.parameters.items():
            args += ['-p', f'{k}:={format_param(v)}']
        if self.namespace:
            args += ['-r', f'__ns:={self.namespace}']
        return args


def format_param(v) -> str:
    """A parameter value as ``-p name:=<value>`` takes it (doubles with a dot)."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(format_param(float(x) if isinstance(x, int) else x) for x in v) + ']'
    return str(v)


def parse_bool(value, name: str = 'friction') -> bool:
    """'true'/'false' (any case, or a bool) -> bool; anything else: GraphError."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ('true', '1', 'yes', 'on'):
        return True
    if text in ('false', '0', 'no', 'off', ''):
        return False
    raise GraphError(f'{name} must be true or false, not {value!r}')


def params_file(executable: str) -> str:
    """The shipped params file of a node (installed share/, else the source tree's)."""
    return share_file('config', f'{executable}.yaml')


def _file_param(executable: str, name: str):
    with open(params_file(executable), encoding='utf-8') as f:
        return yaml.safe_load(f)['/**']['ros__parameters'][name]


def _namespace(ns: str) -> str:
    ns = (ns or '').strip()
    if not ns or ns == '/':
        return ''
    return ns if ns.startswith('/') else '/' + ns


def _control_period(rate) -> Optional[float]:
    """Rate [Hz] (str or number, '' = the params files) -> control_period [s] or None."""
    if rate is None or str(rate).strip() == '':
        return None
    try:
        hz = float(rate)
    except ValueError:
        raise GraphError(f'rate must be a number in Hz, not {rate!r}') from None
    if not (math.isfinite(hz) and hz > 0):
        raise GraphError(f'rate must be a positive number of Hz, not {rate!r}')
    step = float(_file_param('plant_node', 'integration_step'))
    n = 1.0 / (hz * step)
    if round(n) < 1 or abs(n - round(n)) > 1e-9 * n:
        raise GraphError(f'rate must be {1.0 / step:g} Hz divided by a whole number (the plant '
                         f'integrates in steps of {step:g} s), not {rate!r}')
    return round(n) * step


def nodes(mode: str = 'realtime', namespace: str = '', machine_file: str = '', rate='',
          friction='false', plant: bool = True) -> List[NodeSpec]:
    """The graph for these arguments (see the module docstring): plant_node,
    ik_node, fk_node, feedforward_node (``plant=False``: the last three, the
    controller of controller.launch.py).  Raises GraphError for a bad argument.
    """
    if mode not in MODES:
        raise GraphError(f'mode must be one of {", ".join(MODES)}, not {mode!r}')
    on = parse_bool(friction)
    period = _control_period(rate)
    ns = _namespace(namespace)
    if machine_file:
        machine_file = os.path.abspath(os.path.expanduser(machine_file))
        if not os.path.isfile(machine_file):
            raise GraphError(f'machine_file {machine_file} does not exist')
    lockstep = mode == 'lockstep'
    out = []
    for exe in SIM_NODES if plant else CONTROLLER_NODES:
        p: Dict[str, object] = {}
        if machine_file:
            p['machine_file'] = machine_file
        if exe == 'plant_node':
            p.update(mode=mode, use_sim_time=False, friction=on)        # the clock's source
        else:
            p['use_sim_time'] = lockstep
        if exe == 'ik_node':
            # start where the machine stands; the lockstep simulation's plant starts
            # at ik_node's start_pose (both the home pose): from there
            p['start_from'] = 'start_pose' if (lockstep and plant) else 'estimate'
        if exe == 'feedforward_node':
            p['enable_friction'] = on                   # what the machine has: always with the plant's
        if period is not None and exe in SERVO_NODES:
            p['control_period'] = period
        out.append(NodeSpec(exe, params_file(exe), p, ns))
    return out


def friction_summary(specs: List[NodeSpec]) -> str:
    """One line: which joint friction each side of the graph uses."""
    by = {s.executable: s for s in specs}
    machine = next((s.parameters['machine_file'] for s in specs if 'machine_file' in s.parameters),
                   None)
    try:
        mu = load_model(machine).friction.coefficient
    except Exception as e:  # noqa: BLE001 - the nodes report a bad machine file themselves
        return f'friction: machine file unreadable ({e})'
    parts = []
    if 'plant_node' in by:
        on = by['plant_node'].parameters['friction'] and mu > 0
        parts.append(f'plant_node simulates {f"μ = {mu:g}" if on else "none"}')
    ff = by['feedforward_node'].parameters['enable_friction'] and mu > 0
    parts.append(f'feedforward_node compensates {f"μ = {mu:g}" if ff else "none"}')
    return (f'joint friction: {", ".join(parts)} (machine file μ = {mu:g}; '
            f'friction:={"true" if ff else "false"})')


def launch_description(plant: bool = True):
    """The LaunchDescription of sim.launch.py (``plant=True``) or
    controller.launch.py: the ARGUMENTS and ``composed`` as launch arguments,
    then the nodes, one process each or (``composed:=true``) all in the
    ``composed`` executable.
    """
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    def setup(context):
        values = {a.name: LaunchConfiguration(a.name).perform(context) for a in ARGUMENTS}
        try:
            specs = nodes(**values, plant=plant)
            composed = parse_bool(LaunchConfiguration(COMPOSED.name).perform(context), 'composed')
        except GraphError as e:
            raise RuntimeError(f'hexapod_control: {e}') from None
        actions = [LogInfo(msg=f'hexapod_control {values["mode"]} graph: '
                               f'{", ".join(s.executable for s in specs)}'
                               f'{" composed in one process" if composed else ""}; '
                               f'{friction_summary(specs)}')]
        if composed:
            actions.append(Node(package=PKG, executable='composed', output='screen',
                                arguments=options(values) + ([] if plant else ['--controller'])))
            return actions
        for s in specs:
            actions.append(Node(package=PKG, executable=s.executable, namespace=s.namespace or None,
                                parameters=[s.params_file, dict(s.parameters)], output='screen'))
        return actions

    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=a.default, description=a.description,
                                **({'choices': list(a.choices)} if a.choices else {}))
          for a in ARGUMENTS + (COMPOSED,)),
        OpaqueFunction(function=setup),
    ])
