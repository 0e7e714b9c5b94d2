"""The ROS adapter layer without processes: contract, conversions, parameter specs."""
import math
import re
from pathlib import Path

import numpy as np
import pytest

from hexapod_control import conversions as cv
from hexapod_control import kinematics as kin
from hexapod_control.contract import Contract, ContractError, load_contract

ROOT = Path(__file__).resolve().parents[2]
NODES = ROOT / 'hexapod_control' / 'nodes'


# --------------------------------------------------------------- contract ----

def test_contract_loads_and_names_are_relative_snake_case():
    c = load_contract()
    assert c.name('setpoint_cartesian') == 'setpoint/cartesian'
    assert c.name('feedforward_terms', term='gravity') == 'feedforward/terms/gravity'
    assert c.terms() == ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity',
                         'friction')
    assert c.joints('strut_feedback') == tuple(f'strut_{i}' for i in range(1, 7))
    for key, t in c.topics.items():
        assert not t.name.startswith('/') or t.name in ('/diagnostics', '/clock'), key
        c.msg_type(key)           # every type imports
        c.qos(key)
    assert c.service_name('reset_fault') == 'feedforward/reset_fault'
    for key, sv in c.services.items():
        assert not sv.name.startswith('/'), key
        assert c.srv_type(key).__name__ == sv.type.split('/')[-1]    # every service type imports


def test_qos_writer_and_reader_depth():
    d = {'qos_profiles': {'s': {'reliability': 'reliable', 'depth': 100, 'reader_depth': 7},
                          'c': {'reliability': 'best_effort', 'depth': 3}},
         'topics': {'a': {'name': 'a', 'type': 'std_msgs/msg/Empty', 'qos': 's'},
                    'b': {'name': 'b', 'type': 'std_msgs/msg/Empty', 'qos': 'c'}}}
    c = Contract.from_dict(d)
    assert c.qos('a').depth == 100 and c.qos('a', reader=True).depth == 7
    assert c.qos('b').depth == c.qos('b', reader=True).depth == 3      # no reader_depth: one depth
    # the shipped stream: deep writer history, shallow node backlog
    shipped = load_contract()
    assert shipped.qos('strut_feedback').depth > shipped.qos('strut_feedback', reader=True).depth
    # real-time readers of the servo streams are best effort; writers (and lockstep readers) reliable
    from rclpy.qos import ReliabilityPolicy
    assert shipped.qos('strut_feedback').reliability == ReliabilityPolicy.RELIABLE
    assert shipped.qos('strut_feedback', reader=True).reliability == ReliabilityPolicy.BEST_EFFORT
    assert shipped.qos('pose_target', reader=True).reliability == ReliabilityPolicy.RELIABLE


@pytest.mark.parametrize('broken, match', [
    ({'name': '/abs/topic'}, 'relative'),
    ({'name': 'CamelCase'}, 'snake_case'),
    ({'qos': 'nope'}, 'unknown qos'),
    ({'joints': 'nope'}, 'unknown joint list'),
    ({'type': 'PoseStamped'}, 'pkg/msg/Type'),
])
def test_contract_refuses_malformed_entries(broken, match):
    d = {'frames': {'world': 'world'}, 'joint_names': {'struts': ['a']},
         'qos_profiles': {'stream': {'reliability': 'reliable', 'depth': 1}},
         'topics': {'t': {'name': 'ok_name', 'type': 'std_msgs/msg/Empty', 'qos': 'stream', **broken}}}
    with pytest.raises(ContractError, match=match):
        Contract.from_dict(d)


@pytest.mark.parametrize('broken, match', [
    ({'name': '/abs/service'}, 'relative'),
    ({'name': 'Reset'}, 'snake_case'),
    ({'name': 'ok_topic'}, 'already used'),
    ({'type': 'std_srvs/msg/Trigger'}, 'pkg/srv/Type'),
    ({'type': None}, 'missing'),
])
def test_contract_refuses_malformed_services(broken, match):
    d = {'qos_profiles': {'stream': {'reliability': 'reliable', 'depth': 1}},
         'topics': {'t': {'name': 'ok_topic', 'type': 'std_msgs/msg/Empty', 'qos': 'stream'}},
         'services': {'s': {'name': 'ok/service', 'type': 'std_srvs/srv/Trigger', **broken}}}
    d['services']['s'] = {k: v for k, v in d['services']['s'].items() if v is not None}
    with pytest.raises(ContractError, match=match):
        Contract.from_dict(d)
    with pytest.raises(ContractError, match='no service'):
        load_contract().service_name('nope')


