"""
Fuzzing of every adapter of :mod:`msg_adapters` with hypothesis.

Every reader gets messages built from extreme values (NaN, +-Inf, +-1.797e308, subnormals,
-0.0), wrong lengths (0, n - 1, n + 1, 10^4), wrong, missing, duplicated and reordered joint
names and stamps at 0 and near the largest ``Time.sec``; every writer gets array-likes of every
kind (lists, tuples, numpy arrays of several dtypes, ``array.array``, strings, nested lists,
None, ...). Two properties for each:

- the function returns finite arrays (or messages) of the documented shape, or raises
  :class:`~msg_adapters.MessageError`, never any other exception;
- it returns exactly when the input is valid by the documented rules, and then its output
  equals an oracle computed here (the fields read by hand, the yaw by the atan2 formula on the
  scaled quaternion, stamps with exact fractions) and survives a writer -> CDR -> reader round
  trip.

Each input is drawn together with what the adapters must make of it (its floats, or None where
it must be refused), so the oracle follows from how the input was built, not from the code.
"""

import array
from fractions import Fraction
import math
import sys

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion, Twist, TwistStamped
from hypothesis import example, given, HealthCheck, settings, strategies as st
import msg_adapters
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

#: Reproducible and database-free: the same examples on every machine and every run.
FUZZ = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

NAN = float('nan')
INF = float('inf')
HUGE = 1.797e308
SEC_MAX = 2**31 - 1
#: The long length of the wrong-length classes.
LONG = 10_000
#: The value classes of the fuzzing: non-finite, huge, subnormal, signed zeros.
SPECIAL_FLOATS = (NAN, INF, -INF, HUGE, -HUGE, 1e308, -1e308, 5e-324, -5e-324, 1e-310,
                  2.2250738585072014e-308, -0.0, 0.0)
#: Objects that are no message and no array of numbers at all.
NOT_A_MESSAGE = (None, 0, 1.5, 'Twist', b'\x00', [1.0, 2.0, 3.0], {'linear': 1.0}, object())

special_floats = st.sampled_from(SPECIAL_FLOATS)
finite_floats = st.one_of(st.sampled_from([HUGE, -HUGE, 1e308, 5e-324, -0.0, 0.0]),
                          st.floats(allow_nan=False, allow_infinity=False),
                          st.floats(-10.0, 10.0))
any_floats = st.one_of(special_floats, st.floats(), st.floats(-10.0, 10.0))


def is_finite(values) -> bool:
    """Return whether every value of ``values`` is a finite float."""
    values = list(values)
    if len(values) > 16:
        return bool(np.isfinite(np.array(values, dtype=np.float64)).all())
    return all(math.isfinite(v) for v in values)


def same_floats(actual, expected) -> bool:
    """Return whether two float sequences are equal bit for bit (so -0.0 != 0.0)."""
    actual = np.array(actual, dtype=np.float64).reshape(-1)
    expected = np.array(expected, dtype=np.float64).reshape(-1)
    return (actual.shape == expected.shape
            and bool((actual.view(np.uint64) == expected.view(np.uint64)).all()))


def call(function, *args, **kwargs):
    """
    Return ``(True, result)``, or ``(False, error)`` for a :class:`MessageError`.

    Any other exception propagates and fails the test: the adapters' contract is that bad
    input raises MessageError only.
    """
    try:
        return True, function(*args, **kwargs)
    except MessageError as error:
        assert str(error), 'a MessageError without text'
        return False, error


def assert_float_array(value, shape):
    """Assert ``value`` is a finite float64 numpy array of ``shape``."""
    assert isinstance(value, np.ndarray), type(value)
    assert value.shape == shape and value.dtype == np.float64, (value.shape, value.dtype)
    assert np.isfinite(value).all(), value


def cdr_round_trip(msg):
    """Return ``msg`` serialized to CDR and back: what a subscriber would get."""
    return deserialize_message(serialize_message(msg), type(msg))


