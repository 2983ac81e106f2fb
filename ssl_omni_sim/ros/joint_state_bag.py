"""
Wheel states written to an MCAP file as ``ros2 bag record -s mcap`` writes them, without rclpy.

For recordings that did not come from a run: a robot's log converted, a benchmark, a test.
Messages are sensor_msgs/JointState in the ROS 2 message encoding (CDR), the channel with
the type's full ``ros2msg`` definition (:func:`~ssl_omni_sim.ros.recording.message_definition`);
optionally nav_msgs/Odometry on ``/ground_truth``, the body's true twist as the plant
publishes it.
"""

from typing import Dict, Iterable, Optional, Sequence, Tuple

from ssl_omni_sim.ros.recording import message_definition

JOINT_STATE = 'sensor_msgs/msg/JointState'
ODOMETRY = 'nav_msgs/msg/Odometry'


def joint_state(stamp_ns: int, names: Sequence[str], speeds: Sequence[float],
                currents: Sequence[float]) -> Dict[str, object]:
    """Return a JointState as a dict: the speeds as velocity [rad/s], currents as effort [A]."""
    return {'header': {'stamp': {'sec': stamp_ns // 1_000_000_000,
                                 'nanosec': stamp_ns % 1_000_000_000}, 'frame_id': ''},
            'name': list(names), 'position': [0.0] * len(names),
            'velocity': [float(value) for value in speeds],
            'effort': [float(value) for value in currents]}


def odometry(stamp_ns: int, twist: Sequence[float]) -> Dict[str, object]:
    """Return an Odometry as a dict: ``twist`` [v, v_n, omega] in base_link, pose at zero."""
    zero = {'x': 0.0, 'y': 0.0, 'z': 0.0}
    return {'header': {'stamp': {'sec': stamp_ns // 1_000_000_000,
                                 'nanosec': stamp_ns % 1_000_000_000}, 'frame_id': 'odom'},
            'child_frame_id': 'base_link',
            'pose': {'pose': {'position': dict(zero),
                              'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}},
                     'covariance': [0.0] * 36},
            'twist': {'twist': {'linear': {'x': float(twist[0]), 'y': float(twist[1]),
                                           'z': 0.0},
                                'angular': {'x': 0.0, 'y': 0.0, 'z': float(twist[2])}},
                      'covariance': [0.0] * 36}}


def write_joint_states(path: str, messages: Iterable[Tuple[int, Dict[str, object]]], *,
                       topic: str = '/wheel_states',
                       ground_truth: Optional[Iterable[Tuple[int, Dict[str, object]]]] = None,
                       truth_topic: str = '/ground_truth') -> None:
    """
    Write ``(log time [ns], JointState dict)`` pairs to the MCAP file ``path``.

    ``ground_truth``: ``(log time [ns], Odometry dict)`` pairs (:func:`odometry`) for
    ``truth_topic``, written after the wheel states.
    """
    from mcap_ros2.writer import Writer
    with open(path, 'wb') as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef(JOINT_STATE, message_definition(JOINT_STATE))
        sequence = 0
        for sequence, (log_time, message) in enumerate(messages):
            writer.write_message(topic, schema, message, log_time=log_time,
                                 publish_time=log_time, sequence=sequence)
        if ground_truth is not None:
            truth_schema = writer.register_msgdef(ODOMETRY, message_definition(ODOMETRY))
            for index, (log_time, message) in enumerate(ground_truth):
                writer.write_message(truth_topic, truth_schema, message, log_time=log_time,
                                     publish_time=log_time, sequence=sequence + 1 + index)
        writer.finish()
