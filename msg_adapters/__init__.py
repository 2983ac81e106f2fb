"""ROS 2 messages to and from numpy arrays, each checked for length and finiteness."""

from msg_adapters.errors import MessageError
from msg_adapters.geometry import (
    array_to_twist, array_to_twist_stamped, quaternion_to_yaw, twist_stamped_to_array,
    twist_to_array, yaw_to_quaternion)
from msg_adapters.odometry import odometry_to_arrays, pose_twist_to_odometry
from msg_adapters.stamps import seconds_to_time, time_to_seconds
from msg_adapters.wheels import (
    array_to_float64_multi_array, arrays_to_joint_state, float64_multi_array_to_array,
    joint_state_to_arrays, update_joint_state, wheel_joint_names)

__all__ = [
    'MessageError',
    'array_to_float64_multi_array',
    'array_to_twist',
    'array_to_twist_stamped',
    'arrays_to_joint_state',
    'float64_multi_array_to_array',
    'joint_state_to_arrays',
    'odometry_to_arrays',
    'pose_twist_to_odometry',
    'quaternion_to_yaw',
    'seconds_to_time',
    'time_to_seconds',
    'twist_stamped_to_array',
    'twist_to_array',
    'update_joint_state',
    'wheel_joint_names',
    'yaw_to_quaternion',
]
