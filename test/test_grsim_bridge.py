"""
The ``omni_grsim_bridge`` node against a fake simulator: UDP sockets on loopback in the test.

The fake simulator binds ephemeral ports for grSim's command and control ports and reads what
the bridge sends, decoding it with the generated classes; it sends vision packets built with
them to the bridge's vision port (bound to a free port: ``grsim.vision_port`` 0). The node
runs in-process with its own context and executor (test/ros_helpers.py).
"""

import math
import socket
import subprocess
import time

from conftest import REPORT_CONFIG
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist
from msg_adapters import pose_twist_to_odometry, quaternion_to_yaw
from nav_msgs.msg import Odometry
from numpy.testing import assert_allclose
from process_helpers import BIN
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import executor_with, ros_context, spin_until
from ssl_omni_sim.grsim.proto import grsim_legacy_pb2, ssl_simulation_robot_control_pb2
from ssl_omni_sim.ros.grsim_bridge import GrsimBridgeNode
from test_grsim_protocol import grsim_wheel_speeds, vision_packet

pytestmark = pytest.mark.ros

FLOAT32 = dict(rtol=1e-6, atol=1e-6)
RATE_HZ = 50.0


def udp_socket(port: int = 0) -> socket.socket:
    """Return a non-blocking UDP socket bound on loopback (port 0: a free one)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', port))
    sock.setblocking(False)
    return sock


def read_all(sock: socket.socket, into: list) -> None:
    """Append (monotonic time, bytes) of every datagram waiting on ``sock``."""
    while True:
        try:
            into.append((time.monotonic(), sock.recv(65535)))
        except BlockingIOError:
            return


class FakeSimulator:
    """grSim's ports on loopback: command (legacy), blue and yellow control; a vision sender."""

    def __init__(self):
        """Bind the three ports."""
        self.command, self.blue, self.yellow = udp_socket(), udp_socket(), udp_socket()
        self.received = {'command': [], 'blue': [], 'yellow': []}
        self.vision = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def parameters(self) -> list:
        """Return the bridge's -p arguments for these ports."""
        return ['-p', f'grsim.command_port:={self.command.getsockname()[1]}',
                '-p', f'grsim.blue_control_port:={self.blue.getsockname()[1]}',
                '-p', f'grsim.yellow_control_port:={self.yellow.getsockname()[1]}']

    def poll(self) -> None:
        """Read what arrived on every port."""
        for name in self.received:
            read_all(getattr(self, name), self.received[name])

    def legacy_commands(self) -> list:
        """Return (time, grSim_Robot_Command, isteamyellow) of every legacy datagram."""
        commands = []
        for stamp, data in self.received['command']:
            packet = grsim_legacy_pb2.grSim_Packet()
            packet.ParseFromString(data)
            assert packet.IsInitialized()
            for command in packet.commands.robot_commands:
                commands.append((stamp, command, packet.commands.isteamyellow))
        return commands

    def send_vision(self, port: int, data: bytes) -> None:
        """Send one datagram to the bridge's vision port."""
        self.vision.sendto(data, ('127.0.0.1', port))

    def close(self) -> None:
        """Close every socket."""
        for sock in (self.command, self.blue, self.yellow, self.vision):
            sock.close()


class Peer(Node):
    """Plays the plant (ground_truth, odom) and cmd_vel; records vision_pose and vision_odom."""

    def __init__(self, **kwargs):
        super().__init__('grsim_test_peer', **kwargs)
        self.truth = self.create_publisher(Odometry, 'ground_truth', 10)
        self.odom = self.create_publisher(Odometry, 'odom', 10)
        self.cmd_vel = self.create_publisher(Twist, 'cmd_vel', 10)
        self.poses, self.odometry = [], []
        self.create_subscription(PoseStamped, 'vision_pose', self.poses.append,
                                 qos_profile_sensor_data)
        self.create_subscription(Odometry, 'vision_odom', self.odometry.append,
                                 qos_profile_sensor_data)
        self.parameters = self.create_client(SetParameters, 'omni_grsim_bridge/set_parameters')

    def publish_plant(self, publisher, twist, pose=(0.0, 0.0, 0.0)) -> None:
        """Publish an Odometry of ``pose`` and body ``twist`` on ``publisher``."""
        publisher.publish(pose_twist_to_odometry(pose, twist, 0.0))