def test_no_topic_name_is_spelled_in_node_code():
    """Topic and service names come from the contract only (ROS name literals in
    code are a bug)."""
    c = load_contract()
    names = {t.name for t in c.topics.values()} | {c.name('feedforward_terms', term=t) for t in c.terms()}
    names |= {sv.name for sv in c.services.values()}
    for path in list(NODES.glob('*.py')) + [ROOT / 'hexapod_control' / 'conversions.py']:
        text = path.read_text()
        literals = set(re.findall(r"""['"]([a-z_/{}]+)['"]""", text))
        clash = {n for n in names if n in literals and '/' in n or n.startswith('/') and n in literals}
        assert not clash, f'{path.name} spells topic names {clash}'


# ------------------------------------------------------------ conversions ----

def test_pose_round_trip_and_quaternion(model):
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = model.home_pose + rng.uniform(-0.5, 0.5, 6)
        msg = cv.pose_stamped_to_msg(q, 123_456_789_012, 'world')
        assert cv.header_stamp_ns(msg) == 123_456_789_012
        np.testing.assert_allclose(cv.pose_from_msg(msg, 'world', reference=q), q, atol=1e-12)
        o = msg.pose.orientation
        R = cv.rotation_from_quaternion([o.x, o.y, o.z, o.w])
        np.testing.assert_allclose(R, kin.rotation_zxz(q[3:]), atol=1e-12)


def test_quaternion_closed_form_equals_the_matrix_route():
    """qz(φ) qx(θ) qz(ψ) in closed form = Shepperd's quaternion of Rz Rx Rz,
    w >= 0, also at θ = 0, ±π and across the ±π branch of φ + ψ."""
    rng = np.random.default_rng(3)
    e = np.concatenate((rng.uniform(-4, 4, (500, 3)),
                        [[0.0, 0.0, 0.0], [1.0, 0.0, 2.0], [0.3, np.pi, -0.2], [2.0, -np.pi, 1.2],
                         [np.pi, 0.5, np.pi], [-np.pi, -0.5, 0.0]]))
    for a in e:
        want = cv.quaternion_from_rotation(kin.rotation_zxz(a))
        got = cv.quaternion_from_euler_zxz(a)
        assert got[3] >= 0
        if abs(want[3]) < 1e-9:                       # w = 0: q and -q are the same rotation
            got = got * np.sign(got @ want)
        np.testing.assert_allclose(got, want, atol=1e-12)


def _pose_msg(model, **mod):
    msg = cv.pose_stamped_to_msg(model.home_pose, 1, 'world')
    for k, v in mod.items():
        obj, attr = k.split('_')
        setattr(getattr(msg.pose, {'p': 'position', 'o': 'orientation'}[obj]), attr, v)
    return msg


@pytest.mark.parametrize('mod, frame, code', [
    ({'p_x': math.nan}, 'world', cv.NON_FINITE),
    ({'o_w': math.inf}, 'world', cv.NON_FINITE),
    ({'o_x': 0.0, 'o_y': 0.0, 'o_z': 0.0, 'o_w': 0.0}, 'world', cv.BAD_QUATERNION),
    ({'o_w': 2.0}, 'world', cv.BAD_QUATERNION),
    ({}, 'base', cv.BAD_FRAME),
])
def test_pose_from_msg_refuses(model, mod, frame, code):
    msg = _pose_msg(model, **mod)
    with pytest.raises(cv.InputError) as e:
        cv.pose_from_msg(msg, frame)
    assert e.value.code == code