def wrap(angle: float) -> float:
    """Return ``angle`` wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def angle_gap(a: float, b: float) -> float:
    """Return the distance between two angles on the circle [rad]."""
    return abs(wrap(a - b))


# --- strategies of inputs with their expected reading -------------------------------------

@st.composite
def float_lists(draw, length, elements=any_floats):
    """Draw a list of ``length`` floats; a long one is a fill value and a few others."""
    if length <= 8:
        return draw(st.lists(elements, min_size=length, max_size=length))
    values = [draw(elements)] * length
    for _ in range(draw(st.integers(0, 3))):
        values[draw(st.integers(0, length - 1))] = draw(elements)
    return values


def lengths(n):
    """Return the strategy of lengths around ``n``: mostly ``n``, and 0, n - 1, n + 1, 10^4."""
    return st.one_of(st.just(n), st.sampled_from(sorted({0, max(n - 1, 0), n + 1, LONG})))


@st.composite
def array_likes(draw, n):
    """
    Draw ``(value, expected)``: an array-like meant as a vector of ``n`` numbers.

    ``expected`` is the list of floats an adapter must read from ``value`` when it wants a
    vector of exactly ``n`` (None where it must refuse it), and ``read`` (the floats, or None)
    for an adapter that takes any length: ``expected`` is ``read`` if the length is n.
    """
    size = draw(lengths(n))
    kind = draw(st.sampled_from(['list', 'tuple', 'float64', 'float32', 'longdouble', 'array',
                                 'ints', 'int64', 'uint8', 'float_with_ints', 'bool',
                                 'complex', 'strings', 'nested', 'scalar', 'none', 'object']))
    read = None
    if kind in ('ints', 'int64', 'uint8'):
        top = 255 if kind == 'uint8' else 2**53
        ints = draw(float_lists(size, st.integers(0 if kind == 'uint8' else -top, top)))
        value = (ints if kind == 'ints'
                 else np.array(ints, dtype=np.int64 if kind == 'int64' else np.uint8))
        read = [float(i) for i in ints]
    elif kind in ('list', 'tuple', 'float64', 'float32', 'longdouble', 'array',
                  'float_with_ints'):
        floats = draw(float_lists(size))
        if kind == 'list':
            value = floats
        elif kind == 'tuple':
            value = tuple(floats)
        elif kind == 'float64':
            value = np.array(floats)
        elif kind == 'longdouble':
            value = np.array(floats, dtype=np.longdouble)
        elif kind == 'array':
            value = array.array('d', floats)
        elif kind == 'float_with_ints':
            value = [int(v) if math.isfinite(v) and abs(v) < 2**53 and v == int(v) else v
                     for v in floats]
            floats = [float(v) for v in value]
        else:
            with np.errstate(over='ignore'):
                value = np.array(floats, dtype=np.float32)
            floats = [float(v) for v in value]
        read = floats
    else:
        floats = draw(float_lists(min(size, 8), finite_floats))
        value = {
            'bool': np.ones(size, dtype=bool),
            'complex': np.array(floats, dtype=complex),
            'strings': [str(v) for v in floats] or ['1.0'],
            'nested': [floats],
            'scalar': floats[0] if floats else 1.0,
            'none': None,
            'object': floats + [None],
        }[kind]
    if read is not None and not is_finite(read):
        read = None
    expected = read if read is not None and len(read) == n else None
    return value, expected, read


def exact_stamp(value):
    """
    Return the ``(sec, nanosec)`` a stamp must give, None if it must be refused, or ``'?'``.

    ``'?'`` marks a stamp within a nanosecond of 2**31 s, where rounding may go either way.
    Seconds round to the nearest nanosecond (computed exactly with fractions).
    """
    if isinstance(value, Time):
        if 0 <= value.sec <= SEC_MAX and value.nanosec < 10**9:
            return value.sec, value.nanosec
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return None
    exact = Fraction(value)
    if exact < 0:
        return None
    nanoseconds = round(exact * 10**9)
    if abs(exact - (SEC_MAX + 1)) <= Fraction(1, 10**9):
        return '?'
    sec, nanosec = divmod(nanoseconds, 10**9)
    return (sec, nanosec) if sec <= SEC_MAX else None


def stamp_close(stamp: Time, fields) -> bool:
    """Return whether a written stamp is ``fields`` = (sec, nanosec), to one nanosecond."""
    return abs(stamp.sec * 10**9 + stamp.nanosec - (fields[0] * 10**9 + fields[1])) <= 1


def time_message(sec, nanosec):
    """Return a ``builtin_interfaces/Time``; the fields are int32 and uint32."""
    return Time(sec=sec, nanosec=nanosec)


stamps = st.one_of(
    st.builds(time_message, st.one_of(st.integers(0, SEC_MAX), st.integers(-2**31, -1),
                                      st.sampled_from([0, SEC_MAX])),
              st.one_of(st.integers(0, 10**9 - 1), st.integers(10**9, 2**32 - 1))),
    st.floats(0.0, float(SEC_MAX) + 2.0),
    st.sampled_from([0.0, -0.0, 1.9999999999, 0.9999999995, float(SEC_MAX),
                     SEC_MAX + 0.4999999, SEC_MAX + 0.9999999999, 2.0**31, 1e-320, -1e-9,
                     5e-324]),
    special_floats,
    st.integers(-10, 2**32),
    st.sampled_from([True, '1.0', None, [1.0], 1j]),
)
#: With Python ints beyond the float range (Reals the stamp functions must refuse as such);
#: the writers share their check, so only the stamp functions get them.
stamps_and_big_ints = st.one_of(stamps, st.sampled_from([10**400, -(10**400)]))


def expected_frame(frame_id):
    """Return whether ``frame_id`` is a frame id the writers must accept."""
    return isinstance(frame_id, str) and frame_id != ''


#: Text a ROS string field carries through CDR (no NUL, no lone surrogate).
ros_text = st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00')
frame_ids = st.one_of(st.sampled_from(['base_link', 'odom', '', 'a b', 'ü/ß']),
                      st.text(ros_text, max_size=8),
                      st.sampled_from([None, 0, b'odom', ['odom']]))


# --- the inventory ----------------------------------------------------------------------

#: Every public function of msg_adapters and the test below that fuzzes it.
FUZZED = {
    'array_to_float64_multi_array': 'test_array_to_float64_multi_array',
    'array_to_twist': 'test_array_to_twist',
    'array_to_twist_stamped': 'test_array_to_twist_stamped',
    'arrays_to_joint_state': 'test_arrays_to_joint_state',
    'float64_multi_array_to_array': 'test_float64_multi_array_to_array',
    'joint_state_to_arrays': 'test_joint_state_to_arrays',
    'odometry_to_arrays': 'test_odometry_to_arrays',
    'pose_twist_to_odometry': 'test_pose_twist_to_odometry',
    'quaternion_to_yaw': 'test_quaternion_to_yaw',
    'seconds_to_time': 'test_seconds_to_time',
    'time_to_seconds': 'test_time_to_seconds',
    'twist_stamped_to_array': 'test_twist_stamped_to_array',
    'twist_to_array': 'test_twist_to_array',
    'update_joint_state': 'test_update_joint_state',
    'wheel_joint_names': 'test_wheel_joint_names',
    'yaw_to_quaternion': 'test_yaw_to_quaternion',
}


def test_every_public_adapter_is_fuzzed():
    """Each function of ``msg_adapters.__all__`` has a fuzz test here (a new one must too)."""
    public = {name for name in msg_adapters.__all__ if name != 'MessageError'}
    assert public == set(FUZZED)
    for test in FUZZED.values():
        assert callable(globals()[test])


# --- readers ----------------------------------------------------------------------------

def twist_message(fields, cls=Twist):
    """Return a Twist (or TwistStamped) with ``fields`` = (lx, ly, lz, ax, ay, az)."""
    msg = cls()
    twist = msg if cls is Twist else msg.twist
    (twist.linear.x, twist.linear.y, twist.linear.z,
     twist.angular.x, twist.angular.y, twist.angular.z) = fields
    return msg


six_floats = st.tuples(*[any_floats] * 6)


@FUZZ
@given(fields=six_floats, wrong=st.one_of(st.none(), st.sampled_from(NOT_A_MESSAGE)))
@example(fields=(HUGE, HUGE, 0.0, 0.0, 0.0, -0.0), wrong=None)
def test_twist_to_array(fields, wrong):
    """A Twist reads as [linear.x, linear.y, angular.z] iff all six fields are finite."""
    msg = twist_message(fields)
    ok, result = call(twist_to_array, msg)
    assert ok == is_finite(fields), (fields, result)
    if ok:
        assert_float_array(result, (3,))
        assert same_floats(result, (fields[0], fields[1], fields[5]))
        result[0] = 123.0
        assert same_floats([msg.linear.x], [fields[0]]), 'the array shares the message'
    assert not call(twist_to_array, twist_message(fields, TwistStamped))[0]
    if wrong is not None:
        assert not call(twist_to_array, wrong)[0]


@FUZZ
@given(fields=six_floats, stamp=st.builds(time_message, st.integers(-2**31, SEC_MAX),
                                          st.integers(0, 2**32 - 1)),
       frame=st.text(ros_text, max_size=4))
def test_twist_stamped_to_array(fields, stamp, frame):
    """A TwistStamped reads as its twist, whatever its header holds."""
    msg = twist_message(fields, TwistStamped)
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    ok, result = call(twist_stamped_to_array, msg)
    assert ok == is_finite(fields), (fields, result)
    if ok:
        assert_float_array(result, (3,))
        assert same_floats(result, (fields[0], fields[1], fields[5]))
    assert not call(twist_stamped_to_array, twist_message(fields))[0]


@st.composite
def joint_states(draw):
    """
    Draw ``(msg, expected_names, expected)`` for :func:`joint_state_to_arrays`.

    ``expected`` is (positions, velocities, efforts or None), or None where the message or the
    expected names must be refused.
    """
    n = draw(st.integers(1, 6))
    expected_names = wheel_joint_names(n)
    bad_expected = draw(st.sampled_from([None] * 6 + ['duplicate', 'empty', 'not_str', 'str']))
    if bad_expected == 'duplicate' and n >= 2:
        expected_names = expected_names[:-1] + expected_names[:1]
    elif bad_expected == 'empty':
        expected_names = expected_names[:-1] + ['']
    elif bad_expected == 'not_str':
        expected_names = expected_names[:-1] + [7]
    elif bad_expected == 'str':
        expected_names = 'wheel_1'
    else:
        bad_expected = None
    names = list(wheel_joint_names(n))
    naming = draw(st.sampled_from(['right'] * 6 + ['reordered', 'missing', 'extra',
                                                   'duplicated', 'renamed', 'empty', 'long']))
    if naming == 'reordered' and n >= 2:
        permutation = draw(st.permutations(range(n)).filter(lambda p: list(p) != sorted(p)))
        names = [names[i] for i in permutation]
    elif naming == 'missing':
        names = names[:-1]
    elif naming == 'extra':
        names = names + [f'wheel_{n + 1}']
    elif naming == 'duplicated' and n >= 2:
        names = names[:-1] + names[:1]
    elif naming == 'renamed':
        names[draw(st.integers(0, n - 1))] = draw(st.sampled_from(['wheel_0', 'Wheel_1', '',
                                                                   'wheel_1 ', 'w']))
    elif naming == 'empty':
        names = []
    elif naming == 'long':
        names = [f'wheel_{i}' for i in range(1, LONG + 1)]
    else:
        naming = 'right'
    position = draw(float_lists(draw(lengths(n))))
    velocity = draw(float_lists(draw(lengths(n))))
    effort = draw(st.one_of(st.just([]), float_lists(draw(lengths(n)))))
    msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
    msg.header.stamp = draw(st.builds(time_message, st.integers(-2**31, SEC_MAX),
                                      st.integers(0, 2**32 - 1)))
    valid = (bad_expected is None and names == wheel_joint_names(n)
             and len(position) == n and is_finite(position)
             and len(velocity) == n and is_finite(velocity)
             and len(effort) in (0, n) and is_finite(effort))
    expected = (position, velocity, effort or None) if valid else None
    return msg, expected_names, expected, naming if bad_expected is None else 'bad_expected'


@FUZZ
@given(case=joint_states())
def test_joint_state_to_arrays(case):
    """
    A JointState reads iff its names are the expected ones, in order, and the arrays fit.

    The documented rule is an exact match of ``name`` with ``expected_names``: a reordered
    message is refused (naming the order), not reordered; position and velocity hold one
    finite value per name and effort none or one per name.
    """
    msg, expected_names, expected, naming = case
    ok, result = call(joint_state_to_arrays, msg, expected_names)
    assert ok == (expected is not None), (naming, result)
    if not ok:
        if naming == 'reordered':
            assert 'order' in str(result), result
        return
    positions, velocities, efforts = result
    n = len(expected_names)
    assert_float_array(positions, (n,))
    assert_float_array(velocities, (n,))
    assert same_floats(positions, expected[0]) and same_floats(velocities, expected[1])
    if expected[2] is None:
        assert efforts is None
    else:
        assert_float_array(efforts, (n,))
        assert same_floats(efforts, expected[2])
    positions[0] = velocities[0] = 99.0
    assert same_floats(msg.position, expected[0]) and same_floats(msg.velocity, expected[1])


@FUZZ
@given(n=st.integers(0, 6), data=st.data())
def test_float64_multi_array_to_array(n, data):
    """Float64MultiArray data reads iff it is expected_length finite values at offset 0."""
    values = data.draw(float_lists(data.draw(lengths(n))))
    offset = data.draw(st.sampled_from([0] * 5 + [1, 2**32 - 1]))
    msg = Float64MultiArray(data=values)
    msg.layout.data_offset = offset
    length = data.draw(st.one_of(st.just(n), st.just(len(values)),
                                 st.sampled_from([-1, 10**30, True, 4.0, '4', None]),
                                 st.builds(np.int64, st.just(len(values)))))
    valid_length = (isinstance(length, (int, np.integer)) and not isinstance(length, bool)
                    and length >= 0)
    valid = valid_length and offset == 0 and len(values) == length and is_finite(values)
    ok, result = call(float64_multi_array_to_array, msg, length)
    assert ok == valid, (length, offset, len(values), result)
    if ok:
        assert_float_array(result, (len(values),))
        assert same_floats(result, values)
        if len(values):
            result[0] = 1.0
            assert same_floats(msg.data[:1], values[:1])
    assert not call(float64_multi_array_to_array, Twist(), n)[0]


def yaw_oracle(x, y, z, w):
    """
    Return the ZYX yaw of the quaternion (x, y, z, w), any nonzero finite scale, and its quality.

    The quaternion is first divided by its largest magnitude (so neither overflow nor
    subnormal precision matters), then yaw = atan2(2 (w z + x y), w² + x² - y² - z²), the
    form that needs no unit norm. The quality is |(numerator, denominator)| / |q|² = cos of
    the pitch: near 0 the yaw is ill-defined (gimbal lock) and is not compared.
    """
    scale = max(abs(x), abs(y), abs(z), abs(w))
    x, y, z, w = (Fraction(c) / Fraction(scale) for c in (x, y, z, w))
    numerator = 2 * (w * z + x * y)
    denominator = w * w + x * x - y * y - z * z
    norm2 = x * x + y * y + z * z + w * w
    quality = math.hypot(float(numerator), float(denominator)) / float(norm2)
    return math.atan2(float(numerator), float(denominator)), quality


#: Magnitudes at which a unit quaternion is scaled: the yaw must not depend on the scale.
SCALES = (5e-324, 1e-320, 1e-310, 2.2250738585072014e-308, 1e-300, 1e-10, 1.0, 1e10, 1e300,
          1e308, HUGE)


@st.composite
def quaternions(draw):
    """Draw the four floats (x, y, z, w) of a quaternion: arbitrary, planar or scaled."""
    kind = draw(st.sampled_from(['any', 'planar', 'scaled', 'scaled_planar']))
    if kind == 'any':
        return draw(st.tuples(*[any_floats] * 4))
    if kind == 'planar':
        return (0.0, 0.0, draw(any_floats), draw(any_floats))
    scale = draw(st.sampled_from(SCALES))
    if kind == 'scaled_planar':
        yaw = draw(st.floats(-math.pi, math.pi))
        unit = (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
    else:
        unit = draw(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
            lambda q: math.hypot(*q) > 0.1))
        norm = math.hypot(*unit)
        unit = tuple(c / norm for c in unit)
    return tuple(c * scale for c in unit)


def check_yaw(q, yaw):
    """Assert ``yaw`` is the oracle's yaw of the floats ``q`` (where the yaw is defined)."""
    assert isinstance(yaw, float) and -math.pi <= yaw <= math.pi, yaw
    expected, quality = yaw_oracle(*q)
    if quality > 1e-6:
        assert angle_gap(yaw, expected) <= 1e-9 / quality, (q, yaw, expected)