@pytest.fixture
def bridge(request):
    """Yield (executor, bridge, peer, fake simulator); extra -p arguments from the param."""
    fake = FakeSimulator()
    extra = getattr(request, 'param', [])
    with ros_context() as context:
        node = GrsimBridgeNode(context=context, cli_args=[
            '--ros-args', '-p', 'grsim.vision_address:=127.0.0.1', '-p', 'grsim.vision_port:=0',
            '-p', f'grsim.command_rate_hz:={RATE_HZ}', '-p', 'grsim.stop_duration:=0.3',
            *fake.parameters(), *extra])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            yield executor, node, peer, fake
    fake.close()


def drive(executor, peer, fake, seconds, publish) -> None:
    """Spin for ``seconds``, calling ``publish()`` every 10 ms, reading the fake's ports."""
    deadline, next_publish = time.monotonic() + seconds, 0.0
    while time.monotonic() < deadline:
        if publish is not None and time.monotonic() >= next_publish:
            publish()
            next_publish = time.monotonic() + 0.01
        executor.spin_once(timeout_sec=0.002)
        fake.poll()


def discovered(executor, peer, node) -> bool:
    """Wait until the peer's publishers and the bridge's subscriptions have met."""
    source = node.get_parameter('grsim.source').value
    return spin_until(executor, lambda: peer.truth.get_subscription_count() > 0 and
                      (source != 'cmd_vel' or peer.cmd_vel.get_subscription_count() > 0) and
                      node.count_publishers('ground_truth') > 0, timeout=10.0)


def test_the_plants_twist_goes_out_as_grsim_packets_at_the_rate(bridge):
    """With source plant: ground_truth's body twist, robot 0 of blue, m/s, rad/s, 50 Hz."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    twist = (0.7, -0.2, 1.5)
    drive(executor, peer, fake, 1.0, lambda: peer.publish_plant(peer.truth, twist))
    commands = fake.legacy_commands()
    moving = [c for c in commands if c[1].veltangent != 0.0]
    assert len(moving) > 10
    stamp, command, yellow = moving[-1]
    assert command.id == 0 and not yellow and not command.wheelsspeed
    assert_allclose([command.veltangent, command.velnormal, command.velangular], twist,
                    **FLOAT32)
    # The rate is the bridge's own (ground_truth came at 100 Hz): 50 Hz within what a
    # loaded 2-core machine keeps of a timer.
    span = moving[-1][0] - moving[0][0]
    assert 0.6 * RATE_HZ <= (len(moving) - 1) / span <= 1.2 * RATE_HZ
    # The watchdog workaround: an empty RobotControl to the yellow port with each command.
    assert len(fake.received['yellow']) >= len(commands) - 2
    keepalive = ssl_simulation_robot_control_pb2.RobotControl()
    keepalive.ParseFromString(fake.received['yellow'][-1][1])
    assert len(keepalive.robot_commands) == 0


def test_odom_stands_in_where_there_is_no_ground_truth(bridge):
    """With ground_truth silent, odom's twist is sent."""
    executor, node, peer, fake = bridge
    assert spin_until(executor, lambda: peer.odom.get_subscription_count() > 0)
    drive(executor, peer, fake, 0.5, lambda: peer.publish_plant(peer.odom, (0.3, 0.0, 0.0)))
    assert_allclose(fake.legacy_commands()[-1][1].veltangent, 0.3, **FLOAT32)


@pytest.mark.parametrize('bridge', [['-p', 'grsim.protocol:=simulation', '-p',
                                     'grsim.team:=yellow', '-p', 'grsim.robot_id:=3', '-p',
                                     'grsim.command:=wheel_speeds']], indirect=True)