def test_joint_state_and_trajectory_validation():
    names = [f'strut_{i}' for i in range(1, 7)]
    msg = cv.joint_state_to_msg(names, np.arange(6.0), np.ones(6), None, 5)
    pos, vel, eff = cv.joint_state_from_msg(msg, names)
    np.testing.assert_array_equal(pos, np.arange(6.0))
    assert eff is None
    with pytest.raises(cv.InputError, match=cv.BAD_JOINT_NAMES):
        cv.joint_state_from_msg(msg, names[::-1])
    msg.position = [1.0] * 5
    with pytest.raises(cv.InputError, match=cv.BAD_LENGTH):
        cv.joint_state_from_msg(msg, names)
    tr = cv.trajectory_to_msg(names, np.ones(6), np.zeros(6), np.zeros(6), 7, 'world')
    p, v, a = cv.trajectory_from_msg(tr, names, 'world')
    np.testing.assert_array_equal(p, np.ones(6))
    tr.points[0].velocities = [math.nan] * 6
    with pytest.raises(cv.InputError, match=cv.NON_FINITE):
        cv.trajectory_from_msg(tr, names, 'world')


def test_float_array_layout():
    msg = cv.float_array_to_msg(np.arange(6.0))
    assert [(d.label, d.size) for d in msg.layout.dim] == [('strut', 6)]
    np.testing.assert_array_equal(cv.float_array_from_msg(msg), np.arange(6.0))
    from std_msgs.msg import Float64MultiArray
    assert cv.float_array_from_msg(Float64MultiArray(data=[1.0] * 6)).shape == (6,)  # topic pub
    with pytest.raises(cv.InputError, match=cv.BAD_LENGTH):
        cv.float_array_from_msg(Float64MultiArray(data=[1.0] * 7))


def test_stamp_guard():
    g = cv.StampGuard()
    g.check(5)
    g.accept(5)
    g.check(5)                     # a re-published message
    with pytest.raises(cv.InputError, match=cv.STAMP_BACKWARDS):
        g.check(4)
    z = cv.StampGuard(allow_zero=True)
    z.accept(10)
    z.check(0)                     # unstamped


# ------------------------------------------------------------- parameters ----

@pytest.fixture
def ros_context():
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _node(ctx, overrides=()):
    import rclpy
    from rclpy.parameter import Parameter
    return rclpy.create_node('spec_test', context=ctx,
                             parameter_overrides=[Parameter(k, value=v) for k, v in overrides])


def _specs():
    from hexapod_control.nodes.params import ParamSpec
    return (ParamSpec('gain', 1.0, 'a gain', 'N/m', range=(0.0, 10.0)),
            ParamSpec('rate', 0.5, 'a rate', 's', positive=True),
            ParamSpec('table', [0.0] * 18, 'a flat 6x3 table', 'm', length=18),
            ParamSpec('mode', 'a', 'a mode', choices=('a', 'b')),
            ParamSpec('fixed', 2, 'read-only', read_only=True))


@pytest.mark.parametrize('name, value, pattern', [
    ('gain', 11.0, 'out of range|outside'),         # rclpy's range check answers first
    ('gain', math.nan, 'out of range|non-finite'),
    ('rate', 0.0, '> 0'),
    ('table', [0.0] * 17, 'expected 18'),
    ('table', [math.inf] * 18, 'non-finite'),
    ('mode', 'c', 'not one of'),
    ('gain', 3, 'Wrong parameter type|write doubles with a dot'),
    ('fixed', 3, 'read-only'),
])
def test_parameter_set_refused_with_reason(ros_context, name, value, pattern):
    from rclpy.parameter import Parameter

    from hexapod_control.nodes.params import declare_parameters
    node = _node(ros_context)
    try:
        p = declare_parameters(node, _specs())
        before = getattr(p, name)
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful
        assert re.search(pattern, res.reason), res.reason
        assert getattr(p, name) == before
        ok = node.set_parameters([Parameter('gain', value=2.5)])[0]
        assert ok.successful and p.gain == 2.5
        desc = node.describe_parameter('gain')
        assert '[N/m]' in desc.description and 'range [0.0, 10.0]' in desc.additional_constraints
    finally:
        node.destroy_node()


