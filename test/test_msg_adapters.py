"""Tests of msg_adapters: round trips, closed forms, stamps and every error branch."""

import array
import math
import os
import re
import subprocess
import sys
import textwrap

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion, Twist, TwistStamped
from msg_adapters import (array_to_float64_multi_array, array_to_twist, array_to_twist_stamped,
                          arrays_to_joint_state, float64_multi_array_to_array,
                          joint_state_to_arrays, MessageError, odometry_to_arrays,
                          pose_twist_to_odometry, quaternion_to_yaw, seconds_to_time,
                          time_to_seconds, twist_stamped_to_array, twist_to_array,
                          update_joint_state, wheel_joint_names, yaw_to_quaternion)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NAN = float('nan')
INF = float('inf')
TWIST = np.array([0.8, -0.3, 2.5])
WHEELS = wheel_joint_names(4)


def wrap(angle):
    """Return ``angle`` wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def serialized_round_trip(msg):
    """Return ``msg`` after serialization to CDR and back, as a subscriber would see it."""
    return deserialize_message(serialize_message(msg), type(msg))


def assert_python_floats(*values):
    """Assert every value is a Python float (what the generated setters type-check)."""
    for value in values:
        assert type(value) is float, f'{value!r} is a {type(value).__name__}'


# --- MessageError -------------------------------------------------------------------------

def test_message_error_is_a_value_error_naming_the_field():
    with pytest.raises(ValueError) as info:
        array_to_twist([0.0, NAN, 0.0])
    assert isinstance(info.value, MessageError)
    assert info.value.field == 'Twist.linear.y'
    assert info.value.problem == 'not finite (nan)'
    assert str(info.value) == 'Twist.linear.y: not finite (nan)'


# --- Twist ----------------------------------------------------------------------------------

def test_twist_round_trip():
    msg = array_to_twist(TWIST)
    assert (msg.linear.x, msg.linear.y, msg.angular.z) == tuple(TWIST)
    assert (msg.linear.z, msg.angular.x, msg.angular.y) == (0.0, 0.0, 0.0)
    assert_python_floats(msg.linear.x, msg.linear.y, msg.angular.z)
    result = twist_to_array(serialized_round_trip(msg))
    assert result.shape == (3,) and result.dtype == np.float64
    np.testing.assert_array_equal(result, TWIST)


@pytest.mark.parametrize('values', [
    [1, 2, 3], (0.5, 0.25, -1.0), np.array([1.0, 2.0, 3.0], dtype=np.float32),
    np.arange(6.0)[::2], np.array([7, 8, 9], dtype=np.uint8),
])
def test_array_to_twist_accepts_any_1d_numbers(values):
    msg = array_to_twist(values)
    assert_python_floats(msg.linear.x, msg.linear.y, msg.angular.z)
    np.testing.assert_array_equal(twist_to_array(msg), np.asarray(values, dtype=np.float64))


def test_twist_to_array_ignores_the_out_of_plane_fields():
    msg = array_to_twist(TWIST)
    msg.linear.z = 4.0
    msg.angular.x = -1.0
    msg.angular.y = 2.0
    np.testing.assert_array_equal(twist_to_array(msg), TWIST)


def test_twist_to_array_returns_a_new_array():
    msg = array_to_twist(TWIST)
    result = twist_to_array(msg)
    result[0] = 99.0
    assert msg.linear.x == TWIST[0]


@pytest.mark.parametrize('vector, field', [
    ('linear', 'x'), ('linear', 'y'), ('linear', 'z'),
    ('angular', 'x'), ('angular', 'y'), ('angular', 'z'),
])
@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_twist_to_array_rejects_non_finite_fields(vector, field, bad):
    msg = Twist()
    setattr(getattr(msg, vector), field, bad)
    with pytest.raises(MessageError, match=rf'^Twist\.{vector}\.{field}: not finite \({bad!r}\)$'):
        twist_to_array(msg)


@pytest.mark.parametrize('index, field', [(0, 'linear.x'), (1, 'linear.y'), (2, 'angular.z')])
@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_array_to_twist_rejects_non_finite_values(index, field, bad):
    values = [1.0, 2.0, 3.0]
    values[index] = bad
    with pytest.raises(MessageError, match=rf'^Twist\.{field}: not finite \({bad!r}\)$'):
        array_to_twist(values)


@pytest.mark.parametrize('values, match', [
    ([1.0, 2.0], r'^Twist: expected 3 values, got 2$'),
    ([1.0, 2.0, 3.0, 4.0], r'^Twist: expected 3 values, got 4$'),
    ([], r'^Twist: expected 3 values, got 0$'),
    ([[1.0, 2.0, 3.0]], r'^Twist: expected a 1-D array, got shape \(1, 3\)$'),
    (np.zeros((3, 1)), r'^Twist: expected a 1-D array, got shape \(3, 1\)$'),
    (1.0, r'^Twist: expected a 1-D array, got shape \(\)$'),
    ([[1.0, 2.0], [3.0]], r'^Twist: expected a 1-D array of numbers'),
    (['1', '2', '3'], r'^Twist: expected numbers, got an array of dtype <U1$'),
    ([True, False, True], r'^Twist: expected numbers, got an array of dtype bool$'),
    ([1.0, None, 3.0], r'^Twist: expected numbers, got an array of dtype object$'),
    ([1j, 0.0, 0.0], r'^Twist: expected numbers, got an array of dtype complex128$'),
])
def test_array_to_twist_rejects_bad_arrays(values, match):
    with pytest.raises(MessageError, match=match):
        array_to_twist(values)


def test_twist_to_array_rejects_other_messages():
    with pytest.raises(MessageError, match=r'^Twist: expected a geometry_msgs/msg/Twist, got '
                                           r'TwistStamped$'):
        twist_to_array(TwistStamped())


def test_twist_to_array_rejects_a_non_number_field():
    msg = Twist()
    msg.angular.z = '1.0'  # possible: the setters only type-check with ROS_PYTHON_CHECK_FIELDS
    with pytest.raises(MessageError, match=r'^Twist\.angular\.z: expected a real number, got str'):
        twist_to_array(msg)


# --- TwistStamped ---------------------------------------------------------------------------

def test_twist_stamped_round_trip_with_seconds():
    msg = array_to_twist_stamped(TWIST, 12.25)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 250_000_000)
    assert msg.header.frame_id == 'base_link'
    received = serialized_round_trip(msg)
    np.testing.assert_array_equal(twist_stamped_to_array(received), TWIST)
    assert time_to_seconds(received.header.stamp) == 12.25


def test_twist_stamped_with_a_time_and_frame():
    stamp = Time(sec=5, nanosec=7)
    msg = array_to_twist_stamped(TWIST, stamp, frame_id='robot_1/base_link')
    assert msg.header.frame_id == 'robot_1/base_link'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 7)
    stamp.sec = 6
    assert msg.header.stamp.sec == 5, 'the stamp is copied, not aliased'


@pytest.mark.parametrize('frame_id', ['', None, 3])
def test_array_to_twist_stamped_rejects_a_bad_frame_id(frame_id):
    with pytest.raises(MessageError, match=r'^TwistStamped\.header\.frame_id: expected a '
                                           r'non-empty string'):
        array_to_twist_stamped(TWIST, 0.0, frame_id=frame_id)


def test_array_to_twist_stamped_rejects_a_negative_stamp():
    with pytest.raises(MessageError, match=r'^TwistStamped\.header\.stamp: negative time'):
        array_to_twist_stamped(TWIST, -0.001)


def test_array_to_twist_stamped_rejects_bad_twists():
    with pytest.raises(MessageError, match=r'^TwistStamped\.twist\.angular\.z: not finite'):
        array_to_twist_stamped([0.0, 0.0, INF], 0.0)
    with pytest.raises(MessageError, match=r'^TwistStamped\.twist: expected 3 values, got 2$'):
        array_to_twist_stamped([0.0, 0.0], 0.0)


def test_twist_stamped_to_array_rejects_non_finite_and_other_messages():
    msg = array_to_twist_stamped(TWIST, 0.0)
    msg.twist.linear.x = NAN
    with pytest.raises(MessageError,
                       match=r'^TwistStamped\.twist\.linear\.x: not finite \(nan\)$'):
        twist_stamped_to_array(msg)
    with pytest.raises(MessageError, match=r'^TwistStamped: expected a '
                                           r'geometry_msgs/msg/TwistStamped, got Twist$'):
        twist_stamped_to_array(Twist())


# --- Float64MultiArray -------------------------------------------------------------------

def test_float64_multi_array_round_trip():
    values = np.array([1.5, -2.0, 0.0, 3.25])
    msg = array_to_float64_multi_array(values)
    assert len(msg.layout.dim) == 1
    dim = msg.layout.dim[0]
    assert (dim.label, dim.size, dim.stride) == ('wheel', 4, 4)
    assert msg.layout.data_offset == 0
    assert isinstance(msg.data, array.array) and msg.data.typecode == 'd'
    result = float64_multi_array_to_array(serialized_round_trip(msg), 4)
    assert result.shape == (4,) and result.dtype == np.float64
    np.testing.assert_array_equal(result, values)


def test_float64_multi_array_result_is_a_copy():
    msg = array_to_float64_multi_array([1.0, 2.0, 3.0])
    result = float64_multi_array_to_array(msg, 3)
    result[0] = 99.0
    assert msg.data[0] == 1.0


def test_float64_multi_array_reads_a_list_and_ignores_the_layout():
    msg = Float64MultiArray()
    msg.data = [1.0, 2.0, 3.0]  # a list is stored as is unless ROS_PYTHON_CHECK_FIELDS=1
    np.testing.assert_array_equal(float64_multi_array_to_array(msg, 3), [1.0, 2.0, 3.0])


def test_float64_multi_array_empty():
    msg = array_to_float64_multi_array([])
    assert (msg.layout.dim[0].size, msg.layout.dim[0].stride) == (0, 0)
    assert float64_multi_array_to_array(msg, 0).shape == (0,)


@pytest.mark.parametrize('values', [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0, 4.0, 5.0], []])
def test_float64_multi_array_to_array_rejects_a_wrong_length(values):
    msg = array_to_float64_multi_array(values)
    with pytest.raises(MessageError, match=rf'^Float64MultiArray\.data: expected 4 values, '
                                           rf'got {len(values)}$'):
        float64_multi_array_to_array(msg, 4)


@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_float64_multi_array_to_array_rejects_non_finite(bad):
    msg = Float64MultiArray()
    msg.data = array.array('d', [0.0, 1.0, bad, 3.0])
    with pytest.raises(MessageError, match=rf'^Float64MultiArray\.data\[2\]: not finite '
                                           rf'\({bad!r}\)$'):
        float64_multi_array_to_array(msg, 4)
    msg.data = [0.0, 1.0, bad, 3.0]
    with pytest.raises(MessageError, match=r'^Float64MultiArray\.data\[2\]: not finite'):
        float64_multi_array_to_array(msg, 4)


def test_float64_multi_array_to_array_rejects_a_data_offset():
    msg = array_to_float64_multi_array([1.0, 2.0])
    msg.layout.data_offset = 1
    with pytest.raises(MessageError, match=r'^Float64MultiArray\.layout\.data_offset: expected 0, '
                                           r'got 1$'):
        float64_multi_array_to_array(msg, 2)


@pytest.mark.parametrize('length, match', [
    (-1, r'expected an integer >= 0, got -1$'),
    (2.0, r'expected an integer, got float$'),
    (True, r'expected an integer, got bool$'),
])
def test_float64_multi_array_to_array_rejects_a_bad_expected_length(length, match):
    msg = array_to_float64_multi_array([1.0, 2.0])
    with pytest.raises(MessageError, match=r'^Float64MultiArray\.data \(expected_length\): '
                                           + match):
        float64_multi_array_to_array(msg, length)


def test_float64_multi_array_to_array_rejects_other_messages():
    with pytest.raises(MessageError, match=r'^Float64MultiArray: expected a '
                                           r'std_msgs/msg/Float64MultiArray, got list$'):
        float64_multi_array_to_array([1.0, 2.0], 2)


@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_array_to_float64_multi_array_rejects_non_finite(bad):
    with pytest.raises(MessageError, match=rf'^Float64MultiArray\.data\[1\]: not finite '
                                           rf'\({bad!r}\)$'):
        array_to_float64_multi_array(np.array([0.0, bad, 1.0]))


def test_array_to_float64_multi_array_rejects_2d():
    with pytest.raises(MessageError, match=r'^Float64MultiArray\.data: expected a 1-D array, '
                                           r'got shape \(2, 2\)$'):
        array_to_float64_multi_array(np.zeros((2, 2)))


# --- JointState -----------------------------------------------------------------------------

def test_wheel_joint_names():
    assert wheel_joint_names(1) == ['wheel_1']
    assert wheel_joint_names(4) == ['wheel_1', 'wheel_2', 'wheel_3', 'wheel_4']
    assert wheel_joint_names(np.int64(3)) == ['wheel_1', 'wheel_2', 'wheel_3']


@pytest.mark.parametrize('count, match', [
    (0, r'expected an integer >= 1, got 0$'),
    (-2, r'expected an integer >= 1, got -2$'),
    (4.0, r'expected an integer, got float$'),
    (True, r'expected an integer, got bool$'),
])
def test_wheel_joint_names_rejects_bad_counts(count, match):
    with pytest.raises(MessageError, match=r'^wheel_joint_names\.count: ' + match):
        wheel_joint_names(count)


def test_joint_state_round_trip_with_efforts():
    positions = np.array([0.1, -0.2, 3.0, 6.5])
    velocities = np.array([10.0, -10.0, 0.0, 1e-3])
    efforts = np.array([0.01, 0.02, -0.03, 0.0])
    msg = arrays_to_joint_state(WHEELS, positions, velocities, efforts, 3.5)
    assert msg.name == WHEELS and msg.name is not WHEELS
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 500_000_000)
    for field in (msg.position, msg.velocity, msg.effort):
        assert isinstance(field, array.array) and field.typecode == 'd'
    p, v, e = joint_state_to_arrays(serialized_round_trip(msg), WHEELS)
    np.testing.assert_array_equal(p, positions)
    np.testing.assert_array_equal(v, velocities)
    np.testing.assert_array_equal(e, efforts)
    for result in (p, v, e):
        assert result.shape == (4,) and result.dtype == np.float64


def test_joint_state_round_trip_without_efforts():
    msg = arrays_to_joint_state(('a', 'b'), [1, 2], [3, 4], None, Time(sec=1, nanosec=2))
    assert len(msg.effort) == 0
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 2)
    p, v, e = joint_state_to_arrays(serialized_round_trip(msg), ('a', 'b'))
    np.testing.assert_array_equal(p, [1.0, 2.0])
    np.testing.assert_array_equal(v, [3.0, 4.0])
    assert e is None


def test_joint_state_to_arrays_returns_copies():
    msg = arrays_to_joint_state(WHEELS, np.zeros(4), np.zeros(4), np.zeros(4), 0.0)
    p, v, e = joint_state_to_arrays(msg, WHEELS)
    p[0] = v[0] = e[0] = 1.0
    assert (msg.position[0], msg.velocity[0], msg.effort[0]) == (0.0, 0.0, 0.0)


def _joint_state(names=WHEELS, position=(0.0,) * 4, velocity=(0.0,) * 4, effort=()):
    msg = JointState()
    msg.name = list(names)
    msg.position = array.array('d', position)
    msg.velocity = array.array('d', velocity)
    msg.effort = array.array('d', effort)
    return msg


@pytest.mark.parametrize('names', [
    ['wheel_1', 'wheel_2', 'wheel_3'],
    ['wheel_1', 'wheel_2', 'wheel_3', 'wheel_5'],
    ['wheel_1', 'wheel_2', 'wheel_3', 'wheel_4', 'wheel_5'],
    [],
])
def test_joint_state_to_arrays_rejects_wrong_names(names):
    msg = _joint_state(names=names)
    with pytest.raises(MessageError, match=r"^JointState\.name: expected \['wheel_1', "):
        joint_state_to_arrays(msg, WHEELS)


def test_joint_state_to_arrays_rejects_the_wrong_order():
    msg = _joint_state(names=['wheel_2', 'wheel_1', 'wheel_3', 'wheel_4'])
    expected = "['wheel_1', 'wheel_2', 'wheel_3', 'wheel_4'], got ['wheel_2', 'wheel_1', "
    with pytest.raises(MessageError,
                       match=r'^JointState\.name: wrong order: expected ' + re.escape(expected)):
        joint_state_to_arrays(msg, WHEELS)


@pytest.mark.parametrize('field', ['position', 'velocity'])
@pytest.mark.parametrize('length', [0, 3, 5])
def test_joint_state_to_arrays_rejects_wrong_lengths(field, length):
    msg = _joint_state(**{field: (1.0,) * length})
    with pytest.raises(MessageError, match=rf'^JointState\.{field}: expected 4 values, '
                                           rf'got {length}$'):
        joint_state_to_arrays(msg, WHEELS)


def test_joint_state_to_arrays_rejects_a_wrong_effort_length():
    msg = _joint_state(effort=(1.0, 2.0))
    with pytest.raises(MessageError, match=r'^JointState\.effort: expected 0 or 4 values, got 2$'):
        joint_state_to_arrays(msg, WHEELS)


@pytest.mark.parametrize('field', ['position', 'velocity', 'effort'])
@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_joint_state_to_arrays_rejects_non_finite(field, bad):
    msg = _joint_state(**{field: (0.0, 0.0, 0.0, bad)})
    with pytest.raises(MessageError, match=rf'^JointState\.{field}\[3\]: not finite '
                                           rf'\({bad!r}\)$'):
        joint_state_to_arrays(msg, WHEELS)


@pytest.mark.parametrize('expected, match', [
    ('wheel_1', r'expected a sequence of strings'),
    (['wheel_1', 2], r'expected non-empty strings, got 2$'),
    (['wheel_1', 'wheel_1'], r"duplicate names in \['wheel_1', 'wheel_1'\]$"),
])
def test_joint_state_to_arrays_rejects_bad_expected_names(expected, match):
    with pytest.raises(MessageError, match=r'^JointState\.name \(expected_names\): ' + match):
        joint_state_to_arrays(_joint_state(), expected)


def test_joint_state_to_arrays_rejects_other_messages():
    with pytest.raises(MessageError, match=r'^JointState: expected a sensor_msgs/msg/JointState'):
        joint_state_to_arrays(Float64MultiArray(), WHEELS)


@pytest.mark.parametrize('names, match', [
    ('abcd', r'expected a sequence of strings'),
    (['a', 'b', '', 'd'], r"expected non-empty strings, got ''$"),
    (['a', 'b', None, 'd'], r'expected non-empty strings, got None$'),
    (['a', 'b', 'a', 'd'], r'duplicate names'),
])
def test_arrays_to_joint_state_rejects_bad_names(names, match):
    with pytest.raises(MessageError, match=r'^JointState\.name: ' + match):
        arrays_to_joint_state(names, np.zeros(4), np.zeros(4), None, 0.0)


@pytest.mark.parametrize('field', ['position', 'velocity', 'effort'])
def test_arrays_to_joint_state_rejects_bad_arrays(field):
    good = {'position': np.zeros(4), 'velocity': np.zeros(4), 'effort': np.zeros(4)}

    def build(value):
        arrays = dict(good, **{field: value})
        return arrays_to_joint_state(WHEELS, arrays['position'], arrays['velocity'],
                                     arrays['effort'], 0.0)

    with pytest.raises(MessageError, match=rf'^JointState\.{field}: expected 4 values, got 3$'):
        build(np.zeros(3))
    with pytest.raises(MessageError, match=rf'^JointState\.{field}: expected a 1-D array, '
                                           rf'got shape \(2, 2\)$'):
        build(np.zeros((2, 2)))
    with pytest.raises(MessageError, match=rf'^JointState\.{field}\[1\]: not finite \(nan\)$'):
        build([0.0, NAN, 0.0, 0.0])
    with pytest.raises(MessageError, match=rf'^JointState\.{field}\[0\]: not finite \(-inf\)$'):
        build([-INF, 0.0, 0.0, 0.0])


def test_arrays_to_joint_state_rejects_a_bad_stamp():
    with pytest.raises(MessageError, match=r'^JointState\.header\.stamp: negative time'):
        arrays_to_joint_state(WHEELS, np.zeros(4), np.zeros(4), None, -1.0)
    with pytest.raises(MessageError, match=r'^JointState\.header\.stamp: not finite \(nan\)$'):
        arrays_to_joint_state(WHEELS, np.zeros(4), np.zeros(4), None, NAN)


# --- Quaternions --------------------------------------------------------------------------

YAWS = [0.0, 0.3, -1.2, math.pi / 2, -math.pi / 2, 3.0, math.pi, -math.pi,
        3 * math.pi / 2, 2 * math.pi, -2 * math.pi, 5 * math.pi, 7.5, -7.5, 100.0]


@pytest.mark.parametrize('yaw', YAWS)
def test_yaw_to_quaternion_is_the_closed_form(yaw):
    q = yaw_to_quaternion(yaw)
    assert_python_floats(*q)
    assert q == (0.0, 0.0, pytest.approx(math.sin(yaw / 2), abs=1e-15),
                 pytest.approx(math.cos(yaw / 2), abs=1e-15))
    assert math.hypot(*q) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize('yaw', YAWS)
def test_quaternion_to_yaw_inverts_yaw_to_quaternion_up_to_wrapping(yaw):
    result = quaternion_to_yaw(yaw_to_quaternion(yaw))
    assert -math.pi <= result <= math.pi
    # Compare on the circle, so that +pi and -pi agree.
    assert abs(wrap(result - yaw)) < 1e-12


def test_quaternion_to_yaw_at_plus_and_minus_pi():
    assert abs(quaternion_to_yaw(yaw_to_quaternion(math.pi))) == pytest.approx(math.pi)
    assert abs(quaternion_to_yaw(yaw_to_quaternion(-math.pi))) == pytest.approx(math.pi)


@pytest.mark.parametrize('yaw', [0.3, -2.0, 3.1])
def test_yaw_and_yaw_plus_two_pi_are_opposite_quaternions_of_one_yaw(yaw):
    q = np.array(yaw_to_quaternion(yaw))
    q_wrapped = np.array(yaw_to_quaternion(yaw + 2 * math.pi))
    np.testing.assert_allclose(q_wrapped, -q, atol=1e-15)
    assert quaternion_to_yaw(q_wrapped) == pytest.approx(quaternion_to_yaw(q), abs=1e-12)


@pytest.mark.parametrize('scale', [3.7, 0.01, 1e-200, 1e200, -2.0])
@pytest.mark.parametrize('yaw', [0.0, 1.0, -2.5, math.pi / 2])
def test_quaternion_to_yaw_normalises(scale, yaw):
    x, y, z, w = yaw_to_quaternion(yaw)
    assert quaternion_to_yaw((scale * x, scale * y, scale * z, scale * w)) == \
        pytest.approx(yaw, abs=1e-12)
    msg = Quaternion(x=scale * x, y=scale * y, z=scale * z, w=scale * w)
    assert quaternion_to_yaw(msg) == pytest.approx(yaw, abs=1e-12)


def test_quaternion_to_yaw_of_a_non_normalised_message():
    # (0, 0, 1, 1) is a quarter turn scaled by sqrt(2).
    assert quaternion_to_yaw(Quaternion(x=0.0, y=0.0, z=1.0, w=1.0)) == \
        pytest.approx(math.pi / 2)
    assert quaternion_to_yaw(np.array([0.0, 0.0, -3.0, 3.0])) == pytest.approx(-math.pi / 2)


def test_quaternion_to_yaw_of_a_tilted_quaternion_is_the_zyx_yaw():
    roll, pitch, yaw = 0.3, -0.2, 1.1
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)
    assert quaternion_to_yaw(q) == pytest.approx(yaw)


def test_quaternion_to_yaw_rejects_a_zero_quaternion():
    with pytest.raises(MessageError, match=r'^Quaternion: zero quaternion, no orientation$'):
        quaternion_to_yaw(Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
    with pytest.raises(MessageError, match=r'^Quaternion: zero quaternion'):
        quaternion_to_yaw((0, 0, 0, 0))


@pytest.mark.parametrize('field', ['x', 'y', 'z', 'w'])
@pytest.mark.parametrize('bad', [NAN, INF])
def test_quaternion_to_yaw_rejects_non_finite(field, bad):
    msg = Quaternion()
    setattr(msg, field, bad)
    with pytest.raises(MessageError, match=rf'^Quaternion\.{field}: not finite \({bad!r}\)$'):
        quaternion_to_yaw(msg)
    values = [0.0, 0.0, 0.0, 1.0]
    values['xyzw'.index(field)] = bad
    with pytest.raises(MessageError, match=rf'^Quaternion\.{field}: not finite \({bad!r}\)$'):
        quaternion_to_yaw(values)


@pytest.mark.parametrize('q, match', [
    ((0.0, 0.0, 1.0), r'^Quaternion: expected 4 values, got 3$'),
    (np.eye(4)[:2], r'^Quaternion: expected a 1-D array, got shape \(2, 4\)$'),
])
def test_quaternion_to_yaw_rejects_bad_arrays(q, match):
    with pytest.raises(MessageError, match=match):
        quaternion_to_yaw(q)


@pytest.mark.parametrize('yaw, match', [
    (NAN, r'not finite \(nan\)$'), (INF, r'not finite \(inf\)$'),
    (-INF, r'not finite \(-inf\)$'), ('1.0', r'expected a real number, got str$'),
    (None, r'expected a real number, got NoneType$'), (True, r'expected a real number, got bool$'),
])
def test_yaw_to_quaternion_rejects_bad_yaws(yaw, match):
    with pytest.raises(MessageError, match=r'^Quaternion\.yaw: ' + match):
        yaw_to_quaternion(yaw)


# --- Stamps -------------------------------------------------------------------------------

@pytest.mark.parametrize('seconds, sec, nanosec', [
    (0.0, 0, 0),
    (0, 0, 0),
    (7, 7, 0),
    (1.5, 1, 500_000_000),
    (1e-9, 0, 1),
    (4e-10, 0, 0),
    (0.999999999, 0, 999_999_999),
    (1.9999999999, 2, 0),
    (0.9999999996, 1, 0),
    (41.99999999951, 42, 0),
    (2.0000000004, 2, 0),
    (123.000000001, 123, 1),
    (1_700_000_000.25, 1_700_000_000, 250_000_000),
    (float(2**31 - 1), 2**31 - 1, 0),
    (np.float64(2.5), 2, 500_000_000),
    (np.float32(0.5), 0, 500_000_000),
    (np.int64(3), 3, 0),
])
def test_seconds_to_time(seconds, sec, nanosec):
    stamp = seconds_to_time(seconds)
    assert isinstance(stamp, Time)
    assert (stamp.sec, stamp.nanosec) == (sec, nanosec)
    assert type(stamp.sec) is int and type(stamp.nanosec) is int
    assert 0 <= stamp.nanosec < 1_000_000_000


@pytest.mark.parametrize('seconds', [0.0, 1.5, 1e-9, 12.345678901, 1000.000000001, 86400.5])
def test_time_round_trip(seconds):
    stamp = seconds_to_time(seconds)
    assert time_to_seconds(stamp) == pytest.approx(seconds, abs=1e-12)
    again = seconds_to_time(time_to_seconds(stamp))
    assert (again.sec, again.nanosec) == (stamp.sec, stamp.nanosec)


def test_time_to_seconds():
    assert time_to_seconds(Time(sec=3, nanosec=250_000_000)) == 3.25
    assert time_to_seconds(Time()) == 0.0
    assert time_to_seconds(Time(sec=0, nanosec=999_999_999)) == pytest.approx(1.0 - 1e-9)
    assert time_to_seconds(2.5) == 2.5
    assert type(time_to_seconds(np.float64(2.5))) is float


@pytest.mark.parametrize('seconds, match', [
    (-1.0, r'negative time \(-1\.0 s\)$'),
    (-1e-12, r'negative time'),
    (NAN, r'not finite \(nan\)$'),
    (INF, r'not finite \(inf\)$'),
    (-INF, r'not finite \(-inf\)$'),
    (float(2**31), r'beyond the largest Time\.sec, 2147483647 \(2147483648\.0 s\)$'),
    (1e10, r'beyond the largest Time\.sec'),
    ('1.0', r'expected a real number, got str$'),
    (True, r'expected a real number, got bool$'),
    (None, r'expected a real number, got NoneType$'),
])
def test_seconds_to_time_rejects_bad_seconds(seconds, match):
    with pytest.raises(MessageError, match=r'^Time: ' + match):
        seconds_to_time(seconds)


@pytest.mark.parametrize('seconds', [-1.0, NAN, INF])
def test_time_to_seconds_rejects_bad_seconds(seconds):
    with pytest.raises(MessageError, match=r'^Time: (negative time|not finite)'):
        time_to_seconds(seconds)


@pytest.mark.parametrize('sec, nanosec, match', [
    (0, 1_000_000_000, r'^Time\.nanosec: expected an integer in \[0, 999999999\], '
                       r'got 1000000000$'),
    (0, -1, r'^Time\.nanosec: expected an integer in \[0, 999999999\], got -1$'),
    (-1, 0, r'^Time\.sec: expected an integer in \[0, 2147483647\], got -1$'),
    (1.5, 0, r'^Time\.sec: expected an integer'),
])
def test_malformed_times_are_rejected(sec, nanosec, match):
    stamp = Time()
    stamp.sec = sec  # possible: the setters only range-check with ROS_PYTHON_CHECK_FIELDS
    stamp.nanosec = nanosec
    with pytest.raises(MessageError, match=match):
        time_to_seconds(stamp)
    with pytest.raises(MessageError, match=match.replace('^Time', r'^Odometry\.header\.stamp')):
        pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, stamp)


# --- Odometry -----------------------------------------------------------------------------

def test_odometry_round_trip():
    pose = np.array([1.25, -0.5, 2.0])
    msg = pose_twist_to_odometry(pose, TWIST, 0.001)
    assert msg.header.frame_id == 'odom' and msg.child_frame_id == 'base_link'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 1_000_000)
    p = msg.pose.pose
    assert (p.position.x, p.position.y, p.position.z) == (1.25, -0.5, 0.0)
    assert (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) == \
        yaw_to_quaternion(2.0)
    assert_python_floats(p.position.x, p.position.y, p.orientation.z, p.orientation.w)
    np.testing.assert_array_equal(msg.pose.covariance, np.zeros(36))
    np.testing.assert_array_equal(msg.twist.covariance, np.zeros(36))
    pose_out, twist_out = odometry_to_arrays(serialized_round_trip(msg))
    np.testing.assert_allclose(pose_out, pose, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(twist_out, TWIST)
    assert pose_out.shape == twist_out.shape == (3,)


def test_odometry_twist_stays_in_the_child_frame():
    # The body twist is written as is, whatever the heading: no rotation into odom.
    msg = pose_twist_to_odometry([0.0, 0.0, math.pi / 2], [1.0, 0.0, 0.0], 0.0)
    t = msg.twist.twist
    assert (t.linear.x, t.linear.y, t.angular.z) == (1.0, 0.0, 0.0)


def test_odometry_wraps_the_yaw_and_reads_frames_as_given():
    msg = pose_twist_to_odometry([0.0, 0.0, 3 * math.pi / 2], TWIST, Time(sec=2),
                                 frame_id='map', child_frame_id='robot_1/base_link')
    assert msg.header.frame_id == 'map' and msg.child_frame_id == 'robot_1/base_link'
    pose_out, _ = odometry_to_arrays(msg)
    assert pose_out[2] == pytest.approx(-math.pi / 2)


def test_odometry_covariances():
    pose_cov = np.diag([0.01, 0.02, 1e6, 1e6, 1e6, 0.03])
    twist_cov = np.arange(36.0)
    msg = pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, 0.0, pose_covariance=pose_cov,
                                 twist_covariance=twist_cov)
    assert msg.pose.covariance.shape == (36,) and msg.pose.covariance.dtype == np.float64
    np.testing.assert_array_equal(msg.pose.covariance.reshape(6, 6), pose_cov)
    np.testing.assert_array_equal(msg.twist.covariance, twist_cov)
    twist_cov[0] = 99.0
    assert msg.twist.covariance[0] == 0.0, 'the covariance is copied'
    received = serialized_round_trip(msg)
    np.testing.assert_array_equal(received.pose.covariance.reshape(6, 6), pose_cov)


@pytest.mark.parametrize('which', ['pose', 'twist'])
def test_odometry_rejects_bad_covariances(which):
    def build(cov):
        return pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, 0.0,
                                      **{f'{which}_covariance': cov})

    with pytest.raises(MessageError, match=rf'^Odometry\.{which}\.covariance: expected shape '
                                           rf'\(6, 6\) or \(36,\), got \(6,\)$'):
        build(np.ones(6))
    with pytest.raises(MessageError, match=rf'^Odometry\.{which}\.covariance: expected shape '
                                           rf'\(6, 6\) or \(36,\), got \(3, 12\)$'):
        build(np.ones((3, 12)))
    cov = np.zeros((6, 6))
    cov[1, 2] = NAN
    with pytest.raises(MessageError, match=rf'^Odometry\.{which}\.covariance\[8\]: not finite '
                                           rf'\(nan\)$'):
        build(cov)
    with pytest.raises(MessageError, match=rf'^Odometry\.{which}\.covariance: expected numbers'):
        build(np.full(36, 'a'))


@pytest.mark.parametrize('index, field', [
    (0, r'pose\.position\.x'), (1, r'pose\.position\.y'), (2, r'pose\.orientation \(yaw\)'),
])
@pytest.mark.parametrize('bad', [NAN, INF])
def test_pose_twist_to_odometry_rejects_a_non_finite_pose(index, field, bad):
    pose = [0.0, 0.0, 0.0]
    pose[index] = bad
    with pytest.raises(MessageError, match=rf'^Odometry\.pose\.{field}: not finite '
                                           rf'\({bad!r}\)$'):
        pose_twist_to_odometry(pose, TWIST, 0.0)


@pytest.mark.parametrize('index, field', [(0, 'linear.x'), (1, 'linear.y'), (2, 'angular.z')])
def test_pose_twist_to_odometry_rejects_a_non_finite_twist(index, field):
    twist = [0.0, 0.0, 0.0]
    twist[index] = -INF
    with pytest.raises(MessageError, match=rf'^Odometry\.twist\.twist\.{field}: not finite '
                                           rf'\(-inf\)$'):
        pose_twist_to_odometry([0.0, 0.0, 0.0], twist, 0.0)


def test_pose_twist_to_odometry_rejects_bad_shapes_frames_and_stamps():
    with pytest.raises(MessageError, match=r'^Odometry\.pose: expected 3 values, got 2$'):
        pose_twist_to_odometry([0.0, 0.0], TWIST, 0.0)
    with pytest.raises(MessageError, match=r'^Odometry\.twist: expected 3 values, got 6$'):
        pose_twist_to_odometry([0.0, 0.0, 0.0], np.zeros(6), 0.0)
    with pytest.raises(MessageError, match=r'^Odometry\.pose: expected a 1-D array, '
                                           r'got shape \(1, 3\)$'):
        pose_twist_to_odometry(np.zeros((1, 3)), TWIST, 0.0)
    with pytest.raises(MessageError, match=r'^Odometry\.header\.frame_id: expected a non-empty '):
        pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, 0.0, frame_id='')
    with pytest.raises(MessageError, match=r'^Odometry\.child_frame_id: expected a non-empty '):
        pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, 0.0, child_frame_id=None)
    with pytest.raises(MessageError, match=r'^Odometry\.header\.stamp: negative time'):
        pose_twist_to_odometry([0.0, 0.0, 0.0], TWIST, -5.0)


def test_odometry_to_arrays_reads_a_non_normalised_orientation():
    msg = pose_twist_to_odometry([1.0, 2.0, 0.0], TWIST, 0.0)
    o = msg.pose.pose.orientation
    o.z, o.w = 2.0, -2.0  # a scaled quarter turn clockwise
    pose_out, _ = odometry_to_arrays(msg)
    assert pose_out[2] == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize('path, field', [
    ('pose.pose.position', 'x'), ('pose.pose.position', 'y'), ('pose.pose.position', 'z'),
    ('pose.pose.orientation', 'z'), ('pose.pose.orientation', 'w'),
    ('twist.twist.linear', 'x'), ('twist.twist.linear', 'z'), ('twist.twist.angular', 'x'),
    ('twist.twist.angular', 'z'),
])
def test_odometry_to_arrays_rejects_non_finite_fields(path, field):
    msg = pose_twist_to_odometry([1.0, 2.0, 0.5], TWIST, 0.0)
    target = msg
    for part in path.split('.'):
        target = getattr(target, part)
    setattr(target, field, NAN)
    with pytest.raises(MessageError,
                       match='^' + re.escape(f'Odometry.{path}.{field}: not finite (nan)') + '$'):
        odometry_to_arrays(msg)


def test_odometry_to_arrays_rejects_a_zero_quaternion_and_other_messages():
    msg = Odometry()
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(MessageError, match=r'^Odometry\.pose\.pose\.orientation: zero '
                                           r'quaternion'):
        odometry_to_arrays(msg)
    with pytest.raises(MessageError, match=r'^Odometry: expected a nav_msgs/msg/Odometry, got '
                                           r'Twist$'):
        odometry_to_arrays(Twist())


# --- The generated setters' own checks ---------------------------------------------------

def test_messages_pass_the_generated_field_checks():
    """Build every message with ROS_PYTHON_CHECK_FIELDS=1, where the setters type-check."""
    code = textwrap.dedent("""
        import numpy as np
        from builtin_interfaces.msg import Time
        import msg_adapters as m
        twist = np.array([1, 2, 3], dtype=np.int32)
        wheels = np.arange(4, dtype=np.float32)
        names = m.wheel_joint_names(4)
        m.array_to_twist(twist)
        m.array_to_twist_stamped(twist, 1.25)
        m.array_to_twist_stamped(twist, Time(sec=1, nanosec=2))
        m.array_to_float64_multi_array(wheels)
        m.arrays_to_joint_state(names, wheels, wheels, wheels, np.float64(1.5))
        m.arrays_to_joint_state(names, wheels, wheels, None, 2)
        m.pose_twist_to_odometry(twist, twist, 3.0, pose_covariance=np.eye(6, dtype=int),
                                 twist_covariance=list(range(36)))
        m.seconds_to_time(np.float32(1.5))
        print('ok')
    """)
    env = dict(os.environ, ROS_PYTHON_CHECK_FIELDS='1')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    result = subprocess.run([sys.executable, '-c', code], env=env, cwd=root,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'ok'


def test_update_joint_state_refills_in_place():
    """update_joint_state keeps the names and replaces stamp and arrays, checked."""
    msg = arrays_to_joint_state(WHEELS, [0.0] * 4, [0.0] * 4, [0.0] * 4, 0.0)
    same = update_joint_state(msg, [1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], None, 2.5)
    assert same is msg
    assert list(msg.name) == WHEELS
    assert list(msg.position) == [1.0, 2.0, 3.0, 4.0]
    assert list(msg.velocity) == [5.0, 6.0, 7.0, 8.0]
    assert list(msg.effort) == []
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 500_000_000)
    with pytest.raises(MessageError, match='JointState.velocity'):
        update_joint_state(msg, [0.0] * 4, [0.0, NAN, 0.0, 0.0], None, 3.0)
    assert list(msg.velocity) == [5.0, 6.0, 7.0, 8.0]
    assert msg.header.stamp.sec == 2
