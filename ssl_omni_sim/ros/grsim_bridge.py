"""
The ``omni_grsim_bridge`` node: our robot's motion into grSim, grSim's vision back into ROS.

A thin shell over :mod:`ssl_omni_sim.grsim` (codec, vision, paths, sockets; no ROS there).

- subscribes ``ground_truth`` and ``odom`` (nav_msgs/Odometry, from ``omni_plant``) and
  ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``grsim.use_stamped_cmd_vel``);
- sends, at ``grsim.command_rate_hz`` on its own wall-clock timer, the twist of its source
  (``grsim.source: plant``: ground_truth's body twist, odom's where ground_truth is silent;
  ``cmd_vel``: the command as it is) to the simulator (``grsim.protocol``, ``grsim.command``);
  when the source has been silent for ``grsim.source_timeout``, and when the node shuts down,
  it streams zeros for ``grsim.stop_duration`` (grSim brakes at its own cap: one zero does not
  stop it), then falls quiet;
- publishes ``vision_pose`` (geometry_msgs/PoseStamped, frame ``field``) and ``vision_odom``
  (nav_msgs/Odometry, ``field`` → ``base_link``, from the second frame on) for every vision
  frame that saw the robot (``grsim.team``, ``grsim.robot_id``), the cameras of one frame
  merged, stamped with the frame's capture time; ``diagnostics`` (diagnostic_msgs/
  DiagnosticArray, 1 Hz): datagrams sent and received per second, the age of the last
  detection, and the distance between our plant's path and the simulator's from the start,
  in the robot's frame (:class:`~ssl_omni_sim.grsim.paths.PathComparison`).

Bad input never stops it: an address that does not resolve or a send the kernel refuses, a
vision port in use (it binds again every second), a malformed or foreign datagram on the vision
port: a throttled warning, the datagram dropped. Detections of other robots are ignored.
"""

import math
import time
from typing import Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from msg_adapters import (MessageError, odometry_to_arrays, pose_twist_to_odometry,
                          seconds_to_time, twist_stamped_to_array, twist_to_array)
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_control.ros.parameters import clipped, NodeParameters, run_node
from ssl_omni_sim.grsim.codec import CommandError, encode_keepalive
from ssl_omni_sim.grsim.paths import PathComparison
from ssl_omni_sim.grsim.schema import GRSIM_SCHEMA, GrsimParams
from ssl_omni_sim.grsim.transport import CommandSocket, VisionSocket
from ssl_omni_sim.grsim.vision import VisionPacketError, VisionSample, VisionTracker

#: Every input is read and the newest valid one stands: a queue of one would let a bad or
#: foreign message overtake a good one before the callback runs (ros2_controllers keep 10).
INPUT_QOS = QoSProfile(depth=10)
WARN_THROTTLE = 1.0
#: The vision socket is read this often [s, wall clock]: grSim sends 4 datagrams per 1/60 s.
VISION_POLL_PERIOD = 0.004
#: Wall-clock period of the diagnostics, and of the vision socket's next bind [s].
DIAGNOSTICS_PERIOD = 1.0
ZERO_TWIST = (0.0, 0.0, 0.0)