@pytest.mark.parametrize('override, fragment', [
    (('gain', 20.0), 'gain'),
    (('table', [1.0, 2.0]), 'expected 18'),
    (('rate', 1), 'write doubles with a dot'),
])
def test_bad_override_refused_at_startup(ros_context, override, fragment):
    from hexapod_control.nodes.params import ParameterError, declare_parameters
    node = _node(ros_context, [override])
    try:
        with pytest.raises(ParameterError, match=fragment):
            declare_parameters(node, _specs())
    finally:
        node.destroy_node()


def test_default_gains_follow_the_drive_model(model):
    from hexapod_control.control import default_gains
    g = default_gains(model)
    d, mo = model.drive, model.motor
    assert 600 < g['mass'] < 800                         # ≈ 700 kg per strut, half of it rotors
    assert g['mass'] > d.M_a / d.K_a
    w = 2 * math.pi * 25.0
    np.testing.assert_allclose(g['kp'], g['mass'] * w * w, rtol=1e-3)
    np.testing.assert_allclose(g['back_emf_damping'], mo.torque_constant * mo.back_emf_constant
                               * d.motor_rate_per_strut_rate / (mo.resistance * d.K_a))
    np.testing.assert_allclose(g['kd'] + g['back_emf_damping'], 2 * 0.8 * g['mass'] * w, rtol=1e-3)
    np.testing.assert_allclose(g['ki'], g['kp'] * w / 8, rtol=1e-3)


@pytest.mark.parametrize('period', [0.001, 0.002, 0.004])
def test_default_gains_keep_the_sampled_loop_stable(model, period):
    """The default gains at each control period: 25 Hz at 1 ms, the bandwidth
    times the period constant beyond; the discrete closed loop (strut mass,
    motor R/L/back-emf, ZOH, PD+I with L di/dt) has every pole inside the unit
    circle with the lockstep timing (no delay) and the real-time one (one
    period), and keeps at least the 1 kHz design's margins: every gain ×5 or 8
    more periods of delay.  The 1 ms gains at 4 ms do not (×1.6, 2 periods)."""
    from hexapod_control.control import default_gains, loop_poles
    g = default_gains(model, period)
    w = 2 * math.pi * 25.0 * min(1.0, 0.001 / period)
    np.testing.assert_allclose(g['kp'], g['mass'] * w * w, rtol=1e-3)
    np.testing.assert_allclose(g['ki'], g['kp'] * w / 8, rtol=1e-3)
    assert g['kd'] == pytest.approx(max(0.0, 2 * 0.8 * g['mass'] * w - g['back_emf_damping']),
                                    rel=1e-3, abs=1.0)

    def rho(gain=1.0, delay=1, gains=g):
        return max(abs(loop_poles(model, gains['kp'] * gain, gains['kd'] * gain,
                                  gains['ki'] * gain, period, delay)))
    assert rho(delay=0) < 1 and rho(delay=1) < 1
    assert rho(gain=5.0) < 1
    assert rho(delay=9) < 1
    if period == 0.001:
        assert default_gains(model) == g                 # the 1 kHz design is unchanged
    else:
        fast = default_gains(model, 0.001)
        assert rho(gain=5.0, gains=fast) > 1 or rho(delay=9, gains=fast) > 1


def test_loop_poles_match_the_continuous_loop_at_a_short_period(model):
    """loop_poles against the continuous loop (sampling and delay negligible at
    10 µs): with the inductance term the commanded current is imposed, and the
    back-emf of the strut rate acts through the electrical lag:
    (M s³ + Kd s² + Kp s + Ki)(R + L s) + K_t K_b (2πn/p)/K_a s² = 0.
    Its four roots map to poles z = e^(sT)."""
    from hexapod_control.control import default_gains, loop_poles
    g = default_gains(model)
    T = 1e-5
    z = loop_poles(model, g['kp'], g['kd'], g['ki'], T, delay=0)
    s_d = np.log(z[np.abs(z - 1) < 0.01].astype(complex)) / T
    mo = model.motor
    R, L = mo.resistance, mo.inductance
    mech = np.array([g['mass'], g['kd'], g['kp'], g['ki']])
    poly = np.polyadd(np.polymul(mech, [L, R]), [g['back_emf_damping'] * R, 0.0, 0.0])
    s_c = np.roots(poly)
    assert len(s_c) == 4 and len(s_d) == 4
    for s in s_c:
        assert np.min(np.abs(s_d - s)) < 0.05 * abs(s), (s, s_d)


