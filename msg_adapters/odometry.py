"""
Planar odometry: ``nav_msgs/Odometry`` to and from a pose and a body twist.

The pose ``[x, y, yaw]`` (m, m, rad) is of ``child_frame_id`` (``base_link``) in
``header.frame_id`` (``odom``, REP-105). The twist ``[v, v_n, omega]`` (m/s, m/s, rad/s) is
in ``child_frame_id``, i.e. the body frame, as nav_msgs/Odometry specifies: it is *not* the
world-frame velocity ``[x', y', yaw']``.
"""

from typing import Optional, Sequence, Tuple

from msg_adapters._checks import covariance, expect_message, real, text, vector
from msg_adapters.geometry import (
    read_twist, read_yaw, TWIST_FIELDS, write_twist, yaw_to_quaternion)
from msg_adapters.stamps import Stamp, write_stamp
from nav_msgs.msg import Odometry
import numpy as np

#: The message fields of a planar pose array, in order.
POSE_FIELDS = ('pose.position.x', 'pose.position.y', 'pose.orientation (yaw)')
_TWIST_FIELDS = tuple('twist.' + field for field in TWIST_FIELDS)


def pose_twist_to_odometry(pose: Sequence[float], twist: Sequence[float], stamp: Stamp,
                           frame_id: str = 'odom', child_frame_id: str = 'base_link',
                           pose_covariance: Optional[Sequence[float]] = None,
                           twist_covariance: Optional[Sequence[float]] = None) -> Odometry:
    """
    Return the ``nav_msgs/Odometry`` of a planar pose and body twist.

    Parameters
    ----------
    pose : array_like, shape (3,)
        ``[x, y, yaw]`` of ``child_frame_id`` in ``frame_id``: m, m, rad; finite. ``z`` is 0
        and the orientation is :func:`~msg_adapters.geometry.yaw_to_quaternion` of ``yaw``.
    twist : array_like, shape (3,)
        ``[v, v_n, omega]`` in ``child_frame_id`` (the body frame): m/s, m/s, rad/s; finite.
    stamp : builtin_interfaces.msg.Time or float
        The time, as a ``Time`` (copied) or seconds.
    frame_id : str
        The world-fixed frame of the pose, non-empty.
    child_frame_id : str
        The body frame, non-empty.
    pose_covariance, twist_covariance : array_like, shape (6, 6) or (36,), optional
        Row-major over (x, y, z, rotation about x, about y, about z), finite; copied. Left
        all zero when None.

    Raises
    ------
    MessageError
        If any argument is invalid.

    """
    x, y, yaw = vector(pose, 3, 'Odometry.pose', POSE_FIELDS)
    twist_items = vector(twist, 3, 'Odometry.twist', _TWIST_FIELDS)
    msg = Odometry()
    header = msg.header
    write_stamp(header.stamp, stamp, 'Odometry.header.stamp')
    header.frame_id = text(frame_id, 'Odometry.header.frame_id')
    msg.child_frame_id = text(child_frame_id, 'Odometry.child_frame_id')
    pose_msg = msg.pose.pose
    position = pose_msg.position
    position.x = x
    position.y = y
    orientation = pose_msg.orientation
    _, _, orientation.z, orientation.w = yaw_to_quaternion(yaw)
    write_twist(msg.twist.twist, twist_items)
    if pose_covariance is not None:
        msg.pose.covariance = covariance(pose_covariance, 'Odometry.pose.covariance')
    if twist_covariance is not None:
        msg.twist.covariance = covariance(twist_covariance, 'Odometry.twist.covariance')
    return msg


def odometry_to_arrays(msg: Odometry) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the planar pose and body twist of a ``nav_msgs/Odometry``.

    The frames and covariances are not checked.

    Returns
    -------
    pose : numpy.ndarray, shape (3,)
        ``[x, y, yaw]`` of ``child_frame_id`` in ``header.frame_id``: m, m, rad (yaw in
        [-pi, pi], from a quaternion that need not be normalised). ``position.z`` must be
        finite and is otherwise ignored.
    twist : numpy.ndarray, shape (3,)
        ``[v, v_n, omega]`` in ``child_frame_id`` (the body frame): m/s, m/s, rad/s.

    Raises
    ------
    MessageError
        If ``msg`` is not an Odometry, a field read is not finite or the orientation is a zero
        quaternion.

    """
    expect_message(msg, Odometry, 'Odometry')
    pose_msg = msg.pose.pose
    position = pose_msg.position
    x = real(position.x, 'Odometry.pose.pose.position', 'x')
    y = real(position.y, 'Odometry.pose.pose.position', 'y')
    real(position.z, 'Odometry.pose.pose.position', 'z')
    yaw = read_yaw(pose_msg.orientation, 'Odometry.pose.pose.orientation')
    return np.array([x, y, yaw]), read_twist(msg.twist.twist, 'Odometry.twist.twist')
