"""The graph of sim.launch.py / controller.launch.py / bringup (tools/graph.py),
without processes: nodes, params files, per-mode parameters, friction on both
sides or neither, argument checks, and the launch files built from it.
"""
import importlib.util
import itertools
from pathlib import Path
import subprocess
import sys

import pytest
import yaml

from hexapod_control.tools import bringup, composed, graph

ROOT = Path(__file__).resolve().parents[2]
MACHINE = str(ROOT / 'config' / 'hexapod.yaml')


def _by_exe(specs):
    return {s.executable: s for s in specs}


def test_default_graph_is_the_four_nodes_in_real_time_with_their_params_files():
    specs = graph.nodes()
    assert [s.executable for s in specs] == ['plant_node', 'ik_node', 'fk_node', 'feedforward_node']
    for s in specs:
        assert Path(s.params_file).is_file() and Path(s.params_file).name == f'{s.executable}.yaml'
        assert s.parameters['use_sim_time'] is False
        assert s.namespace == '' and '-r' not in s.ros_args()
        assert 'control_period' not in s.parameters and 'machine_file' not in s.parameters
    assert _by_exe(specs)['plant_node'].parameters['mode'] == 'realtime'


@pytest.mark.parametrize('mode, friction, plant', list(itertools.product(
    graph.MODES, ['true', 'false', 'True', True, False], [True, False])))
def test_every_combination_compensates_what_the_plant_simulates(mode, friction, plant):
    specs = _by_exe(graph.nodes(mode=mode, friction=friction, plant=plant))
    want = str(friction).lower() == 'true'
    assert specs['feedforward_node'].parameters['enable_friction'] is want
    if plant:
        assert specs['plant_node'].parameters['friction'] is want
        assert specs['plant_node'].parameters['mode'] == mode
        assert specs['plant_node'].parameters['use_sim_time'] is False     # it makes /clock
    else:
        assert 'plant_node' not in specs and len(specs) == 3
    for exe in ('ik_node', 'fk_node', 'feedforward_node'):
        assert specs[exe].parameters['use_sim_time'] is (mode == 'lockstep')


@pytest.mark.parametrize('mode, plant, start_from', [
    ('realtime', True, 'estimate'), ('realtime', False, 'estimate'),
    ('lockstep', True, 'start_pose'), ('lockstep', False, 'estimate')])
def test_ik_node_starts_where_the_machine_stands_except_in_the_lockstep_simulation(
        mode, plant, start_from):
    """Real time and the controller graph: ik_node waits for the measured pose;
    the lockstep simulation starts at start_pose, where its plant starts
    (the plant's initial_pose and ik_node's start_pose both default to home).
    """
    specs = _by_exe(graph.nodes(mode=mode, plant=plant))
    assert specs['ik_node'].parameters['start_from'] == start_from
    assert f'start_from:={start_from}' in specs['ik_node'].ros_args()
    assert all('start_from' not in s.parameters for e, s in specs.items() if e != 'ik_node')


def test_shipped_params_files_and_node_defaults_agree_on_friction():
    """ros2 run of the nodes with or without their params files: the controller
    compensates exactly the friction the plant simulates.
    """
    from hexapod_control.nodes.feedforward_node import FeedforwardNode
    from hexapod_control.nodes.plant_node import PlantNode

    def from_file(exe, key):
        with open(ROOT / 'config' / f'{exe}.yaml') as f:
            return yaml.safe_load(f)['/**']['ros__parameters'][key]

    def default(cls, key):
        return next(p.default for p in cls.PARAMS if p.name == key)
    assert from_file('plant_node', 'friction') == from_file('feedforward_node', 'enable_friction')
    assert default(PlantNode, 'friction') == default(FeedforwardNode, 'enable_friction')