@FUZZ
@given(q=quaternions(), as_message=st.booleans(),
       wrong=st.sampled_from([None, [1.0, 0.0, 0.0], [0.0] * 5, 'wxyz', [[0.0, 0.0, 0.0, 1.0]],
                              np.ones(4, dtype=bool), Twist()]))
@example(q=(0.0, 0.0, HUGE, HUGE), as_message=False, wrong=None)
@example(q=(0.0, 0.0, 5e-324, 5e-324), as_message=True, wrong=None)
def test_quaternion_to_yaw(q, as_message, wrong):
    """
    The yaw of any finite nonzero quaternion, at any scale, is the atan2 formula's.

    Covers a Quaternion message and a sequence of four; zero, non-finite and malformed
    quaternions are refused.
    """
    value = Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]) if as_message else list(q)
    valid = is_finite(q) and any(c != 0.0 for c in q)
    ok, yaw = call(quaternion_to_yaw, value)
    assert ok == valid, (q, yaw)
    if ok:
        check_yaw(q, yaw)
    if wrong is not None:
        assert not call(quaternion_to_yaw, wrong)[0]


@st.composite
def odometry_messages(draw):
    """Draw an Odometry message with fuzzed pose, orientation and twist, and its fields."""
    position = draw(st.tuples(*[any_floats] * 3))
    q = draw(quaternions())
    twist = draw(six_floats)
    msg = Odometry()
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = position
    o = pose.orientation
    o.x, o.y, o.z, o.w = q
    twist_message_fields = msg.twist.twist
    (twist_message_fields.linear.x, twist_message_fields.linear.y,
     twist_message_fields.linear.z, twist_message_fields.angular.x,
     twist_message_fields.angular.y, twist_message_fields.angular.z) = twist
    msg.header.frame_id = draw(st.sampled_from(['odom', '']))
    msg.pose.covariance = draw(float_lists(36))
    return msg, position, q, twist