def test_simulation_protocol_wheel_speeds_go_to_the_teams_port(bridge):
    """Yellow robot 3: MoveWheelVelocity on the yellow port in grSim's order, rad/s."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    twist = (0.5, 0.25, -2.0)
    drive(executor, peer, fake, 0.6, lambda: peer.publish_plant(peer.truth, twist))
    assert fake.received['command'] == []
    control = ssl_simulation_robot_control_pb2.RobotControl()
    control.ParseFromString(fake.received['yellow'][-1][1])
    (command,) = control.robot_commands
    wheels = command.move_command.wheel_velocity
    assert command.id == 3
    assert_allclose([wheels.front_right, wheels.back_right, wheels.back_left,
                     wheels.front_left], grsim_wheel_speeds(*twist), **FLOAT32)
    assert len(fake.received['blue']) > 0           # the keepalive goes across


def zero_span(commands) -> tuple:
    """Return (time of the first zero command, time of the last) after the last moving one."""
    last_moving = max(i for i, c in enumerate(commands) if c[1].veltangent != 0.0)
    zeros = commands[last_moving + 1:]
    assert zeros and all(c[1].veltangent == c[1].velnormal == c[1].velangular == 0.0
                         for c in zeros)
    return commands[last_moving][0], zeros[0][0], zeros[-1][0]


def test_a_silent_source_stops_the_robot_with_a_stream_of_zeros(bridge):
    """0.1 s after the plant falls silent, zeros for grsim.stop_duration (0.3 s), then quiet."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    drive(executor, peer, fake, 0.5, lambda: peer.publish_plant(peer.truth, (1.0, 0.0, 0.0)))
    silent_from = time.monotonic()
    drive(executor, peer, fake, 0.8, None)
    last_moving, first_zero, last_zero = zero_span(fake.legacy_commands())
    assert last_moving - silent_from < 0.1 + 2.0 / RATE_HZ
    assert 0.3 - 2.0 / RATE_HZ <= last_zero - first_zero <= 0.3 + 2.0 / RATE_HZ
    assert time.monotonic() - last_zero > 0.2       # quiet after the stop


def test_shutdown_stops_the_robot(bridge):
    """Destroying the node while driving streams zeros for grsim.stop_duration."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    drive(executor, peer, fake, 0.4, lambda: peer.publish_plant(peer.truth, (1.0, 0.0, 0.0)))
    executor.remove_node(node)
    started = time.monotonic()
    node.destroy_node()
    assert time.monotonic() - started >= 0.3
    fake.poll()
    commands = fake.legacy_commands()
    zero_span(commands)                             # only zeros after the last moving one
    zeros = [c for c in commands if c[1].veltangent == 0.0]
    # Streamed at the command rate over the 0.3 s the destruction took.
    assert len(zeros) >= 0.3 * RATE_HZ * 0.8


@pytest.mark.parametrize('bridge', [['-p', 'grsim.source:=cmd_vel']], indirect=True)
def test_cmd_vel_passes_through(bridge):
    """With source cmd_vel: the command as it is, whatever the plant says."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    command = Twist()
    command.linear.x, command.angular.z = -0.4, 0.9

    def publish():
        peer.cmd_vel.publish(command)
        peer.publish_plant(peer.truth, (1.0, 1.0, 1.0))
    drive(executor, peer, fake, 0.5, publish)
    last = fake.legacy_commands()[-1][1]
    assert_allclose([last.veltangent, last.velnormal, last.velangular], [-0.4, 0.0, 0.9],
                    **FLOAT32)


def vision_frames(port, fake, t, pose, robot_id=0):
    """Send one grSim-like frame: 4 cameras, two of which see the robot (and decoys)."""
    x, y, psi = pose[0] * 1000.0, pose[1] * 1000.0, pose[2]
    decoys = dict(yellow=[(robot_id, x + 500.0, y, psi, 1.0)])
    cameras = {0: [(robot_id, x + 30.0, y, psi, 0.5), (robot_id + 1, 0.0, 0.0, 0.0, 1.0)],
               1: [(robot_id, x - 10.0, y, psi, 1.5)], 2: [], 3: []}
    for camera, blue in cameras.items():
        fake.send_vision(port, vision_packet(camera, t, blue=blue, **decoys))