def test_rate_sets_the_control_period_of_the_servo_nodes():
    specs = _by_exe(graph.nodes(rate='500'))
    for exe in ('plant_node', 'ik_node', 'feedforward_node'):
        assert specs[exe].parameters['control_period'] == pytest.approx(0.002, rel=1e-12)
        assert f'control_period:={0.002!r}' in specs[exe].ros_args()
    assert 'control_period' not in specs['fk_node'].parameters
    assert _by_exe(graph.nodes(rate=250))['ik_node'].parameters['control_period'] == pytest.approx(0.004)


@pytest.mark.parametrize('kwargs, match', [
    ({'rate': '300'}, 'divided by a whole number'),
    ({'rate': '2000'}, 'divided by a whole number'),
    ({'rate': 'fast'}, 'number in Hz'),
    ({'rate': '-1000'}, 'positive'),
    ({'rate': 'nan'}, 'positive'),
    ({'mode': 'turbo'}, 'mode must be one of'),
    ({'friction': 'maybe'}, 'true or false'),
    ({'machine_file': '/nonexistent/hexapod.yaml'}, 'does not exist'),
])
def test_bad_arguments_are_refused_with_a_reason(kwargs, match):
    with pytest.raises(graph.GraphError, match=match):
        graph.nodes(**kwargs)


def test_namespace_and_machine_file_reach_every_node():
    for s in graph.nodes(namespace='cell1', machine_file=MACHINE):
        assert s.namespace == '/cell1'
        args = s.ros_args()
        assert args[args.index('-r') + 1] == '__ns:=/cell1'
        assert s.parameters['machine_file'] == MACHINE
    assert all(s.namespace == '' for s in graph.nodes(namespace='/'))


def test_friction_summary_names_both_sides():
    off = graph.friction_summary(graph.nodes())
    assert 'plant_node simulates none' in off and 'feedforward_node compensates none' in off
    assert 'μ = 0.1' in off                                   # the machine file's
    on = graph.friction_summary(graph.nodes(friction='true'))
    assert 'plant_node simulates μ = 0.1' in on and 'feedforward_node compensates μ = 0.1' in on
    ctl = graph.friction_summary(graph.nodes(friction='true', plant=False))
    assert 'plant_node' not in ctl and 'compensates μ = 0.1' in ctl


def test_friction_report_of_the_nodes():
    from _helpers import make_model
    from hexapod_control.loader import load_model
    from hexapod_control.nodes.reporting import friction_report
    model = load_model()
    assert friction_report(model, True, 'friction', 'simulated') == \
        'joint friction simulated (μ = 0.1, friction: true)'
    text = friction_report(model, False, 'enable_friction', 'compensated')
    assert 'not compensated' in text and 'enable_friction: false' in text and 'μ = 0.1' in text
    assert 'no joint friction' in friction_report(make_model(friction={'coefficient': 0.0}), False,
                                                  'friction', 'simulated')


def test_graph_module_imports_neither_rclpy_nor_launch():
    code = ('import sys, hexapod_control.tools.graph; '
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'launch', 'launch_ros')); assert not bad, bad")
    r = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr


def test_bringup_options_are_the_launch_arguments():
    parser = bringup.make_parser()
    a = parser.parse_args([])
    assert {k: getattr(a, k) for k in graph.DEFAULTS} == graph.DEFAULTS
    a = parser.parse_args(['--mode', 'lockstep', '--namespace', '/c', '--machine-file', MACHINE,
                           '--rate', '500', '--friction'])
    assert (a.mode, a.namespace, a.machine_file, a.rate, a.friction) == (
        'lockstep', '/c', MACHINE, '500', 'true')
    assert parser.parse_args(['--friction', 'False']).friction == 'false'
    assert (a.composed, parser.parse_args(['--composed']).composed) == ('false', 'true')
    with pytest.raises(SystemExit):
        parser.parse_args(['--mode', 'turbo'])


def test_bringup_refuses_a_bad_rate(capsys):
    assert bringup.main(['--rate', '300']) == 2
    assert 'divided by a whole number' in capsys.readouterr().err