@pytest.mark.parametrize('node', ['ik_node', 'fk_node', 'feedforward_node', 'plant_node'])
def test_params_file_names_only_declared_parameters(node):
    """config/<node>.yaml sets only parameters the node declares, with the declared types."""
    import yaml
    from importlib import import_module

    from hexapod_control.model import load_model
    from hexapod_control.nodes.params import COMMON_PARAMS
    mod = import_module(f'hexapod_control.nodes.{node}')
    cls = next(v for v in vars(mod).values() if isinstance(v, type) and hasattr(v, 'PARAMS')
               and v.__module__ == mod.__name__)
    specs = {s.name: s.resolved(load_model()) for s in (*COMMON_PARAMS, *cls.PARAMS)}
    with open(ROOT / 'config' / f'{node}.yaml') as f:
        params = yaml.safe_load(f)['/**']['ros__parameters']
    for k, v in params.items():
        assert k in specs, f'{node}.yaml: {k} is not a parameter of {node}'
        assert type(v) is type(specs[k].default), (k, v, specs[k].default)
        assert specs[k].validate(v) is None, (k, v, specs[k].validate(v))


@pytest.mark.parametrize('n', [1, 2, 7, 250, 1001])
def test_window_samples_percentiles_equal_numpy(n):
    """feedforward_node's latency report: numpy's linear-interpolation
    percentiles (without numpy), the count strictly over the period, and a new
    window after each report."""
    from hexapod_control.timing import WindowSamples
    rng = np.random.default_rng(n)
    x = rng.integers(50_000, 3_000_000, n).tolist()
    x[0] = 1_000_000                          # exactly one period: not over it
    w = WindowSamples()
    for v in x:
        w.add(v)
    r = w.report('lat', 1_000_000)
    a = np.array(x) * 1e-6
    p50, p99 = np.percentile(a, (50, 99))
    assert r['lat_p50_ms'] == pytest.approx(round(p50, 4), abs=1e-12)
    assert r['lat_p99_ms'] == pytest.approx(round(p99, 4), abs=1e-12)
    assert r['lat_max_ms'] == round(a.max(), 4) and r['lat_n'] == n
    assert r['lat_over_period'] == int(np.count_nonzero(a > 1.0))
    assert w.report('lat', 1_000_000) == {}
    capped = WindowSamples(cap=3)
    for v in x:
        capped.add(v)
    assert capped.report('lat', 0).get('lat_n', 0) == min(n, 3)


def test_periodic_report_waits_for_the_end_of_a_servo_cycle(ros_context):
    """While a node's servo cycles run, its periodic /diagnostics report goes
    out at the end of the next cycle (the idle part of the period), not at the
    timer's instant; without cycles, at the timer's instant."""
    from hexapod_control.nodes.feedforward_node import FeedforwardNode
    node = FeedforwardNode(context=ros_context)
    try:
        d = node.diag
        sent = []
        d.publish_now, d.publish = d.publish, lambda: (sent.append(1), d.publish_now())
        d.on_timer()
        assert len(sent) == 1                    # no cycle yet: at once
        d.after_cycle()
        d.on_timer()
        assert len(sent) == 1 and d.pending      # cycling: waits ...
        d.after_cycle()
        assert len(sent) == 2 and not d.pending  # ... for the end of the next cycle
        d.after_cycle()
        assert len(sent) == 2                    # one report per period, not per cycle
        d._last_cycle -= 1.0                     # the cycles stopped a second ago
        d.on_timer()
        assert len(sent) == 3
    finally:
        node.destroy_node()
