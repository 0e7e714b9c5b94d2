"""The CDR writers (hexapod_control.cdr) against rclpy's own (de)serializer:
every field of every writer's bytes reads back as written, and rclpy reads
them as the message the conversions module builds from the same values.
"""
import math

import numpy as np
import pytest

from hexapod_control import cdr
from hexapod_control import conversions as cv

NAMES = [f'strut_{i}' for i in range(1, 7)]
POSE = ['x', 'y', 'z', 'phi', 'theta', 'psi']
STAMP = 1_734_000_123 * 1_000_000_000 + 456_789_012     # sec and nanosec both non-trivial


def _de(data, msg_type):
    from rclpy.serialization import deserialize_message
    assert data[:4] == cdr.ENCAPSULATION
    return deserialize_message(data, msg_type)


def _same(a, b):
    """Two messages have equal fields (floats bit-equal)."""
    assert type(a) is type(b)
    for f in a.get_fields_and_field_types():
        x, y = getattr(a, f), getattr(b, f)
        if hasattr(x, 'get_fields_and_field_types'):
            _same(x, y)
        elif isinstance(x, (list, tuple)) and x and hasattr(x[0], 'get_fields_and_field_types'):
            assert len(x) == len(y)
            for u, v in zip(x, y):
                _same(u, v)
        else:
            assert list(np.atleast_1d(x)) == list(np.atleast_1d(y)), (f, x, y)


@pytest.mark.parametrize('present', [(1, 1, 1), (1, 1, 0), (0, 0, 1), (1, 0, 0), (0, 0, 0)])
@pytest.mark.parametrize('frame', ['', 'world', 'abc'])
def test_joint_state(present, frame):
    from sensor_msgs.msg import JointState
    rng = np.random.default_rng(1)
    vals = [rng.normal(size=6) if on else None for on in present]
    w = cdr.JointStateWriter(NAMES, frame)
    m = _de(w.encode(STAMP, *vals), JointState)
    ref = cv.joint_state_to_msg(NAMES, *vals, stamp_ns=STAMP)
    ref.header.frame_id = frame
    _same(m, ref)
    assert cv.header_stamp_ns(m) == STAMP
    assert cdr.header_stamp_ns(w.encode(STAMP, *vals)) == STAMP          # the raw reader
    # the template is reused: a second message carries only its own values
    vals2 = [None if v is None else v + 1.0 for v in vals]
    m2 = _de(w.encode(STAMP + 1, *vals2), JointState)
    for got, want in zip((m2.position, m2.velocity, m2.effort), vals2):
        assert list(got) == ([] if want is None else want.tolist())


@pytest.mark.parametrize('names, frame', [(POSE, 'world'), (NAMES, ''), (['a'], 'w')])
def test_trajectory(names, frame):
    from trajectory_msgs.msg import JointTrajectory
    n = len(names)
    rng = np.random.default_rng(2)
    p, v, a = rng.normal(size=(3, n))
    m = _de(cdr.TrajectoryWriter(names, frame).encode(STAMP, p, v, a), JointTrajectory)
    _same(m, cv.trajectory_to_msg(names, p, v, a, STAMP, frame))
    assert cv.trajectory_from_msg(m, names, frame)[2].tolist() == a.tolist()


def test_pose_and_twist(model):
    from geometry_msgs.msg import PoseStamped, TwistStamped
    q = model.home_pose + np.array([0.01, -0.02, 0.03, 0.1, 0.05, -0.2])
    xyzw = cv.quaternion_from_euler_zxz(q[3:])
    m = _de(cdr.PoseStampedWriter('world').encode(STAMP, q[:3], xyzw), PoseStamped)
    _same(m, cv.pose_stamped_to_msg(q, STAMP, 'world'))
    np.testing.assert_allclose(cv.pose_from_msg(m, 'world', reference=q), q, atol=1e-12)
    t = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -math.pi])
    m = _de(cdr.TwistStampedWriter('world').encode(STAMP, t), TwistStamped)
    _same(m, cv.twist_stamped_to_msg(t, STAMP, 'world'))


def test_float_array():
    from std_msgs.msg import Float64MultiArray
    v = np.array([1.5, -2.0, 0.0, 1e300, -1e-300, 64.0])
    m = _de(cdr.Float64ArrayWriter(6).encode(v), Float64MultiArray)
    _same(m, cv.float_array_to_msg(v))
    np.testing.assert_array_equal(cv.float_array_from_msg(m, 6), v)


def test_wrong_lengths_are_refused():
    with pytest.raises(ValueError, match='expected 6'):
        cdr.JointStateWriter(NAMES).encode(0, position=np.zeros(5))
    with pytest.raises(ValueError, match='expected 6'):
        cdr.Float64ArrayWriter(6).encode(np.zeros(7))


# ------------------------------------------------------------- readers ----

