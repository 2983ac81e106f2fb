"""The ``omni_plant`` node in-process: topics, clock, watchdog, reset, bad input, the floor."""

import os
import time

from conftest import REPORT_CONFIG
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from msg_adapters import odometry_to_arrays
from nav_msgs.msg import Odometry
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from ros_helpers import executor_with, ros_context, spin_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')


class Peer(Node):
    """A test node that plays the controller and records what the plant publishes."""

    def __init__(self, **kwargs):
        super().__init__('plant_test_peer', **kwargs)
        self.states, self.odometry, self.clock = [], [], []
        self.truth, self.diagnostics = [], []
        self.create_subscription(JointState, 'wheel_states', self.states.append,
                                 qos_profile_sensor_data)
        self.create_subscription(Odometry, 'odom', self.odometry.append, 100)
        self.create_subscription(Odometry, 'ground_truth', self.truth.append, 100)
        self.create_subscription(DiagnosticArray, 'diagnostics', self.diagnostics.append, 10)
        self.create_subscription(Clock, '/clock', self.clock.append, QoSProfile(depth=100))
        self.currents = self.create_publisher(Float64MultiArray, 'wheel_current_commands', 1)
        self.reset = self.create_client(Trigger, 'omni_plant/reset')

    def command(self, values):
        """Publish one current command [A]."""
        self.currents.publish(Float64MultiArray(data=[float(v) for v in values]))


@pytest.fixture
def running(request):
    """Yield (executor, plant node, peer), the plant running as fast as it can."""
    extra = getattr(request, 'param', [])
    with ros_context() as context:
        node = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG,
            '-p', 'plant.real_time_factor:=0.0', '-p', 'plant.odom_rate_hz:=100.0', *extra])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            yield executor, node, peer


def _stamp(msg):
    return msg.sec + msg.nanosec * 1e-9


def test_forward_currents_drive_forward(running):
    """Currents of the forward pattern move the robot forward; every topic carries sim time."""
    executor, node, peer = running
    pattern = np.array([-1.0, -1.0, 1.0, 1.0]) * 2.0

    def driven():
        peer.command(pattern)
        return len(peer.odometry) >= 30

    assert spin_until(executor, driven, timeout=30.0)
    odometry = peer.odometry[-1]
    assert odometry.header.frame_id == 'odom' and odometry.child_frame_id == 'base_link'
    assert odometry.twist.twist.linear.x > 0.1
    assert abs(odometry.twist.twist.linear.y) < 1e-9
    assert odometry.pose.pose.position.x > 0.0
    state = peer.states[-1]
    assert state.name == ['wheel_1', 'wheel_2', 'wheel_3', 'wheel_4']
    assert np.all(np.isfinite(state.velocity))
    assert np.sign(state.velocity).tolist() == [-1.0, -1.0, 1.0, 1.0]
    assert_allclose(np.abs(state.effort), 2.0, rtol=1e-9)
    # Simulated time advances by exactly 1 ms a step, and messages carry it.
    # /clock keeps one sample (ROS's clock QoS): a reader that lags skips some, so the stamps
    # it sees are whole steps apart, increasing.
    steps = np.diff([_stamp(msg.clock) for msg in peer.clock[-20:]]) / 1e-3
    assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    assert min(np.round(steps)) >= 1
    state_time = _stamp(state.header.stamp)
    assert state_time * 1e3 == pytest.approx(round(state_time * 1e3), abs=1e-6)
    odom_stamps = [_stamp(msg.header.stamp) for msg in peer.odometry[-5:]]
    assert_allclose(np.diff(odom_stamps), 0.01, atol=1e-9)