class GrsimBridgeNode(Node):
    """Our plant's (or cmd_vel's) twist to grSim; grSim's vision of the robot to ROS."""

    def __init__(self, **kwargs):
        super().__init__('omni_grsim_bridge', **kwargs)
        self._config = NodeParameters(self, GRSIM_SCHEMA, on_change=self._check_change)
        params = self._config.params.grsim
        self._params: GrsimParams = params
        self._encoder = params.encoder()
        self._keepalive = encode_keepalive()
        self._command_socket = CommandSocket(params.address)
        self._vision_socket = VisionSocket(params.vision_address, params.vision_port)
        self._tracker = VisionTracker(team=params.team, robot_id=params.robot_id,
                                      max_gap=params.vision_timeout)
        self.paths = PathComparison()
        # Newest source samples: (arrival [monotonic s], pose, twist).
        self._truth: Optional[Tuple[float, np.ndarray, np.ndarray]] = None
        self._odom: Optional[Tuple[float, np.ndarray, np.ndarray]] = None
        self._command: Optional[Tuple[float, np.ndarray]] = None
        self._driving = False
        self._stop_until: Optional[float] = None
        self._last_sample: Optional[VisionSample] = None
        self._last_sample_arrival: Optional[float] = None
        self._last_warning = ''
        self._sent = self._send_errors = 0
        self._window = {'sent': 0, 'datagrams': 0, 'frames': 0, 'start': time.monotonic()}

        self.create_subscription(Odometry, 'ground_truth', self._on_truth, INPUT_QOS)
        self.create_subscription(Odometry, 'odom', self._on_odom, INPUT_QOS)
        # cmd_vel only as the source: in one process with a publisher of the other type
        # (ssl_omni run publishes TwistStamped), a subscription of this type cannot exist.
        if params.source == 'cmd_vel' and params.use_stamped_cmd_vel:
            self.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd_vel_stamped,
                                     INPUT_QOS)
        elif params.source == 'cmd_vel':
            self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, INPUT_QOS)
        # Vision is a stream: a lost frame is replaced by the next one.
        self._pose_publisher = self.create_publisher(PoseStamped, 'vision_pose',
                                                     qos_profile_sensor_data)
        self._odom_publisher = self.create_publisher(Odometry, 'vision_odom',
                                                     qos_profile_sensor_data)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._command_timer = self.create_timer(1.0 / params.command_rate_hz, self._on_tick,
                                                clock=steady)
        self.create_timer(VISION_POLL_PERIOD, self._on_vision, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics, clock=steady)
        self._next_bind = 0.0
        self._open_vision()
        self.get_logger().info(
            f'grSim bridge: robot {params.robot_id} of {params.team}, {params.protocol} '
            f'{params.command} to {params.address}:{self._encoder.port} at '
            f'{params.command_rate_hz:g} Hz from {params.source}; vision on '
            f'{params.vision_address}:{self.vision_port}')

    # -- properties for tests and tools in the same process ------------------------------
    @property
    def vision_port(self) -> Optional[int]:
        """Return the bound vision port (None while it cannot bind)."""
        return self._vision_socket.port

    @property
    def tracker(self) -> VisionTracker:
        """Return the vision tracker, with its counts of what arrived."""
        return self._tracker

    @property
    def last_warning(self) -> str:
        """Return the text of the last warning ('' if none)."""
        return self._last_warning

    @property
    def datagrams_sent(self) -> int:
        """Return the command datagrams sent since the start."""
        return self._sent

    # -- parameters ------------------------------------------------------------------------
    def _check_change(self, params: OmniParams) -> None:
        # Applied at once: each value is read whole by the next callback.
        grsim = params.grsim
        self._params = grsim
        self._encoder = grsim.encoder()
        self._tracker.max_gap = grsim.vision_timeout

    # -- inputs ----------------------------------------------------------------------------
    def _on_truth(self, msg: Odometry) -> None:
        self._truth = self._odometry_sample(msg, 'ground_truth')

    def _on_odom(self, msg: Odometry) -> None:
        self._odom = self._odometry_sample(msg, 'odom')

    def _odometry_sample(self, msg: Odometry, topic: str):
        try:
            pose, twist = odometry_to_arrays(msg)
        except MessageError as error:
            self._warn(f'{topic} dropped: {error}')
            return self._truth if topic == 'ground_truth' else self._odom
        return time.monotonic(), pose, twist

    def _on_cmd_vel(self, msg: Twist) -> None:
        self._take_command(lambda: twist_to_array(msg))

    def _on_cmd_vel_stamped(self, msg: TwistStamped) -> None:
        self._take_command(lambda: twist_stamped_to_array(msg))

    def _take_command(self, read) -> None:
        try:
            self._command = (time.monotonic(), read())
        except MessageError as error:
            self._warn(f'cmd_vel dropped: {error}')

    def source_twist(self, now: float) -> Optional[np.ndarray]:
        """Return the twist the source gives at ``now`` (monotonic [s]), None when silent."""
        timeout = self._params.source_timeout
        if self._params.source == 'cmd_vel':
            fresh = [self._command]
        else:
            fresh = [self._truth, self._odom]
        for sample in fresh:
            if sample is not None and now - sample[0] <= timeout:
                return sample[-1]
        return None

    def _plant_pose(self) -> Optional[np.ndarray]:
        for sample in (self._truth, self._odom):
            if sample is not None:
                return sample[1]
        return None

    # -- commands --------------------------------------------------------------------------
    def _on_tick(self) -> None:
        now = time.monotonic()
        twist = self.source_twist(now)
        if twist is not None:
            self._driving = True
            self._stop_until = None
            self._send(twist)
            return
        if self._driving:
            self._driving = False
            self._stop_until = now + self._params.stop_duration
            self.get_logger().info(f'{self._params.source} silent for '
                                   f'{self._params.source_timeout:g} s: stopping the robot')
        if self._stop_until is not None:
            if now < self._stop_until:
                self._send(ZERO_TWIST)
            else:
                self._stop_until = None

    def _send(self, twist) -> None:
        try:
            data = self._encoder.encode(twist, timestamp=time.time())
        except CommandError as error:
            self._warn(f'command not sent: {error}')
            return
        error = self._command_socket.send(data, self._encoder.port)
        keepalive = self._encoder.keepalive_port
        if error is None and keepalive is not None:
            error = self._command_socket.send(self._keepalive, keepalive)
        if error is not None:
            self._send_errors += 1
            self._warn(f'command dropped: {error}')
            return
        self._sent += 1
        self._window['sent'] += 1

    def stop_robot(self) -> None:
        """Stream zeros for ``grsim.stop_duration`` now (blocking); the shutdown's stop."""
        period = 1.0 / self._params.command_rate_hz
        deadline = time.monotonic() + self._params.stop_duration
        while time.monotonic() < deadline:
            self._send(ZERO_TWIST)
            time.sleep(period)

    # -- vision ----------------------------------------------------------------------------
    def _open_vision(self) -> None:
        error = self._vision_socket.open()
        if error is not None:
            self._warn(error)
            self._next_bind = time.monotonic() + DIAGNOSTICS_PERIOD

    def _on_vision(self) -> None:
        now = time.monotonic()
        self._command_socket.drain()
        if self._vision_socket.port is None:
            if now >= self._next_bind:
                self._open_vision()
            return
        datagrams, error = self._vision_socket.receive()
        if error is not None:
            self._warn(error)
        samples = []
        for data in datagrams:
            self._window['datagrams'] += 1
            try:
                samples += self._tracker.feed(data, now)
            except VisionPacketError as failure:
                self._warn(f'vision datagram dropped: {failure}')
        samples += self._tracker.expire(now)
        for sample in samples:
            self._publish_vision(sample, now)

    def _publish_vision(self, sample: VisionSample, now: float) -> None:
        try:
            stamp = seconds_to_time(sample.t_capture)
            odometry = pose_twist_to_odometry(sample.pose, sample.twist or ZERO_TWIST, stamp,
                                              frame_id='field', child_frame_id='base_link')
        except MessageError as error:
            self._warn(f'vision frame not published: {error}')
            return
        self._window['frames'] += 1
        self._last_sample, self._last_sample_arrival = sample, now
        pose = PoseStamped()
        pose.header = odometry.header
        pose.pose = odometry.pose.pose
        self._pose_publisher.publish(pose)
        if sample.twist is not None:
            self._odom_publisher.publish(odometry)
        plant = self._plant_pose()
        if plant is not None:
            self.paths.add(now, plant, sample.pose)

    # -- diagnostics -----------------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        self._diagnostics_publisher.publish(self.diagnostics())

    def diagnostics(self) -> DiagnosticArray:
        """Return the link's diagnostics since the last call (and start a new window)."""
        now = time.monotonic()
        window = self._window
        span = max(now - window['start'], 1e-9)
        age = math.inf if self._last_sample_arrival is None else now - self._last_sample_arrival
        params = self._params
        level, message = DiagnosticStatus.OK, 'vision of the robot arriving'
        if age > params.vision_timeout:
            level = DiagnosticStatus.WARN
            message = ('no vision of the robot yet' if self._last_sample is None else
                       f'no vision of the robot for {age:.2f} s')
        tracker = self._tracker
        values = {
            'protocol': f'{params.protocol} {params.command}',
            'destination': f'{params.address}:{self._encoder.port}',
            'robot': f'{params.team} {params.robot_id}',
            'state': ('driving' if self._driving else
                      'stopping' if self._stop_until is not None else 'idle'),
            'datagrams_sent_per_s': f'{window["sent"] / span:.1f}',
            'send_errors': str(self._send_errors),
            'vision_datagrams_per_s': f'{window["datagrams"] / span:.1f}',
            'vision_frames_per_s': f'{window["frames"] / span:.1f}',
            'vision_dropped': str(tracker.dropped),
            'vision_frames_without_robot': str(tracker.frames_without_robot),
            'last_detection_age_s': 'never' if math.isinf(age) else f'{age:.3f}',
            'path_distance_m': ('n/a' if not self.paths.plant else
                                f'{self.paths.distance:.4f}'),
            'last_warning': self._last_warning,
        }
        self._window = {'sent': 0, 'datagrams': 0, 'frames': 0, 'start': now}
        status = DiagnosticStatus(name='omni_grsim_bridge: simulator link',
                                  hardware_id='grsim', level=level, message=message)
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        return DiagnosticArray(status=[status])

    def _warn(self, text: str) -> None:
        self._last_warning = clipped(text)
        self.get_logger().warning(self._last_warning, throttle_duration_sec=WARN_THROTTLE)

    def destroy_node(self):
        """Stop the robot (zeros for ``grsim.stop_duration``) if it was driven; close."""
        if self._driving or self._stop_until is not None:
            self.stop_robot()
            self._driving, self._stop_until = False, None
        self._command_socket.close()
        self._vision_socket.close()
        return super().destroy_node()


class BridgeInRun:
    """
    The bridge as one more node of ``ssl_omni run --grsim`` (``run_nodes(extra_nodes=...)``).

    Called with the run's context, it builds the bridge with ``overrides`` (dotted names, the
    ``grsim.*`` of the run's configuration) and keeps it in :attr:`node`, whose
    :attr:`~GrsimBridgeNode.paths` the report reads after the run.
    """

    def __init__(self, overrides: Dict[str, object]):
        """Remember the parameters (see the class)."""
        # The run's driver publishes its cmd_vel stamped.
        given = {**overrides, 'grsim.use_stamped_cmd_vel': True}
        self._overrides = [Parameter(name, value=value) for name, value in given.items()]
        self.node: Optional[GrsimBridgeNode] = None

    def __call__(self, context) -> List[Node]:
        """Return the bridge, built in ``context``."""
        self.node = GrsimBridgeNode(context=context, parameter_overrides=self._overrides)
        return [self.node]


def main(args=None) -> int:
    """Run ``omni_grsim_bridge``; exit code 2 on an invalid configuration."""
    return run_node(GrsimBridgeNode, 'omni_grsim_bridge', args)


if __name__ == '__main__':
    raise SystemExit(main())
