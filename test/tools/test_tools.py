"""The operator tools: target, monitor, record.

Pure parts (units, quaternions, MCAP schemas) are tested in-process; the
tools themselves run as the installed console scripts (what ``ros2 run
hexapod_control <tool>`` executes) against a graph of the four installed
nodes, the plant in lockstep (scripts/test.sh isolates the ROS domain).
"""
import json
import math
import os
import subprocess

import numpy as np
import pytest

from hexapod_control.tools import target as target_tool
from hexapod_control.tools._mcap import message_definition, SEPARATOR
from ros_helpers import LIB, Probe, require_install

NODES = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node')


# ---------------------------------------------------------------- pure parts

@pytest.mark.parametrize('text, unit, expected', [
    ('400mm', 'm', 0.4), ('0.3m', 'mm', 0.3), ('300', 'mm', 0.3), ('-12.5', 'm', -12.5),
    ('2cm', 'm', 0.02), ('1e3mm', 'm', 1.0), ('.5', 'm', 0.5),
])
def test_parse_length(text, unit, expected):
    assert target_tool.parse_quantity(text, unit, target_tool._LENGTH) == pytest.approx(expected)


@pytest.mark.parametrize('text, unit, expected', [
    ('-90deg', 'rad', -math.pi / 2), ('-90', 'deg', -math.pi / 2), ('0.5rad', 'deg', 0.5),
    ('30°', 'rad', math.pi / 6),
])
def test_parse_angle(text, unit, expected):
    assert target_tool.parse_quantity(text, unit, target_tool._ANGLE) == pytest.approx(expected)


@pytest.mark.parametrize('text', ['abc', '3 furlongs', '1.2.3', 'nanmm', '5deg'])
def test_parse_refuses(text):
    with pytest.raises(ValueError):
        target_tool.parse_quantity(text, 'm', target_tool._LENGTH)


