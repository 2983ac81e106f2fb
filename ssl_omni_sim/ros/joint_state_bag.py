"""
Wheel states written to an MCAP file as ``ros2 bag record -s mcap`` writes them, without rclpy.

For recordings that did not come from a run: a robot's log converted, a benchmark, a test.
Messages are sensor_msgs/JointState in the ROS 2 message encoding (CDR), the channel with
the type's full ``ros2msg`` definition (:func:`~ssl_omni_sim.ros.recording.message_definition`).
"""

from typing import Dict, Iterable, Sequence, Tuple

from ssl_omni_sim.ros.recording import message_definition

JOINT_STATE = 'sensor_msgs/msg/JointState'


def joint_state(stamp_ns: int, names: Sequence[str], speeds: Sequence[float],
                currents: Sequence[float]) -> Dict[str, object]:
    """Return a JointState as a dict: the speeds as velocity [rad/s], currents as effort [A]."""
    return {'header': {'stamp': {'sec': stamp_ns // 1_000_000_000,
                                 'nanosec': stamp_ns % 1_000_000_000}, 'frame_id': ''},
            'name': list(names), 'position': [0.0] * len(names),
            'velocity': [float(value) for value in speeds],
            'effort': [float(value) for value in currents]}


def write_joint_states(path: str, messages: Iterable[Tuple[int, Dict[str, object]]], *,
                       topic: str = '/wheel_states') -> None:
    """Write ``(log time [ns], JointState dict)`` pairs to the MCAP file ``path``."""
    from mcap_ros2.writer import Writer
    with open(path, 'wb') as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef(JOINT_STATE, message_definition(JOINT_STATE))
        for sequence, (log_time, message) in enumerate(messages):
            writer.write_message(topic, schema, message, log_time=log_time,
                                 publish_time=log_time, sequence=sequence)
        writer.finish()