def test_watchdog_and_reset(running):
    """Without commands the driver applies zero current; ~/reset brings the robot to rest."""
    executor, node, peer = running
    for _ in range(5):
        peer.command([-3.0, -3.0, 3.0, 3.0])
        executor.spin_once(timeout_sec=0.01)
    start = node.plant.time
    assert spin_until(executor, lambda: node.plant.time > start + 0.2, timeout=30.0)
    assert_allclose(peer.states[-1].effort, 0.0, atol=0)
    assert peer.reset.wait_for_service(timeout_sec=5.0)
    future = peer.reset.call_async(Trigger.Request())
    assert spin_until(executor, future.done)
    assert future.result().success
    assert 'at rest at the origin' in future.result().message
    assert np.max(np.abs(node.plant.wheel_speeds)) < 1e-12
    assert abs(node.plant.pose[0]) < 1e-12


@pytest.mark.parametrize('values', [[1.0, 2.0, 3.0], [float('nan'), 0.0, 0.0, 0.0],
                                    [float('inf'), 0.0, 0.0, 0.0]])
def test_bad_commands_dropped(running, values):
    """A command of the wrong length or non-finite is dropped; the last valid one stands."""
    executor, node, peer = running
    peer.command([0.5, 0.5, 0.5, 0.5])
    assert spin_until(executor, lambda: len(peer.states) > 3
                      and abs(peer.states[-1].effort[0] - 0.5) < 1e-9, timeout=30.0)
    peer.command(values)
    assert spin_until(executor, lambda: 'wheel_current_commands dropped' in node.last_rejection)
    count = len(peer.states)
    assert spin_until(executor, lambda: len(peer.states) > count + 3)
    assert peer.states[-1].effort[0] == pytest.approx(0.5, abs=1e-9)


def test_real_time_plant_never_runs_ahead_of_the_wall_clock():
    """At real_time_factor 1 simulated time advances 1 ms a step and never passes wall time."""
    with ros_context() as context:
        started = time.monotonic()
        node = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG, '-p', 'plant.real_time_factor:=1.0'])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            assert spin_until(executor, lambda: len(peer.clock) >= 50, timeout=30.0)
            simulated, elapsed = node.plant.time, time.monotonic() - started
    # Whole steps apart (a reader that lags skips some of the catch-up steps).
    steps = np.diff([_stamp(msg.clock) for msg in peer.clock[-20:]]) / 1e-3
    assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    assert min(np.round(steps)) >= 1
    assert 0.0 < simulated <= elapsed + 1e-3


def _by_stamp(messages):
    return {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in messages}


def test_ground_truth_is_odom_without_slip(running):
    """seed: ground_truth has odom's stamps, frames, pose and twist."""
    executor, node, peer = running

    def driven():
        peer.command([-2.0, -1.0, 2.0, 1.0])
        return len(peer.truth) >= 20 and len(peer.odometry) >= 20

    assert spin_until(executor, driven, timeout=30.0)
    odometry, truth = _by_stamp(peer.odometry), _by_stamp(peer.truth)
    shared = sorted(set(odometry) & set(truth))
    assert len(shared) >= 15
    for stamp in shared:
        message = truth[stamp]
        assert message.header.frame_id == 'odom' and message.child_frame_id == 'base_link'
        for mine, theirs in zip(odometry_to_arrays(message), odometry_to_arrays(odometry[stamp])):
            assert_allclose(mine, theirs, rtol=0.0, atol=0.0)


@pytest.mark.parametrize('running', [['-p', 'plant.model:=traction',
                                      '-p', 'floor.mu:=0.2']], indirect=True)