def test_build_target_units_and_orientation():
    from hexapod_control import kinematics as kin
    from hexapod_control.conversions import rotation_from_quaternion
    home = np.array([0.0, -math.pi / 2, 0.0])
    pos, quat, euler = target_tool.build_target(['400', '300', '0', 'mm'], home_orientation=home)
    np.testing.assert_allclose(pos, [0.4, 0.3, 0.0])
    np.testing.assert_allclose(euler, home)
    np.testing.assert_allclose(quat, [-math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-12)
    pos, quat, euler = target_tool.build_target(['0.1', '0.3', '0', '10', '-80', '5'])
    np.testing.assert_allclose(euler, np.radians([10, -80, 5]))
    np.testing.assert_allclose(rotation_from_quaternion(quat), kin.rotation_zxz(euler), atol=1e-12)
    # a quaternion within 1e-3 of unit norm is normalised
    _, quat, euler = target_tool.build_target(['0', '0.3', '0'], quat=[0, 0, 0, 1.0005])
    assert euler is None and np.linalg.norm(quat) == pytest.approx(1.0)


@pytest.mark.parametrize('values, kw', [
    (['1', '2'], {}),                                      # too few
    (['1', '2', '3', '4'], {}),                            # neither 3 nor 6
    (['1', '2', '3', '0', '0', '0'], {'quat': [0, 0, 0, 1]}),   # both orientations
    (['1', '2', '3'], {'quat': [0, 0, 0, 2]}),             # not a unit quaternion
])
def test_build_target_refuses(values, kw):
    with pytest.raises(ValueError):
        target_tool.build_target(values, home_orientation=[0, -1.5, 0], **kw)


def test_dry_run_tip_peaks_do_not_differentiate_across_a_tool_change():
    """run_program --dry-run's tip figures: the tip jumps 0.1 m at a tool change
    (the platform at rest); the finite differences stay within each tool.
    """
    from hexapod_control.tools.run_program import _tip_peaks
    T = 1e-3
    t = np.arange(0.0, 0.2, T)
    x = np.stack((0.05 * t, 0 * t, 0 * t), -1)            # 0.05 m/s along X
    tool = np.zeros((len(t), 3))
    tool[100:, 2] = -0.1
    x[100:, 2] += 0.1                                     # the new tool's tip is 0.1 m higher
    v, a, j = _tip_peaks(x, tool, T)
    assert v == pytest.approx(0.05, rel=1e-9)
    assert a < 1e-9 and j < 1e-6
    v1, a1, _ = _tip_peaks(x, np.zeros_like(tool), T)     # one tool: the jump is seen
    assert v1 > 10.0 and a1 > 1e3


def test_message_definitions_parse_in_rosbags():
    """Every contract type's ros2msg schema (root + nested, === separated) is
    accepted by an independent parser (rosbags).
    """
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg
    from hexapod_control.contract import load_contract
    for spec in load_contract().topics.values():
        text = message_definition(spec.type)
        parts = text.split(SEPARATOR + '\n')
        types = dict(get_types_from_msg(parts[0], spec.type))
        for part in parts[1:]:
            head, body = part.split('\n', 1)
            assert head.startswith('MSG: ')
            types.update(get_types_from_msg(body, head[5:]))
        store = get_typestore(Stores.EMPTY)
        store.register(types)              # raises on an unresolved nested type
        assert spec.type in store.fielddefs


# ------------------------------------------------------------------- graph

@pytest.fixture(scope='module')
def graph(module_launcher):
    """The four nodes, plant in lockstep, others on sim time; waits until the
    loop runs (a pose estimate arrives).
    """
    require_install(*NODES, 'target', 'monitor', 'record')
    procs = {'plant_node': module_launcher.start('plant_node', params={'mode': 'lockstep'})}
    for exe in NODES[1:]:
        procs[exe] = module_launcher.start(exe, params={'use_sim_time': True})
    probe = Probe('tools_probe')
    try:
        probe.wait_message('pose_estimate', timeout=60.0)
    except TimeoutError:
        logs = '\n'.join(f'--- {k}\n{p.output()[-2000:]}' for k, p in procs.items())
        pytest.fail(f'the graph did not come up:\n{logs}')
    finally:
        probe.close()
    return procs


def tool(exe, *args, timeout=120.0):
    """Run an installed tool; (returncode, stdout, stderr)."""
    r = subprocess.run([str(LIB / exe), *args], capture_output=True, text=True, timeout=timeout,
                       env=dict(os.environ))
    return r.returncode, r.stdout, r.stderr


def test_target_reachable_waits_until_done(graph):
    rc, out, err = tool('target', '50', '300', '20', 'mm', '--wait', '--timeout', '120')
    assert rc == 0, out + err
    assert 'X Y Z = 0.050000 0.300000 0.020000 m' in out
    assert 'done' in out
    # back home by name, angles in degrees as people type them
    rc, out, err = tool('target', '--pose', 'home', '--wait', '--timeout', '120')
    assert rc == 0, out + err
    assert 'φ θ ψ = 0.000 -90.000 0.000 deg' in out


@pytest.mark.parametrize('args, reason', [
    # 1.5 m away: beyond ik_node's step bound
    (['0', '-1.2', '0'], 'TARGET_STEP_TOO_LARGE'),
    # 51.6° tilt: within the step bounds, but the platform joints leave their cone
    (['0', '300', '0', '0', '-38.4', '0', 'mm'], 'PLATFORM_JOINT_ANGLE'),
])
def test_target_unreachable_prints_reason(graph, args, reason):
    rc, out, err = tool('target', *args, '--wait', '--timeout', '60')
    assert rc == 1, out + err
    assert 'REJECTED' in err and reason in err


def test_target_usage_and_no_subscriber(graph):
    rc, _out, err = tool('target', '1', '2', '3', 'furlong')
    assert rc == 2 and 'error' in err
    # another namespace has no ik_node: not rejected, but "nobody there" (exit 3)
    rc, _out, err = tool('target', '0', '0.3', '0', '--timeout', '3', '--ros-args',
                         '-r', '__ns:=/nowhere')
    assert rc == 3 and '/nowhere/pose_target' in err


def test_monitor_shows_the_machine(graph):
    rc, out, err = tool('monitor', '--duration', '4', '--rate', '2', '--plain', '--require-data')
    assert rc == 0, out + err
    last = out.split('--- frame')[-1]
    for label in ('estimate (fk)', 'setpoint (ik)', 'true (plant)', 'length [m]',
                  'feedforward [N]', 'gravity', 'voltage [V]', 'diagnostics:', 'motion:'):
        assert label in last, last
    est = next(line for line in last.splitlines() if 'estimate (fk)' in line)
    assert '—' not in est
    assert 'mm' in est and 'deg' in est
    diag = next(line for line in last.splitlines() if line.startswith('diagnostics:'))
    assert any(lv in diag for lv in ('OK', 'WARN', 'ERROR', 'STALE')), diag


def test_record_then_read_back(graph, tmp_path):
    from hexapod_control.tools._mcap import read_back
    mcap = tmp_path / 'rec.mcap'
    stats = tmp_path / 'stats.json'
    rc, out, err = tool('record', '-o', str(mcap), '--duration', '4', '--stats', str(stats),
                        '--ros-args', '-p', 'use_sim_time:=true')
    assert rc == 0, out + err
    counts = json.loads(stats.read_text())['counts']
    data = read_back(str(mcap))                       # rosbags AnyReader
    # every topic of the contract has a channel; counts agree with the recorder's
    for topic in ('/strut_feedback', '/plant/true_pose', '/clock', '/motor_voltages',
                  '/pose_estimate', '/setpoint/cartesian', '/feedforward/terms/gravity',
                  '/diagnostics', '/motion_status'):
        assert topic in counts
    for topic, (msgtype, msgs) in data.items():
        assert len(msgs) == counts[topic], topic

    # the lockstep loop publishes feedback, true pose and clock of every step
    # together.  The recorder's subscriptions match at slightly different
    # times, so compare the stamps where all three were being recorded: the
    # reliable true pose has every stamp the feedback has, the best-effort
    # /clock nearly every one
    def ns(t):
        return t.sec * 1_000_000_000 + t.nanosec
    fb_t = {ns(m.header.stamp) for m in data['/strut_feedback'][1]}
    tp_t = {ns(m.header.stamp) for m in data['/plant/true_pose'][1]}
    ck_t = {ns(m.clock) for m in data['/clock'][1]}
    lo, hi = max(min(fb_t), min(tp_t), min(ck_t)), min(max(fb_t), max(tp_t), max(ck_t))
    window = {t for t in fb_t if lo <= t <= hi}
    assert len(window) > 20
    assert window == {t for t in tp_t if lo <= t <= hi}
    assert len(window & ck_t) >= 0.95 * len(window)
    fb = data['/strut_feedback'][1][-1]
    assert list(fb.name) == [f'strut_{i}' for i in range(1, 7)] and len(fb.position) == 6
    assert data['/motion_status'][1], 'the latched motion_status was not recorded'
    assert data['/clock'][0] == 'rosgraph_msgs/msg/Clock'


def test_record_respects_namespace(tmp_path):
    require_install('record')
    mcap = tmp_path / 'ns.mcap'
    rc, out, err = tool('record', '-o', str(mcap), 'strut_feedback', 'feedforward_terms',
                        '--duration', '0.5', '--ros-args', '-r', '__ns:=/cell7')
    assert rc == 0, out + err
    from mcap.reader import make_reader
    with open(mcap, 'rb') as f:
        summary = make_reader(f).get_summary()
    topics = sorted(c.topic for c in summary.channels.values())
    assert topics == sorted(['/cell7/strut_feedback'] + [f'/cell7/feedforward/terms/{t}' for t in (
        'rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity', 'friction')])
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