def odometry_with(q):
    """Return ``(msg, position, q, twist)`` of an Odometry at rest with orientation ``q``."""
    msg = Odometry()
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg, (0.0, 0.0, 0.0), q, (0.0,) * 6


@FUZZ
@given(case=odometry_messages())
@example(case=odometry_with((0.0, 0.0, HUGE, HUGE)))
@example(case=odometry_with((0.0, 0.0, 5e-324, 5e-324)))
def test_odometry_to_arrays(case):
    """Odometry reads iff position, orientation and twist are finite and q is nonzero."""
    msg, position, q, twist = case
    valid = (is_finite(position) and is_finite(q) and any(c != 0.0 for c in q)
             and is_finite(twist))
    ok, result = call(odometry_to_arrays, msg)
    assert ok == valid, (position, q, twist, result)
    if ok:
        pose, body = result
        assert_float_array(pose, (3,))
        assert_float_array(body, (3,))
        assert same_floats(pose[:2], position[:2])
        check_yaw(q, float(pose[2]))
        assert same_floats(body, (twist[0], twist[1], twist[5]))
    assert not call(odometry_to_arrays, twist_message(twist))[0]


@FUZZ
@given(stamp=stamps_and_big_ints)
def test_time_to_seconds(stamp):
    """A Time reads as sec + nanosec / 1e9; seconds come back as given, if finite and >= 0."""
    ok, seconds = call(time_to_seconds, stamp)
    if isinstance(stamp, Time):
        valid = 0 <= stamp.sec <= SEC_MAX and stamp.nanosec < 10**9
        exact = Fraction(stamp.sec) + Fraction(stamp.nanosec, 10**9) if valid else None
    else:
        valid = (isinstance(stamp, (int, float)) and not isinstance(stamp, bool)
                 and abs(stamp) <= sys.float_info.max and math.isfinite(stamp) and stamp >= 0)
        exact = Fraction(stamp) if valid else None
    assert ok == valid, (stamp, seconds)
    if ok:
        assert type(seconds) is float and math.isfinite(seconds) and seconds >= 0.0
        # One rounding of the exact value, or two (the sum of two rounded terms).
        assert abs(Fraction(seconds) - exact) <= 2 * Fraction(math.ulp(float(exact))), stamp