def _raw_inputs():
    """The three RawInputs of the nodes: (name, RawInput, writer-encode, general conversion)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from hexapod_control.nodes.inputs import RawInput
    wj = cdr.JointStateWriter(NAMES)
    wt = cdr.TrajectoryWriter(POSE, 'world')
    wf = cdr.Float64ArrayWriter(6)
    return [
        ('feedback', RawInput(wj.reader(), JointState,
                              lambda m: cv.joint_state_from_msg(m, NAMES, velocity=True)[:2],
                              ('position', 'velocity')),
         lambda s, a, b, c: wj.encode(s, a, b, c),
         lambda s, a, b, c: cv.joint_state_to_msg(NAMES, a, b, c, stamp_ns=s), JointState),
        ('setpoint', RawInput(wt.reader(), JointTrajectory,
                              lambda m: cv.trajectory_from_msg(m, POSE, 'world'),
                              ('positions', 'velocities', 'accelerations')),
         lambda s, a, b, c: wt.encode(s, a, b, c),
         lambda s, a, b, c: _traj(s, a, b, c), JointTrajectory),
        ('voltages', RawInput(wf.reader(), Float64MultiArray,
                              lambda m: (cv.float_array_from_msg(m, 6),), ('data',), stamped=False),
         lambda s, a, b, c: wf.encode(a),
         lambda s, a, b, c: cv.float_array_to_msg(a), Float64MultiArray),
    ]


def _traj(stamp, q, qd, qdd):
    m = cv.trajectory_to_msg(POSE, q, qd, qdd, stamp_ns=stamp)
    m.header.frame_id = 'world'
    return m


@pytest.mark.parametrize('which', [0, 1, 2])
def test_raw_input_reads_the_writers_layout_by_offsets_and_equals_the_general_path(which):
    """A message as our writers lay it out is read by offsets (the reader hits)
    and gives bit for bit what rclpy's deserializer + the validating conversion
    give; rclpy's own serialization of the same message gives the same values
    whichever path it takes.
    """
    from rclpy.serialization import serialize_message
    _, inp, enc, build, _ = _raw_inputs()[which]
    rng = np.random.default_rng(which)
    for k in range(50):
        a, b, c = (rng.normal(0, 10.0 ** rng.integers(-9, 4), 6) for _ in range(3))
        raw = enc(STAMP + k, a, b, c)
        hits = inp.reader.hits
        fast = inp(raw)
        assert inp.reader.hits == hits + 1
        slow = inp.convert(_de(raw, inp.msg_type))
        for x, y in zip(fast[1], slow):
            assert x.tobytes() == np.asarray(y, float).tobytes()
        if inp.stamped:
            assert fast[0] == STAMP + k
        other = inp(serialize_message(build(STAMP + k, a, b, c)))
        assert other[0] == fast[0]
        for x, y in zip(other[1], fast[1]):
            assert x.tobytes() == y.tobytes()


@pytest.mark.parametrize('which', [0, 1, 2])
def test_raw_input_refuses_with_the_general_paths_reasons(which):
    """NaN/inf, wrong names, frame or lengths miss the reader and are refused by
    the general path with its code.
    """
    from rclpy.serialization import serialize_message
    name, inp, enc, build, _ = _raw_inputs()[which]
    z = np.zeros(6)
    for bad in (np.nan, np.inf, -np.inf):
        a = z.copy()
        a[3] = bad
        misses = inp.reader.misses
        with pytest.raises(cv.InputError) as e:
            inp(enc(STAMP, a, z, z))
        assert e.value.code == cv.NON_FINITE and inp.reader.misses == misses + 1
    wrong = build(STAMP, np.zeros(5), np.zeros(5), np.zeros(5))
    with pytest.raises(cv.InputError) as e:
        inp(serialize_message(wrong))
    assert e.value.code == cv.BAD_LENGTH
    if name == 'feedback':
        m = build(STAMP, z, z, z)
        m.name = list(reversed(NAMES))
        with pytest.raises(cv.InputError) as e:
            inp(serialize_message(m))
        assert e.value.code == cv.BAD_JOINT_NAMES
    if name == 'setpoint':
        m = build(STAMP, z, z, z)
        m.header.frame_id = 'platform'
        with pytest.raises(cv.InputError) as e:
            inp(serialize_message(m))
        assert e.value.code == cv.BAD_FRAME
    with pytest.raises(cv.InputError) as e:
        inp(b'\x00\x01\x00\x00\x07')                         # truncated
    assert e.value.code in (cv.BAD_MESSAGE, cv.BAD_LENGTH)


def test_raw_bytes_cross_dds_unchanged_and_hit_the_reader():
    """Bytes published by a writer arrive at a raw subscription as they were
    sent (Fast DDS, in one process), so the nodes' readers take the offset path.
    """
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('cdr_raw_roundtrip', context=ctx)
        got = []
        node.create_subscription(JointState, 'raw_roundtrip', got.append, 10, raw=True)
        pub = node.create_publisher(JointState, 'raw_roundtrip', 10)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        w = cdr.JointStateWriter(NAMES)
        sent = [w.encode(STAMP + k, np.full(6, k + 0.5), np.ones(6), np.zeros(6)) for k in range(5)]
        end = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        for b in sent:
            pub.publish(b)
        while len(got) < len(sent) and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert [bytes(g) for g in got] == sent
        r = w.reader()
        assert all(r.read(g) is not None for g in got) and r.hits == len(sent)
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