def test_vision_comes_out_as_vision_pose_and_vision_odom(bridge):
    """60 Hz frames of a robot at heading pi/2 driving 0.5 m/s forward (+y in the field)."""
    executor, node, peer, fake = bridge
    assert spin_until(executor, lambda: node.count_subscribers('vision_odom') > 0 and
                      peer.count_publishers('vision_odom') > 0)
    port, dt = node.vision_port, 1.0 / 60.0
    for frame in range(12):
        t = 100.0 + frame * dt
        vision_frames(port, fake, t, (1.0, -2.0 + 0.5 * frame * dt, math.pi / 2))
        spin_until(executor, lambda: False, timeout=dt)
    assert spin_until(executor, lambda: len(peer.odometry) >= 9, timeout=5.0)
    pose = peer.poses[-1]
    assert pose.header.frame_id == 'field'
    t = pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9
    frame = round((t - 100.0) / dt)
    # Weighted by confidence (0.5 and 1.5) over cameras 0 and 1: x + (0.5*30 - 1.5*10)/2 mm.
    assert_allclose([pose.pose.position.x, pose.pose.position.y,
                     quaternion_to_yaw(pose.pose.orientation)],
                    [1.0, -2.0 + 0.5 * frame * dt, math.pi / 2], atol=2e-6)
    odometry = peer.odometry[-1]
    assert odometry.header.frame_id == 'field' and odometry.child_frame_id == 'base_link'
    assert_allclose([odometry.twist.twist.linear.x, odometry.twist.twist.linear.y,
                     odometry.twist.twist.angular.z], [0.5, 0.0, 0.0], atol=2e-3)
    assert node.tracker.dropped == 0 and node.tracker.late_views <= 4


def test_foreign_and_malformed_datagrams_are_dropped_and_the_node_lives(bridge):
    """Garbage, a grSim_Packet, a RobotControl: dropped with a warning; good frames still out."""
    executor, node, peer, fake = bridge
    assert spin_until(executor, lambda: node.count_subscribers('vision_pose') > 0 and
                      peer.count_publishers('vision_pose') > 0)
    port = node.vision_port
    foreign = [b'\x00\xff\x13garbage', grsim_legacy_pb2.grSim_Packet().SerializeToString() +
               b'\x0a\x02\x08\x01',
               ssl_simulation_robot_control_pb2.RobotControl(
                   robot_commands=[{'id': 1}]).SerializeToString()]
    for data in foreign:
        fake.send_vision(port, data)
    # Two frames: the first waits for the second (which cameras there are is not known).
    vision_frames(port, fake, 5.0, (0.2, 0.3, 0.0))
    vision_frames(port, fake, 5.0 + 1.0 / 60.0, (0.2, 0.3, 0.0))
    assert spin_until(executor, lambda: len(peer.poses) >= 2, timeout=5.0)
    assert_allclose(peer.poses[-1].pose.position.x, 0.2, atol=2e-6)
    assert node.tracker.dropped == 3
    assert 'vision datagram dropped' in node.last_warning


def test_diagnostics_report_rates_age_and_the_paths_distance(bridge):
    """Datagrams per second, the last detection's age, the distance of the two paths."""
    executor, node, peer, fake = bridge
    published = []
    peer.create_subscription(DiagnosticArray, 'diagnostics', published.append, 10)
    assert discovered(executor, peer, node)
    drive(executor, peer, fake, 1.5,
          lambda: peer.publish_plant(peer.truth, (0.0, 0.0, 0.0), pose=(0.1, 0.0, 0.0)))
    # The 1 Hz diagnostics of a window spent sending: the command rate.
    rates = [float({v.key: v.value for v in array.status[0].values}['datagrams_sent_per_s'])
             for array in published]
    assert rates and 0.6 * RATE_HZ <= max(rates) <= 1.2 * RATE_HZ
    vision_frames(node.vision_port, fake, 1.0, (-1.5, 1.12, 0.0))
    drive(executor, peer, fake, 0.1, None)
    peer.publish_plant(peer.truth, (0.0, 0.0, 0.0), pose=(0.35, 0.0, 0.0))
    drive(executor, peer, fake, 0.1, None)
    vision_frames(node.vision_port, fake, 1.1, (-1.3, 1.12, 0.0))     # 0.2 m, ours 0.25 m
    drive(executor, peer, fake, 0.2, None)
    (status,) = node.diagnostics().status
    values = {item.key: item.value for item in status.values}
    assert float(values['last_detection_age_s']) < 0.3
    assert node.tracker.datagrams == 8 and values['vision_dropped'] == '0'
    assert_allclose(float(values['path_distance_m']), 0.05, atol=1e-4)
    assert values['robot'] == 'blue 0'