# --- writers ----------------------------------------------------------------------------

def check_twist_fields(twist: Twist, expected) -> None:
    """Assert a written Twist holds ``expected`` = [v, v_n, omega], other fields zero."""
    fields = (twist.linear.x, twist.linear.y, twist.angular.z)
    assert all(type(f) is float for f in fields), [type(f) for f in fields]
    assert same_floats(fields, expected)
    assert (twist.linear.z, twist.angular.x, twist.angular.y) == (0.0, 0.0, 0.0)


@FUZZ
@given(case=array_likes(3))
@example(case=([-0.0, HUGE, -5e-324], [-0.0, HUGE, -5e-324], [-0.0, HUGE, -5e-324]))
@example(case=(np.array([1.0, 2.0, 3.0], dtype=np.longdouble), [1.0, 2.0, 3.0],
               [1.0, 2.0, 3.0]))
def test_array_to_twist(case):
    """A body twist writes iff it is 3 finite numbers; Twist -> CDR -> array gives it back."""
    value, expected, _ = case
    ok, msg = call(array_to_twist, value)
    assert ok == (expected is not None), (value, msg)
    if ok:
        check_twist_fields(msg, expected)
        assert same_floats(twist_to_array(cdr_round_trip(msg)), expected)


LONGDOUBLE = (np.array([0.5, -0.25, 2.0], dtype=np.longdouble), [0.5, -0.25, 2.0],
              [0.5, -0.25, 2.0])


