"""The CDR writers (hexapod_control.cdr) against rclpy's own (de)serializer:
every field of every writer's bytes reads back as written, and rclpy reads
them as the message the conversions module builds from the same values."""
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