def test_a_run_time_change_is_validated(bridge):
    """A change that breaks a rule is refused with the rule; a good one is taken."""
    executor, node, peer, fake = bridge
    assert peer.parameters.wait_for_service(timeout_sec=10.0)
    for name, value, reason in (
            ('grsim.source_timeout', 0.001, "parameter 'grsim.source_timeout' must be at "
             'least one command period (1 / grsim.command_rate_hz = 0.02 s) (got 0.001)'),
            ('grsim.stop_duration', 0.1, 'out of range'),       # rclpy's range check
            ('grsim.protocol', 'simulation', 'read-only'),
            ('grsim.stop_duration', 0.4, None)):
        future = peer.parameters.call_async(SetParameters.Request(parameters=[
            Parameter(name, value=value).to_parameter_msg()]))
        assert spin_until(executor, future.done)
        (result,) = future.result().results
        assert result.successful == (reason is None), result.reason
        if reason is not None:
            assert reason in result.reason
    assert node.get_parameter('grsim.stop_duration').value == 0.4
    assert node.get_parameter('grsim.source_timeout').value == 0.1


@pytest.mark.parametrize('bridge', [['-p', 'grsim.address:=255.255.255.255']], indirect=True)
def test_a_send_the_kernel_refuses_is_a_warning(bridge):
    """The broadcast address without SO_BROADCAST: nothing leaves, a warning, the node lives."""
    executor, node, peer, fake = bridge
    assert discovered(executor, peer, node)
    drive(executor, peer, fake, 0.3, lambda: peer.publish_plant(peer.truth, (1.0, 0.0, 0.0)))
    assert node.datagrams_sent == 0
    assert 'command dropped: cannot send to 255.255.255.255' in node.last_warning
    (status,) = node.diagnostics().status
    assert int({v.key: v.value for v in status.values}['send_errors']) > 5


def test_a_vision_port_in_use_is_retried():
    """Another receiver on the unicast port: a warning; the bridge binds once it is free."""
    blocker = udp_socket()
    port = blocker.getsockname()[1]
    with ros_context() as context:
        node = GrsimBridgeNode(context=context, cli_args=[
            '--ros-args', '-p', 'grsim.vision_address:=127.0.0.1',
            '-p', f'grsim.vision_port:={port}'])
        with executor_with(context, node) as executor:
            assert node.vision_port is None
            assert 'port in use' in node.last_warning
            blocker.close()
            assert spin_until(executor, lambda: node.vision_port == port, timeout=5.0)


@pytest.mark.parametrize('argument,message', [
    ('grsim.protocol:=udp', "parameter 'grsim.protocol' must be one of legacy, simulation"),
    ('grsim.robot_id:=99', "parameter 'grsim.robot_id' must be an SSL robot id in [0, 15]"),
    ('grsim.vision_address:=nowhere', "parameter 'grsim.vision_address' must be an IPv4"),
])
def test_bad_parameters_exit_2_with_one_line(argument, message):
    """The executable: one line on stderr, exit code 2."""
    result = subprocess.run([f'{BIN}/omni_grsim_bridge', '--ros-args', '-p', argument],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'omni_grsim_bridge: error: {message}')


def test_ssl_omni_run_grsim_checks_the_section_first():
    """``ssl_omni run --grsim`` with a bad grsim.* exits 2 in one line, before any node."""
    result = subprocess.run([f'{BIN}/ssl_omni', 'run', '--config', REPORT_CONFIG, '--grsim',
                             '--grsim-address', 'not an address!'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "parameter 'grsim.address' must be an IPv4 address" in lines[0]