@FUZZ
@given(case=array_likes(3), stamp=stamps, frame=frame_ids)
@example(case=LONGDOUBLE, stamp=1.5, frame='base_link')
def test_array_to_twist_stamped(case, stamp, frame):
    """A stamped body twist writes iff twist, stamp and frame are valid; it round-trips."""
    value, expected, _ = case
    stamp_fields = exact_stamp(stamp)
    ok, msg = call(array_to_twist_stamped, value, stamp, frame)
    if stamp_fields != '?':
        valid = expected is not None and stamp_fields is not None and expected_frame(frame)
        assert ok == valid, (value, stamp, frame, msg)
    if ok:
        check_twist_fields(msg.twist, expected)
        back = cdr_round_trip(msg)
        assert same_floats(twist_stamped_to_array(back), expected)
        assert back.header.frame_id == frame
        if stamp_fields != '?':
            assert stamp_close(back.header.stamp, stamp_fields)


@FUZZ
@given(yaw=st.one_of(any_floats, st.floats(-1e6, 1e6), st.integers(-10, 10),
                     st.sampled_from([10**400, True, '0.5', None, [0.5], 0.5j])))
def test_yaw_to_quaternion(yaw):
    """A finite yaw gives the unit quaternion (0, 0, sin(yaw/2), cos(yaw/2)); it round-trips."""
    valid = (isinstance(yaw, (int, float)) and not isinstance(yaw, bool)
             and abs(yaw) <= sys.float_info.max and math.isfinite(yaw))
    ok, q = call(yaw_to_quaternion, yaw)
    assert ok == valid, (yaw, q)
    if ok:
        assert isinstance(q, tuple) and len(q) == 4 and all(type(c) is float for c in q)
        assert q[:2] == (0.0, 0.0) and is_finite(q)
        half = np.float64(yaw) / 2.0
        assert abs(q[2] - float(np.sin(half))) <= 1e-15
        assert abs(q[3] - float(np.cos(half))) <= 1e-15
        if abs(yaw) <= 1e6:
            assert angle_gap(quaternion_to_yaw(q), float(yaw)) <= 1e-9


@st.composite
def covariances(draw):
    """Draw ``(value, expected)``: a covariance argument and its 36 floats (None: refused)."""
    kind = draw(st.sampled_from(['none', 'flat', 'square', 'short', 'long', 'wrong_shape',
                                 'strings']))
    if kind == 'none':
        return None, 'absent'
    values = draw(float_lists(36))
    expected = values if is_finite(values) else None
    if kind == 'flat':
        return values, expected
    if kind == 'square':
        return np.array(values).reshape(6, 6), expected
    if kind == 'short':
        return values[:35], None
    if kind == 'long':
        return values + [0.0], None
    if kind == 'wrong_shape':
        return np.array(values).reshape(4, 9), None
    return [str(v) for v in values], None


@FUZZ
@given(pose=array_likes(3), twist=array_likes(3), stamp=stamps, frame=frame_ids,
       child=frame_ids, pose_cov=covariances(), twist_cov=covariances())
@example(pose=LONGDOUBLE, twist=LONGDOUBLE, stamp=1.5, frame='odom', child='base_link',
         pose_cov=(None, 'absent'), twist_cov=(None, 'absent'))