def _load_launch_file(name):
    for mod in ('launch', 'launch_ros'):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f'{mod} not installed (scripts/test.sh installs it from ../shared/tools '
                        'where that exists)')
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'), ROOT / 'launch' / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


@pytest.mark.parametrize('name, plant', [('sim.launch.py', True), ('controller.launch.py', False)])
def test_launch_files_start_the_graph_of_graph_py(name, plant):
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch_ros.actions import Node
    ld = _load_launch_file(name)
    declared = [e for e in ld.entities if isinstance(e, DeclareLaunchArgument)]
    assert [(d.name, d.default_value[0].perform(LaunchContext())) for d in declared] == [
        (a.name, a.default) for a in graph.ARGUMENTS + (graph.COMPOSED,)]
    context = LaunchContext()
    context.launch_configurations.update({'mode': 'lockstep', 'namespace': 'c1', 'machine_file': '',
                                          'rate': '500', 'friction': 'true', 'composed': 'false'})
    opaque = next(e for e in ld.entities if isinstance(e, OpaqueFunction))
    nodes = [a for a in opaque.execute(context) if isinstance(a, Node)]
    want = graph.nodes('lockstep', 'c1', '', '500', 'true', plant=plant)
    assert [n.node_executable for n in nodes] == [s.executable for s in want]
    assert all(n.node_package == 'hexapod_control' for n in nodes)


@pytest.mark.parametrize('name, plant', [('sim.launch.py', True), ('controller.launch.py', False)])
def test_launch_composed_starts_one_composed_process_with_the_same_arguments(name, plant):
    """composed:=true: one process, the composed executable, given the launch
    arguments as its options; those parse back to the same values and graph.
    """
    from launch import LaunchContext
    from launch.actions import OpaqueFunction
    from launch_ros.actions import Node
    ld = _load_launch_file(name)
    values = {'mode': 'lockstep', 'namespace': 'c1', 'machine_file': MACHINE, 'rate': '500',
              'friction': 'true'}
    context = LaunchContext()
    context.launch_configurations.update({**values, 'composed': 'true'})
    opaque = next(e for e in ld.entities if isinstance(e, OpaqueFunction))
    nodes = [a for a in opaque.execute(context) if isinstance(a, Node)]
    assert [n.node_executable for n in nodes] == ['composed']
    words = [''.join(sub.perform(context) for sub in part) for part in nodes[0].cmd[1:]]
    opts = graph.options(values) + ([] if plant else ['--controller'])
    assert words[:len(opts)] == opts, words
    a = composed.make_parser().parse_args(opts)
    assert {k: getattr(a, k) for k in values} == values and a.controller is (not plant)


def test_composed_refuses_a_bad_option_or_graph(capsys):
    assert composed.main(['composed', '--rate', '300']) == 2
    assert 'divided by a whole number' in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        composed.main(['composed', '--mode', 'turbo'])
    assert e.value.code == 2


def test_options_leave_out_empty_values_and_keep_the_order_of_arguments():
    assert graph.options(dict(graph.DEFAULTS)) == ['--mode', 'realtime', '--friction', 'false']
    assert graph.options({'rate': '250', 'mode': 'lockstep'}) == [
        '--mode', 'lockstep', '--rate', '250', '--friction', 'false']


def test_composed_node_sections_give_each_node_its_own_arguments():
    words = ['--node', 'plant_node', '--ros-args', '-p', 'mode:=lockstep', '--',
             '--node', 'ik_node', '--ros-args', '-r', '/clock:=demo/clock', '--']
    assert composed.split_nodes(words) == [('plant_node', ['-p', 'mode:=lockstep']),
                                           ('ik_node', ['-r', '/clock:=demo/clock'])]
    for bad, match in ((['--node', 'nobody'], 'expected --node'),
                       (['-p', 'x:=1'], 'expected --node'),
                       (['--node', 'fk_node', '--node', 'fk_node'], 'twice')):
        with pytest.raises(ValueError, match=match):
            composed.split_nodes(bad)
    assert composed.main(['composed', '--node', 'nobody']) == 2