def test_traction_ground_truth_leaves_odom_behind_and_diagnostics_say_why(running):
    """Wheels spinning on a slippery floor: odom (the wheels) runs ahead of the truth."""
    executor, node, peer = running
    assert node.plant.integrator == 'rosenbrock'

    def driven():
        peer.command([-5.0, -5.0, 5.0, 5.0])
        return len(peer.truth) >= 40

    assert spin_until(executor, driven, timeout=60.0)
    odometry, truth = _by_stamp(peer.odometry), _by_stamp(peer.truth)
    stamp = max(set(odometry) & set(truth))
    wheel_pose, wheel_twist = odometry_to_arrays(odometry[stamp])
    true_pose, true_twist = odometry_to_arrays(truth[stamp])
    assert wheel_twist[0] > 2.0 * true_twist[0] > 0.0      # the wheels spin, the body lags
    assert wheel_pose[0] > true_pose[0] > 0.0
    sample = node.last_sample
    assert np.abs(sample.slip_speeds).min() > 0.1
    status = node.diagnostics().status[0]
    values = {item.key: item.value for item in status.values}
    assert status.level == DiagnosticStatus.WARN and 'slipping' in status.message
    assert values['model'] == 'traction' and int(values['slipping_steps']) > 0
    assert len(values['normal_loads_n'].split(',')) == 4
    assert values['lifted_wheels'] == '0' and values['lifted_steps_total'] == '0'
    # The timer publishes them too, once a second of wall time.
    assert spin_until(executor, lambda: len(peer.diagnostics) > 0, timeout=5.0)
    assert peer.diagnostics[-1].status[0].name == 'omni_plant: floor contact'


def test_a_paced_plant_waits_for_a_command_after_max_steps_per_command():
    """
    With plant.max_steps_per_command 2 the plant takes two steps on a command, then waits.

    Simulated time falls behind the wall clock (held_steps) instead of running the robot on a
    command no controller renewed; each command buys two more steps (a wait that never
    ends: plant.max_wait_for_command 0).
    """
    with ros_context() as context:
        node = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG, '-p', 'plant.real_time_factor:=1.0',
            '-p', 'plant.max_steps_per_command:=2', '-p', 'plant.max_wait_for_command:=0.0'])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            assert spin_until(executor, lambda: node.held_steps > 50, timeout=30.0)
            assert node.step_count == 2 and node.answered_steps == 0
            assert spin_until(executor, lambda: node.count_publishers(
                'wheel_current_commands') > 0)
            peer.command([0.0] * 4)
            assert spin_until(executor, lambda: node.step_count == 4)
            spin_until(executor, lambda: False, timeout=0.1)
            assert node.step_count == 4 and node.answered_steps == 1


def test_a_wait_for_a_command_ends_after_max_wait_for_command_with_zero_current():
    """
    A controller that stops: the plant waits plant.max_wait_for_command (wall clock), then runs.

    The watchdog trips when the wait ends, not plant.command_timeout of simulated time later:
    the current applied from then on is zero although the last command asked 2 A and only
    two steps of simulated time passed on it.
    """
    timeout = 0.3
    with ros_context() as context:
        node = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG, '-p', 'plant.real_time_factor:=1.0',
            '-p', 'plant.max_steps_per_command:=2',
            '-p', f'plant.max_wait_for_command:={timeout}'])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            assert spin_until(executor, lambda: node.count_publishers(
                'wheel_current_commands') > 0)
            # Past the start's own wait (the plant runs free then), a command:
            assert spin_until(executor, lambda: node.step_count > 400, timeout=30.0)
            held = node.held_steps
            peer.command([2.0] * 4)
            assert spin_until(executor, lambda: node.answered_steps == 1)
            sent = time.monotonic()
            assert max(node.last_sample.applied_currents) == 2.0
            assert spin_until(executor, lambda: node.held_steps > held)
            waiting = node.step_count
            assert spin_until(executor, lambda: node.step_count > waiting)
            waited = time.monotonic() - sent
            assert node.last_sample.applied_currents.tolist() == [0.0] * 4
            spin_until(executor, lambda: False, timeout=0.2)
    # Two steps on 2 A, then the wait: about timeout / period steps held, then free again.
    assert 0.8 * timeout <= waited
    assert node.held_steps - held >= 0.5 * timeout / 1e-3
    assert node.step_count > waiting + 50
    assert node.answered_steps == 1


def test_without_max_steps_per_command_the_plant_runs_on_the_wall_clock():
    """The default (0): no controller in the loop, and the plant keeps stepping."""
    with ros_context() as context:
        node = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG, '-p', 'plant.real_time_factor:=1.0'])
        with executor_with(context, node) as executor:
            assert spin_until(executor, lambda: node.step_count > 50, timeout=30.0)
    assert node.held_steps == 0