def test_pose_twist_to_odometry(pose, twist, stamp, frame, child, pose_cov, twist_cov):
    """Odometry writes iff every argument is valid; Odometry -> CDR -> arrays gives it back."""
    (pose_value, pose_expected, _), (twist_value, twist_expected, _) = pose, twist
    stamp_fields = exact_stamp(stamp)
    ok, msg = call(pose_twist_to_odometry, pose_value, twist_value, stamp, frame, child,
                   pose_cov[0], twist_cov[0])
    if stamp_fields == '?':
        return
    valid = (pose_expected is not None and twist_expected is not None
             and stamp_fields is not None and expected_frame(frame) and expected_frame(child)
             and pose_cov[1] is not None and twist_cov[1] is not None)
    assert ok == valid, (pose_value, twist_value, stamp, frame, child, msg)
    if not ok:
        return
    written = msg.pose.pose.position
    assert all(type(f) is float for f in (written.x, written.y)), type(written.x)
    check_twist_fields(msg.twist.twist, twist_expected)
    back = cdr_round_trip(msg)
    position, orientation = back.pose.pose.position, back.pose.pose.orientation
    assert same_floats((position.x, position.y, position.z), pose_expected[:2] + [0.0])
    yaw = pose_expected[2]
    assert (orientation.x, orientation.y) == (0.0, 0.0)
    assert abs(math.hypot(orientation.z, orientation.w) - 1.0) <= 1e-15
    pose_read, twist_read = odometry_to_arrays(back)
    if abs(yaw) <= 1e6:
        assert angle_gap(pose_read[2], yaw) <= 1e-9
    assert same_floats(twist_read, twist_expected)
    check_twist_fields(back.twist.twist, twist_expected)
    assert (back.header.frame_id, back.child_frame_id) == (frame, child)
    assert stamp_close(back.header.stamp, stamp_fields)
    for cov, written in ((pose_cov, back.pose.covariance), (twist_cov, back.twist.covariance)):
        assert same_floats(written, [0.0] * 36 if cov[1] == 'absent' else cov[1])


@FUZZ
@given(t=stamps_and_big_ints)
@example(t=SEC_MAX + 0.9999999999)
@example(t=1.9999999999)
def test_seconds_to_time(t):
    """Seconds write as sec = floor, nanosec rounded (carried), iff finite, >= 0, < 2**31."""
    expected = exact_stamp(t) if not isinstance(t, Time) else None
    ok, msg = call(seconds_to_time, t)
    if expected == '?':
        return
    assert ok == (expected is not None), (t, msg)
    if ok:
        assert isinstance(msg, Time)
        # The exact nearest nanosecond, or one off where t * 1e9 itself is rounded.
        got = msg.sec * 10**9 + msg.nanosec
        assert abs(got - (expected[0] * 10**9 + expected[1])) <= 1, (t, msg)
        assert 0 <= msg.nanosec < 10**9 and 0 <= msg.sec <= SEC_MAX
        back = time_to_seconds(cdr_round_trip(msg))
        assert abs(back - float(t)) <= 1e-9 + 2 * math.ulp(float(t)), (t, back)


@st.composite
def name_lists(draw):
    """Draw ``(names, valid)``: joint names for a writer, valid iff distinct non-empty str."""
    kind = draw(st.sampled_from(['wheels'] * 4 + ['text', 'duplicate', 'empty_name',
                                                  'not_str', 'str', 'none', 'no_names']))
    n = draw(st.integers(1, 6))
    if kind == 'wheels':
        return wheel_joint_names(n), True
    if kind == 'text':
        names = draw(st.lists(st.text(ros_text, min_size=1, max_size=6), min_size=1,
                              max_size=6, unique=True))
        return names, True
    if kind == 'duplicate':
        return ['wheel_1'] * (n + 1), False
    if kind == 'empty_name':
        return wheel_joint_names(n) + [''], False
    if kind == 'not_str':
        return wheel_joint_names(n) + [3], False
    if kind == 'str':
        return 'wheel_1', False
    if kind == 'none':
        return None, False
    return [], True


@FUZZ
@given(names=name_lists(), data=st.data(), stamp=stamps)
def test_arrays_to_joint_state(names, data, stamp):
    """A JointState writes iff names and arrays are valid; it reads back the same values."""
    names, names_ok = names
    n = len(names) if names_ok else 4
    positions, pos_expected, _ = data.draw(array_likes(n))
    velocities, vel_expected, _ = data.draw(array_likes(n))
    efforts, eff_expected, _ = data.draw(st.one_of(st.just((None, 'absent', None)),
                                                   array_likes(n)))
    stamp_fields = exact_stamp(stamp)
    ok, msg = call(arrays_to_joint_state, names, positions, velocities, efforts, stamp)
    if stamp_fields == '?':
        return
    valid = (names_ok and pos_expected is not None and vel_expected is not None
             and eff_expected is not None and stamp_fields is not None)
    assert ok == valid, (names, positions, velocities, efforts, stamp, msg)
    if ok:
        back = cdr_round_trip(msg)
        assert list(back.name) == list(names)
        assert stamp_close(back.header.stamp, stamp_fields)
        read = joint_state_to_arrays(back, names)
        assert same_floats(read[0], pos_expected) and same_floats(read[1], vel_expected)
        if eff_expected == 'absent':
            assert read[2] is None
        else:
            assert same_floats(read[2], eff_expected)


