"""
Body twists and planar orientations: ``Twist``, ``TwistStamped`` and quaternions.

A body twist is the numpy array ``[v, v_n, omega] = [linear.x, linear.y, angular.z]``
(m/s, m/s, rad/s) in ``base_link`` (REP-103: x forward, y left, counter-clockwise positive).
The robot is planar: ``linear.z``, ``angular.x`` and ``angular.y`` are written as zero and, on
reading, must be finite but are otherwise ignored.

A quaternion is ``(x, y, z, w)``, the order of ``geometry_msgs/Quaternion``.
"""

import math
from typing import Sequence, Tuple, Union

from geometry_msgs.msg import Quaternion, Twist, TwistStamped
from msg_adapters._checks import expect_message, real, text, vector
from msg_adapters.errors import MessageError
from msg_adapters.stamps import Stamp, write_stamp
import numpy as np

#: The message fields of a body twist array, in order.
TWIST_FIELDS = ('linear.x', 'linear.y', 'angular.z')
#: The message fields of a quaternion tuple, in order.
QUATERNION_FIELDS = ('x', 'y', 'z', 'w')


def twist_to_array(msg: Twist) -> np.ndarray:
    """
    Return the body twist of a ``geometry_msgs/Twist``.

    Parameters
    ----------
    msg : geometry_msgs.msg.Twist
        All six fields must be finite; ``linear.z``, ``angular.x`` and ``angular.y`` are
        otherwise ignored (a planar robot), even when nonzero.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``[v, v_n, omega]`` = ``[linear.x, linear.y, angular.z]`` in m/s, m/s, rad/s.

    Raises
    ------
    MessageError
        If ``msg`` is not a Twist or a field is not finite.

    """
    expect_message(msg, Twist, 'Twist')
    return read_twist(msg, 'Twist')


def array_to_twist(twist: Sequence[float]) -> Twist:
    """
    Return the ``geometry_msgs/Twist`` of a body twist.

    Parameters
    ----------
    twist : array_like, shape (3,)
        ``[v, v_n, omega]`` in m/s, m/s, rad/s, finite.

    Raises
    ------
    MessageError
        If ``twist`` is not a finite 1-D array of 3 numbers.

    """
    msg = Twist()
    write_twist(msg, vector(twist, 3, 'Twist', TWIST_FIELDS))
    return msg


def twist_stamped_to_array(msg: TwistStamped) -> np.ndarray:
    """
    Return the body twist of a ``geometry_msgs/TwistStamped``, as :func:`twist_to_array`.

    The header is not checked: read it with
    :func:`~msg_adapters.stamps.time_to_seconds` when needed.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``[v, v_n, omega]`` in m/s, m/s, rad/s.

    """
    expect_message(msg, TwistStamped, 'TwistStamped')
    return read_twist(msg.twist, 'TwistStamped.twist')


def array_to_twist_stamped(twist: Sequence[float], stamp: Stamp,
                           frame_id: str = 'base_link') -> TwistStamped:
    """
    Return the ``geometry_msgs/TwistStamped`` of a body twist.

    Parameters
    ----------
    twist : array_like, shape (3,)
        ``[v, v_n, omega]`` in m/s, m/s, rad/s, finite.
    stamp : builtin_interfaces.msg.Time or float
        The time, as a ``Time`` (copied) or seconds.
    frame_id : str
        The frame the twist is expressed in, non-empty.

    Raises
    ------
    MessageError
        If any argument is invalid.

    """
    items = vector(twist, 3, 'TwistStamped.twist', TWIST_FIELDS)
    msg = TwistStamped()
    header = msg.header
    write_stamp(header.stamp, stamp, 'TwistStamped.header.stamp')
    header.frame_id = text(frame_id, 'TwistStamped.header.frame_id')
    write_twist(msg.twist, items)
    return msg


def yaw_to_quaternion(yaw: float) -> Tuple[float, float, float, float]:
    """
    Return the quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about z.

    The closed form ``(0, 0, sin(yaw / 2), cos(yaw / 2))``, without wrapping ``yaw``: yaw and
    yaw + 2 pi give opposite quaternions, which are the same rotation.

    Parameters
    ----------
    yaw : float
        Radians, counter-clockwise positive, finite.

    Raises
    ------
    MessageError
        If ``yaw`` is not a finite real number.

    """
    half = 0.5 * real(yaw, 'Quaternion', 'yaw')
    return (0.0, 0.0, math.sin(half), math.cos(half))


def quaternion_to_yaw(q: Union[Quaternion, Sequence[float]]) -> float:
    """
    Return the yaw of a quaternion: its rotation about z, in the ZYX (yaw-pitch-roll) order.

    Parameters
    ----------
    q : geometry_msgs.msg.Quaternion or array_like, shape (4,)
        ``(x, y, z, w)``, finite and nonzero; it need not be normalised (it is normalised
        first).

    Returns
    -------
    float
        Radians in [-pi, pi].

    Raises
    ------
    MessageError
        If ``q`` is not four finite numbers or is zero.

    """
    return read_yaw(q, 'Quaternion')


def read_yaw(q: Union[Quaternion, Sequence[float]], where: str) -> float:
    """Return :func:`quaternion_to_yaw` of ``q``, naming ``where`` in errors."""
    if isinstance(q, Quaternion):
        x = real(q.x, where, 'x')
        y = real(q.y, where, 'y')
        z = real(q.z, where, 'z')
        w = real(q.w, where, 'w')
    else:
        x, y, z, w = vector(q, 4, where, QUATERNION_FIELDS)
    # Scaled by the largest component first: the norm of huge components overflows, that of
    # subnormal ones loses every digit.
    largest = max(abs(x), abs(y), abs(z), abs(w))
    if largest == 0.0:
        raise MessageError(where, 'zero quaternion, no orientation')
    x, y, z, w = x / largest, y / largest, z / largest, w / largest
    norm = math.hypot(x, y, z, w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def read_twist(msg: Twist, where: str) -> np.ndarray:
    """
    Return ``[linear.x, linear.y, angular.z]`` of a Twist after checking all six fields.

    ``where`` names the Twist in errors, e.g. ``'Odometry.twist.twist'``.
    """
    linear = msg.linear
    angular = msg.angular
    v = real(linear.x, where, 'linear.x')
    v_n = real(linear.y, where, 'linear.y')
    real(linear.z, where, 'linear.z')
    real(angular.x, where, 'angular.x')
    real(angular.y, where, 'angular.y')
    return np.array([v, v_n, real(angular.z, where, 'angular.z')])


def write_twist(msg: Twist, items: Sequence[float]) -> None:
    """Write a checked body twist ``[v, v_n, omega]`` (Python floats) into a Twist."""
    linear = msg.linear
    linear.x = items[0]
    linear.y = items[1]
    msg.angular.z = items[2]