def joint_state_fields(msg):
    """Return every field of a JointState as plain values, to compare before and after."""
    return (list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort),
            msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)


@FUZZ
@given(n=st.integers(1, 6), data=st.data(), stamp=stamps)
def test_update_joint_state(n, data, stamp):
    """Refilling a JointState: all replaced if everything is valid, nothing changed if not."""
    msg = arrays_to_joint_state(wheel_joint_names(n), [1.0] * n, [2.0] * n, [3.0] * n, 7.5)
    before = joint_state_fields(msg)
    positions, pos_expected, _ = data.draw(array_likes(n))
    velocities, vel_expected, _ = data.draw(array_likes(n))
    efforts, eff_expected, _ = data.draw(st.one_of(st.just((None, 'absent', None)),
                                                   array_likes(n)))
    stamp_fields = exact_stamp(stamp)
    ok, result = call(update_joint_state, msg, positions, velocities, efforts, stamp)
    if not ok:
        assert joint_state_fields(msg) == before, 'a refused update changed the message'
    if stamp_fields == '?':
        return
    valid = (pos_expected is not None and vel_expected is not None
             and eff_expected is not None and stamp_fields is not None)
    assert ok == valid, (positions, velocities, efforts, stamp, result)
    if ok:
        assert result is msg
        back = cdr_round_trip(msg)
        assert list(back.name) == wheel_joint_names(n)
        assert stamp_close(back.header.stamp, stamp_fields)
        read = joint_state_to_arrays(back, wheel_joint_names(n))
        assert same_floats(read[0], pos_expected) and same_floats(read[1], vel_expected)
        assert (read[2] is None) if eff_expected == 'absent' else same_floats(read[2],
                                                                              eff_expected)
    assert not call(update_joint_state, Twist(), [0.0] * n, [0.0] * n, None, 0.0)[0]


@FUZZ
@given(n=st.sampled_from([0, 1, 3, 4, 5, LONG]), data=st.data())
def test_array_to_float64_multi_array(n, data):
    """A wheel vector of any length writes iff finite numbers; it reads back the same."""
    value, _, read = data.draw(array_likes(n))
    ok, msg = call(array_to_float64_multi_array, value)
    assert ok == (read is not None), (value, msg)
    if ok:
        size = len(read)
        assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [('wheel', size, size)]
        assert msg.layout.data_offset == 0
        back = cdr_round_trip(msg)
        assert same_floats(float64_multi_array_to_array(back, size), read)


@FUZZ
@given(count=st.one_of(st.integers(-3, 12), st.sampled_from([LONG, True, False, 4.0, '4',
                                                            None, np.int64(4), np.uint8(3)])))
def test_wheel_joint_names(count):
    """``wheel_joint_names(n)`` is wheel_1..wheel_n for an integer n >= 1, refused otherwise."""
    valid = (isinstance(count, (int, np.integer)) and not isinstance(count, (bool, np.bool_))
             and count >= 1)
    ok, names = call(wheel_joint_names, count)
    assert ok == valid, (count, names)
    if ok:
        assert names == [f'wheel_{i}' for i in range(1, int(count) + 1)]


# --- the defects found, as plain reproductions --------------------------------------------

@pytest.mark.parametrize('scale', [HUGE, 1e308 * 1.5, 5e-324, 1e-323])
def test_planar_quaternion_yaw_does_not_depend_on_its_scale(scale):
    """(0, 0, s, s) is a quarter turn for every finite s > 0 (the doc: need not be unit)."""
    q = (0.0, 0.0, scale, scale)
    assert angle_gap(quaternion_to_yaw(q), math.pi / 2.0) <= 1e-12, q


@pytest.mark.parametrize('writer', ['array_to_twist', 'array_to_twist_stamped',
                                    'pose_twist_to_odometry'])
def test_long_double_arrays_write_what_they_hold(writer):
    """A float128 array holding float64 values is written as Python floats; it survives CDR."""
    values = np.array([0.5, -0.25, 2.0], dtype=np.longdouble)
    if writer == 'array_to_twist':
        twist = array_to_twist(values)
    elif writer == 'array_to_twist_stamped':
        twist = array_to_twist_stamped(values, 0.0).twist
    else:
        twist = pose_twist_to_odometry([0.0, 0.0, 0.0], values, 0.0).twist.twist
    fields = [twist.linear.x, twist.linear.y, twist.angular.z]
    assert [type(f) for f in fields] == [float] * 3
    assert twist_to_array(cdr_round_trip(twist)).tolist() == [0.5, -0.25, 2.0]


@pytest.mark.parametrize('function', [time_to_seconds, seconds_to_time, yaw_to_quaternion])
def test_integer_too_large_for_a_float_is_a_message_error(function):
    """A Python int beyond the float range is a Real: refused as MessageError, nothing else."""
    with pytest.raises(MessageError):
        function(10**400)
